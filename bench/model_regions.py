"""Where a trained model's error lies on synthetic data, and what the lattice fit's own actuations reach.

    python bench/model_regions.py RUN_DIR MODEL IDENTITY [--identities id0,id1,...] [--fit-frames 0,60,120]

An evaluation breakdown (it reads the test split; nothing here tunes anything):

- the model's reconstruction of IDENTITY's test frames (as ``physface evaluate-model`` makes it) and the linear
  blendshape rig's, against the capture and the generator's clean truth, the latter split by how far each vertex
  moves on average in the truth (still, small, medium, large motion);
- the inversion floor on training frames: the inverted actuations ``A* = S(F(x_t))`` of the lattice fit
  (fit_lattice) of the frames ``--fit-frames``, simulated from rest with the tracked mandible, against the fit,
  the capture and the truth.

``--identities``: the model's training identities in its order (default: IDENTITY alone, a single-identity model).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch


def region_errors(run: Path, model: str, name: str, ids: list[str]) -> None:
    from physface.blendshapes import linear_rig
    from physface.cli.evaluate import load_inputs
    from physface.evaluate import held_out_frames, load_model, reconstruct

    r = run / "results"

    def paths(p):
        return [str(r / i / p) for i in ids]

    files = ("voxelize/hexmesh.npz", "voxelize/embedding.npz", "capture/train.npz", "capture/test.npz",
             "capture/meta.npz", "project_blendshapes/weights.npz", "pretrain_mapping/mapping.pt",
             "pretrain_mapping/mapping.json", "capture/expressions.npz")  # fmt: skip
    data, _, _ = load_inputs(ids, *(paths(f) for f in files), (), ())
    tds = [held_out_frames(data[i][0], data[i][1], data[i][2]["test_weights"]) for i in ids]
    k = ids.index(name)
    m = r / "all/train_actuation" / model
    pred = reconstruct(load_model(m / "model.pt", m / "model.json", tds), k, tds[k].weights)
    w = data[name][2]["test_weights"]
    truth = np.load(r / name / "truth/test.npz")["face_clean"]
    neutral = np.load(r / name / "capture/face.npz")["vertices"]
    E = np.load(r / name / "capture/expressions.npz")["face"]
    rig = linear_rig(neutral, E, w)
    motion = np.linalg.norm(truth - neutral, axis=-1).mean(0)
    print(f"{model} on {name}'s {len(w)} test frames [mm]")
    for label, P in ((model, pred), ("linear rig", rig)):
        et = np.linalg.norm(P - truth, axis=-1)
        print(f"  {label}: against the capture {np.linalg.norm(P - tds[k].frames_face, axis=-1).mean():.4f}, "
              f"the clean truth {et.mean():.4f}")  # fmt: skip
        for lo, hi in ((0, 0.05), (0.05, 0.5), (0.5, 2.0), (2.0, np.inf)):
            sel = (motion >= lo) & (motion < hi)
            print(f"    vertices moving {lo:g}-{hi:g} mm ({sel.sum()}): {et[:, sel].mean():.4f}")


def inversion_floor(run: Path, name: str, frames: np.ndarray) -> None:
    from physface.embedding import Embedding
    from physface.inversion import stretch_targets
    from physface.lattice import HexMesh
    from physface.sim import SimConfig
    from physface.simulate import SimulationInputs, build_simulator

    r = run / "results" / name
    mesh = HexMesh.from_npz(r / "voxelize/hexmesh.npz")
    emb = Embedding.from_npz(r / "voxelize/embedding.npz")
    fit = np.load(r / "fit_lattice/lattice_fit.npz")
    cap = np.load(r / "capture/train.npz")
    truth = np.load(r / "truth/train.npz")["face_clean"][frames]
    A = stretch_targets(mesh, torch.as_tensor(fit["x"][frames], dtype=torch.float64))[0]
    inputs = SimulationInputs(mesh, A.numpy(), emb, jaw=cap["mandible"][frames])
    sim, targets = build_simulator(inputs, SimConfig(rtol=1e-6))
    x, info, _ = sim.forward(A, targets(np.arange(len(frames))))
    Wf = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    face = np.stack([Wf @ v for v in x.numpy()])

    def fmt(a):
        return " ".join(f"{v:.4f}" for v in a)

    print(f"the lattice fit's A* of {name}'s training frames {frames.tolist()}, simulated from rest [mm]")
    print(f"  PD iterations {info.iterations.tolist()}")
    print(f"  the fit against the capture {fmt(fit['face_error_mm'][frames])}")
    print(f"  nodes against the fit {fmt(np.linalg.norm(x.numpy() - fit['x'][frames], axis=-1).mean(1))}")
    print(f"  face against the capture {fmt(np.linalg.norm(face - cap['face'][frames], axis=-1).mean(1))}, "
          f"the clean truth {fmt(np.linalg.norm(face - truth, axis=-1).mean(1))}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("model")
    ap.add_argument("identity")
    ap.add_argument("--identities", default=None)
    ap.add_argument("--fit-frames", default="0,60,120,180,240")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ids = a.identities.split(",") if a.identities else [a.identity]
    region_errors(a.run, a.model, a.identity, ids)
    inversion_floor(a.run, a.identity, np.array([int(f) for f in a.fit_frames.split(",")]))


if __name__ == "__main__":
    main()

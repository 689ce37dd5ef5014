"""The 'actuation rig' on the validation frames: how far the identity's actuation basis goes, no learning.

    python bench/actuation_rig.py RUN_DIR [id0 id1 ...]

Per identity: the actuation basis of train_actuation.expression_basis (A*_k - I inverted from the lattice fitted
to each of its K static expressions, physface.train.expression_basis), and on the validation frames (the last
sequence of its training capture, as the training holds it out; 10 evenly strided, as the training validates)
the simulated face against the capture for

- ``rig``: the basis mixed by the frame's projected blendweights, ``A = I + sym(sum_k b_k a*_k)``;
- ``span``: the basis mixed by the weights that fit the frame's own inverted actuation A*_t best (least squares
  over every Gauss point in the Frobenius norm): an oracle, the best a learned mixing c(b, style) could do in
  the span of the basis;

both with the tracked mandible. Beside them: the linear blendshape rig's error on the same frames
(project_blendshapes' residuals) and the mandible error [mm, mean distance of its attached points] of the jaw's
linear rig (the blend of the expressions' mandible transforms, as expression_basis drives N_B) against the
tracked one. Needs each identity's fit_lattice output. The test split is not read.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from physface.layer import simulate, sym_from6
from physface.networks import jaw_to_identity, rigid_from6
from physface.simulate import rigid_transform
from physface.train import SYM6_WEIGHTS, TrainConfig, Trainer, actuation_targets, load_identity


def identity(run: Path, name: str):
    r = run / "results" / name
    return load_identity(name, r / "voxelize/hexmesh.npz", r / "voxelize/embedding.npz", r / "capture/train.npz",
                         r / "capture/meta.npz", r / "project_blendshapes/weights.npz",
                         r / "pretrain_mapping/mapping.pt", r / "pretrain_mapping/mapping.json",
                         lattice_fit=r / "fit_lattice/lattice_fit.npz",
                         expressions=r / "capture/expressions.npz")  # fmt: skip


CONFIG = TrainConfig.from_dict({"expression_basis": True, "simulate": {"rtol": 1e-5}})
WEIGHTS = torch.tensor(SYM6_WEIGHTS, dtype=torch.float64).sqrt()  # 6-vectors to the Frobenius norm of 3x3


def prepared(run: Path, name: str):
    """(identity data, a one-identity Trainer with its basis, its validation frames: 10 evenly strided, as the
    training validates)."""
    d = identity(run, name)
    tr = Trainer([d], replace(CONFIG, fit_steps=0))
    p = tr.ids[0]
    return d, tr, p.val_idx[np.unique(np.linspace(0, len(p.val_idx) - 1, 10).round().astype(int))]


def each_identity(run: Path, names: list[str]):
    """Per name (1 torch thread): (name, start time, data, trainer, its prepared identity, validation frames)."""
    torch.set_num_threads(1)
    for name in names:
        t0 = time.perf_counter()
        d, tr, sel = prepared(run, name)
        yield name, t0, d, tr, tr.ids[0], sel


def face_error(tr: Trainer, sel: np.ndarray, c: torch.Tensor) -> float:
    """Mean per-vertex error [mm] of identity 0's frames ``sel`` simulated with its basis mixed by c (T,K) and the
    tracked mandible."""
    p = tr.ids[0]
    B, fr = p.basis.double(), torch.as_tensor(sel)
    Ac = torch.eye(3, dtype=B.dtype) + sym_from6(torch.einsum("tk,kni->tni", c, B))
    A = Ac if p.R is None else p.R.double().transpose(1, 2)[None] @ Ac @ p.R.double()[None]
    with torch.no_grad():
        x = simulate(p.sim, A.reshape(len(sel), p.sim.H, 8, 3, 3), p.bones.targets(p.jaw_target[fr]))
    return float((tr.embed_face(0, x) - p.target[fr]).norm(dim=-1).mean())


def main(run: Path, names: list[str]) -> None:
    cfg, wts = CONFIG, WEIGHTS
    rows = []
    for name, t0, d, tr, p, sel in each_identity(run, names):
        fr = torch.as_tensor(sel)
        B = p.basis.double()
        target, _ = actuation_targets(d.hexmesh, d.lattice_fit[sel], p.R, cfg)
        M = (B * wts).reshape(len(B), -1).T
        best = torch.linalg.lstsq(M, (target.double() * wts).reshape(len(sel), -1).T).solution.T  # (T,K)

        b = p.weights[fr].double()
        e_rig, e_span = face_error(tr, sel, b), face_error(tr, sel, best)
        jaw = jaw_to_identity(rigid_from6(b @ p.jaw_basis.double()), torch.as_tensor(d.jaw_frame))
        P = p.jaw_points
        e_jaw = float((rigid_transform(jaw, P) - rigid_transform(p.jaw_target[fr], P)).norm(dim=-1).mean())
        e_rest = float((P[None] - rigid_transform(p.jaw_target[fr], P)).norm(dim=-1).mean())
        e_lin = float(np.mean(np.load(run / "results" / name / "project_blendshapes/weights.npz")
                              ["train_residual_mm"][sel]))  # fmt: skip
        rows.append((e_rig, e_span, e_lin, e_jaw, e_rest))
        print(f"{name}: actuation rig {e_rig:.4f} mm, best mixing in its span {e_span:.4f} mm, linear rig "
              f"{e_lin:.4f} mm; jaw rig {e_jaw:.3f} mm (rest jaw {e_rest:.3f}) on {len(sel)} validation frames "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    m = np.mean(rows, axis=0)
    print(f"mean: actuation rig {m[0]:.4f} mm, best mixing {m[1]:.4f} mm, linear rig {m[2]:.4f} mm; jaw rig "
          f"{m[3]:.3f} mm (rest {m[4]:.3f})")  # fmt: skip


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:] or ["id0", "id1", "id2", "id3", "id4", "id5"])

"""The 'actuation rig' on the validation frames: how far a linear blend of inverted actuations goes, no learning.

    python bench/actuation_rig.py RUN_DIR [id0 id1 ...]

Per identity: the lattice fitted to each of its K static expressions (physface.inversion.fit_lattice),
A*_k = S(F) inverted, and for every validation frame (the last sequence of its training capture, as the training
holds it out) the simulation of ``A(b) = I + sum_k b_k (A*_k - I)`` with the frame's projected blendweights b and
its tracked mandible. Prints its mean per-vertex error against the capture next to the linear blendshape rig's on
the same frames (project_blendshapes' residuals). The test split is not read.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from physface.embedding import Embedding
from physface.inversion import InversionConfig, fit_lattice, stretch_targets
from physface.io import load_npz
from physface.lattice import HexMesh
from physface.sim import ShapeTargetingSim, SimConfig
from physface.simulate import BoneAttachment


def main(run: Path, names: list[str]) -> None:
    torch.set_num_threads(1)
    rows = []
    for name in names:
        t0 = time.perf_counter()
        r = run / "results" / name
        mesh = HexMesh.from_npz(r / "voxelize/hexmesh.npz")
        emb = Embedding.from_npz(r / "voxelize/embedding.npz", n_hexes=mesh.n_hexes)
        expr = load_npz(r / "capture/expressions.npz", required=("face", "mandible"))
        cap = load_npz(r / "capture/train.npz", required=("face", "mandible", "sequence"))
        w = load_npz(r / "project_blendshapes/weights.npz", required=("train_weights", "train_residual_mm"))
        W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
        bones = BoneAttachment.from_embedding(mesh, emb)
        K = len(expr["face"])
        xk = fit_lattice(mesh, W, bones, expr["face"], expr["mandible"], np.arange(K), InversionConfig())["x"]
        D = stretch_targets(mesh, torch.as_tensor(xk))[0] - torch.eye(3, dtype=torch.float64)
        sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-5), attachment=bones.W)
        val = np.flatnonzero(cap["sequence"] == cap["sequence"][-1])
        errs = []
        for s in range(0, len(val), 10):
            idx = val[s : s + 10]
            b = torch.as_tensor(w["train_weights"][idx])
            A = torch.eye(3, dtype=D.dtype) + torch.einsum("tk,khqij->thqij", b, D)
            x, _, _ = sim.forward(A, bones.targets(torch.as_tensor(cap["mandible"][idx])))
            face = np.stack([W @ xt for xt in x.numpy()])
            errs.append(np.linalg.norm(face - cap["face"][idx], axis=-1).mean(1))
        e, rig = np.concatenate(errs).mean(), w["train_residual_mm"][val].mean()
        rows.append((name, e, rig))
        print(f"{name}: actuation rig {e:.4f} mm, linear rig {rig:.4f} mm on {len(val)} validation frames "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    e, rig = np.mean([r[1] for r in rows]), np.mean([r[2] for r in rows])
    print(f"mean: actuation rig {e:.4f} mm, linear rig {rig:.4f} mm (ratio {e / rig:.3f})")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:] or ["id0", "id1", "id2", "id3", "id4", "id5"])

"""A kernel mixing of the actuation basis: the rows' weights as a kernel ridge map of the blendweights.

    python bench/actuation_kernel.py RUN_DIR J [id0 id1 ...]

Per identity: its actuation basis (the K static expressions' inverted actuations) plus the J principal components
of what they miss in the training frames' A* (physface.train.frame_components), each training frame's weights on
these K + J rows (least squares), and a map from the blendweights to the weights: ``[1, b] W`` (ridge) plus an RBF
kernel ridge on its residual (physface.kernel_mixing.KernelMixing.fit: the training frames' last sequence chooses
the kernel width and ridge weight by the mixed actuations' error, then it is refitted on all), and the linear
part alone; scored on the validation frames (10, the training capture's last
sequence) by the simulated face with the tracked mandible. The test split is not read.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from actuation_mixing import features
from actuation_pca import face_error
from actuation_rig import CONFIG, each_identity
from physface.kernel_mixing import KernelMixing, basis_weights
from physface.train import actuation_targets, frame_components


def main(run: Path, J: int, names: list[str]) -> None:
    cfg = CONFIG
    for name, t0, d, tr, p, sel in each_identity(run, names):
        T_tr = actuation_targets(d.hexmesh, d.lattice_fit[p.train_idx], p.R, cfg)[0].double()
        T_val = actuation_targets(d.hexmesh, d.lattice_fit[sel], p.R, cfg)[0].double()
        basis = p.basis.double()
        rows = torch.cat([basis, frame_components(basis.float(), T_tr.float(), J, name)[0].double()]) if J else basis
        (Y, G), (Yv, _) = basis_weights(rows, T_tr), basis_weights(rows, T_val)
        Y, Yv = Y.double(), Yv.double()
        b_all = p.weights.double().numpy()
        b_tr, b_val = b_all[p.train_idx], b_all[sel]
        seq = np.asarray(d.sequence)[p.train_idx]
        hold = torch.as_tensor(seq == list(dict.fromkeys(seq.tolist()))[-1])
        out = [f"{name} J={J}: span oracle {face_error(tr, sel, torch.einsum('tr,rni->tni', Yv, rows)):.4f}"]
        km = KernelMixing.fit(torch.as_tensor(b_tr), Y, hold.numpy(), name, metric=G)
        c = km(torch.as_tensor(b_val))
        e = face_error(tr, sel, torch.einsum("tr,rni->tni", c, rows))
        out.append(f"kernel (physface.kernel_mixing, gamma {km.gamma:g}) {e:.4f}")
        P = torch.as_tensor(features(b_tr, "linear"))
        W = torch.linalg.solve(P.T @ P + 0.1 * torch.eye(P.shape[1], dtype=P.dtype), P.T @ Y)
        c = torch.as_tensor(features(b_val, "linear")) @ W
        out.append(f"linear {face_error(tr, sel, torch.einsum('tr,rni->tni', c, rows)):.4f}")
        print("; ".join(out) + f" ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logging.getLogger("physface.kernel_mixing").setLevel(logging.INFO)
    main(Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:] or ["id0", "id1", "id2", "id3", "id4", "id5"])

"""An actuation rig regressed on the performances: per Gauss point, A*_t (or log A*_t) as a map of the blendweights.

    python bench/actuation_regress.py RUN_DIR [id0 id1 ...]

Per identity: the inverted actuations A*_t of its training frames (fit_lattice), and per Gauss point and component
a ridge regression ``A*_t - I ~ phi(b_t) W`` (``lin``: in A - I; ``log``: in log A) on the blendweights' features
phi (``linear`` [1, b]; ``quadratic`` [1, b, b^2, b_i b_j]); one Gram matrix serves every point. Fitted on the
training frames but their last sequence, which chooses the ridge weight; then refitted on all of them and scored
on the validation frames (the training capture's last sequence, 10 evenly strided, as the training validates)
by the simulated face against the capture with the tracked mandible; ``lin/krr``: the linear map plus an RBF kernel
ridge on its residual (kernel width and ridge weight chosen on that sequence). Beside them the static
expressions' actuation rig (``c = b``) and the linear blendshape rig on the same frames. The test split is not
read.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from actuation_mixing import features
from actuation_pca import face_error, from_log, to_log
from actuation_rig import CONFIG, each_identity
from actuation_rig import face_error as rig_error
from physface.train import actuation_targets


def ridge_all(P: np.ndarray, F: torch.Tensor, lam: float) -> torch.Tensor:
    """W (p, m) minimizing |P W - F|^2 + lam |W[1:]|^2 (the constant column unpenalized)."""
    Pt = torch.as_tensor(P)
    reg = lam * torch.eye(P.shape[1], dtype=Pt.dtype)
    reg[0, 0] = 0.0
    return torch.linalg.solve(Pt.T @ Pt + reg, Pt.T @ F)


def krr_fit(b: np.ndarray, F: torch.Tensor, gamma: float, lam: float):
    """Kernel ridge on [linear ridge residual]: F ~ [1, b] W_lin + k(b, b_i) alpha, an RBF kernel (gamma per unit
    squared distance over K weights)."""
    P = features(b, "linear")
    W_lin = ridge_all(P, F, 0.1)
    R = F - torch.as_tensor(P) @ W_lin
    Kb = torch.as_tensor(np.exp(-gamma * ((b[:, None] - b[None]) ** 2).sum(-1)))
    alpha = torch.linalg.solve(Kb + lam * torch.eye(len(b), dtype=Kb.dtype), R)
    return W_lin, alpha, b, gamma


def krr_predict(W, b_new: np.ndarray) -> torch.Tensor:
    W_lin, alpha, b, gamma = W
    k = torch.as_tensor(np.exp(-gamma * ((b_new[:, None] - b[None]) ** 2).sum(-1)))
    return torch.as_tensor(features(b_new, "linear")) @ W_lin + k @ alpha


def main(run: Path, names: list[str]) -> None:
    cfg = CONFIG
    rows = []
    for name, t0, d, tr, p, sel in each_identity(run, names):
        T_tr = actuation_targets(d.hexmesh, d.lattice_fit[p.train_idx], p.R, cfg)[0].double()
        T_val = actuation_targets(d.hexmesh, d.lattice_fit[sel], p.R, cfg)[0].double()
        n = T_tr.shape[1]
        b_all = p.weights.double().numpy()
        b_tr, b_val = b_all[p.train_idx], b_all[sel]
        seq = np.asarray(d.sequence)[p.train_idx]
        hold = seq == list(dict.fromkeys(seq.tolist()))[-1]
        e_lin = float(np.mean(np.load(run / "results" / name / "project_blendshapes/weights.npz")
                              ["train_residual_mm"][sel]))  # fmt: skip
        row = [e_lin, rig_error(tr, sel, p.weights[torch.as_tensor(sel)].double())]
        out = [f"{name}: linear rig {row[0]:.4f}, actuation rig {row[1]:.4f}, own A* {face_error(tr, sel, T_val):.4f}"]
        for space in ("lin", "log"):
            F = (to_log(T_tr) if space == "log" else T_tr).reshape(len(T_tr), -1)
            Fv = (to_log(T_val) if space == "log" else T_val).reshape(len(T_val), -1)
            for kind in ("linear", "quadratic"):
                P = features(b_tr, kind)
                scores = {}
                for lam in 10.0 ** np.arange(-3, 3):
                    W = ridge_all(P[~hold], F[torch.as_tensor(~hold)], lam)
                    scores[lam] = float(((torch.as_tensor(P[hold]) @ W - F[torch.as_tensor(hold)]) ** 2).mean())
                lam = min(scores, key=scores.get)
                W = ridge_all(P, F, lam)
                pred = (torch.as_tensor(features(b_val, kind)) @ W).reshape(len(sel), n, 6)
                rel = float(((pred.reshape(len(sel), -1) - Fv) ** 2).sum() / (Fv**2).sum())
                e = face_error(tr, sel, from_log(pred) if space == "log" else pred)
                row.append(e)
                out.append(f"{space}/{kind} (lam {lam:g}, rel {rel:.3f}) {e:.4f}")
        Ft = T_tr.reshape(len(T_tr), -1)
        Fvt = T_val.reshape(len(T_val), -1)
        best = None
        for gam in (0.0125, 0.025, 0.05, 0.1):
            for lam in (1e-3, 1e-2, 1e-1):
                W = krr_fit(b_tr[~hold], Ft[torch.as_tensor(~hold)], gam, lam)
                e = float(((krr_predict(W, b_tr[hold]) - Ft[torch.as_tensor(hold)]) ** 2).mean())
                if best is None or e < best[0]:
                    best = (e, gam, lam)
        _, gam, lam = best
        W = krr_fit(b_tr, Ft, gam, lam)
        pred = krr_predict(W, b_val)
        rel = float(((pred - Fvt) ** 2).sum() / (Fvt**2).sum())
        e = face_error(tr, sel, pred.reshape(len(sel), n, 6))
        row.append(e)
        out.append(f"lin/krr (gamma {gam:g}, lam {lam:g}, rel {rel:.3f}) {e:.4f}")
        rows.append(row)
        print("; ".join(out) + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
    m = np.mean(rows, axis=0)
    print("mean: " + " ".join(f"{v:.4f}" for v in m) + "  (linear rig, actuation rig, lin/linear, lin/quadratic, "
          "log/linear, log/quadratic, lin/krr)")  # fmt: skip


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:] or ["id0", "id1", "id2", "id3", "id4", "id5"])

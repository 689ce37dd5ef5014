"""How well a closed-form mixing of the actuation basis generalizes over blendweights (no network).

    python bench/actuation_mixing.py RUN_DIR [id0 id1 ...]

Per identity: the per-frame best weights c_t of the actuation basis (least squares against the frame's inverted
actuation A*_t, as bench/actuation_rig.py's ``span``) on every training frame; ridge maps c = phi(b) W from the
blendweights' features phi (``linear`` [1, b]; ``quadratic`` [1, b, b^2, b_i b_j]) fitted on the training frames
but their last sequence, the ridge weight chosen on that sequence; scored on the validation frames (the training
capture's last sequence, as the training holds it out) in the weights (mean squared error against their c_t) and
in mm (10 frames simulated with the tracked mandible). The test split is not read.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from actuation_rig import CONFIG, WEIGHTS, each_identity, face_error
from physface.train import actuation_targets


def features(b: np.ndarray, kind: str) -> np.ndarray:
    cols = [np.ones((len(b), 1)), b]
    if kind == "quadratic":
        i, j = np.triu_indices(b.shape[1], 1)
        cols += [b**2, b[:, i] * b[:, j]]
    return np.concatenate(cols, axis=1)


def ridge(P: np.ndarray, C: np.ndarray, lam: float, prior: np.ndarray) -> np.ndarray:
    """W minimizing |P W - C|^2 + lam |W - prior|^2 (prior: the c = b map)."""
    G = P.T @ P + lam * np.eye(P.shape[1])
    return np.linalg.solve(G, P.T @ C + lam * prior)


def main(run: Path, names: list[str]) -> None:
    cfg, wts = CONFIG, WEIGHTS
    rows = []
    for name, t0, d, tr, p, sel in each_identity(run, names):
        B = (p.basis.double() * wts).reshape(len(p.basis), -1)  # (K, n*6)
        G = B @ B.T

        def best(targets: torch.Tensor, B=B, G=G) -> np.ndarray:
            out = []
            for s in range(0, len(targets), 32):
                t = (targets[s : s + 32].double() * wts).reshape(len(targets[s : s + 32]), -1)
                out.append(torch.linalg.solve(G, B @ t.T).T)
            return torch.cat(out).numpy()

        c_train = best(actuation_targets(d.hexmesh, d.lattice_fit[p.train_idx], p.R, cfg)[0])
        val_t, _ = actuation_targets(d.hexmesh, d.lattice_fit[p.val_idx], p.R, cfg)
        c_val = best(val_t)
        b_all = p.weights.double().numpy()
        b_tr, b_val = b_all[p.train_idx], b_all[p.val_idx]
        seq = np.asarray(d.sequence)[p.train_idx]
        hold = seq == list(dict.fromkeys(seq.tolist()))[-1]
        K = b_all.shape[1]
        res = {"c=b": (np.mean((b_val - c_val) ** 2), b_all[sel])}
        for kind in ("linear", "quadratic"):
            P_tr, P_val = features(b_tr, kind), features(b_val, kind)
            prior = np.zeros((P_tr.shape[1], K))
            prior[1 : K + 1] = np.eye(K)
            scores = {}
            for lam in 10.0 ** np.arange(-4, 3):
                W = ridge(P_tr[~hold], c_train[~hold], lam, prior)
                scores[lam] = np.mean((P_tr[hold] @ W - c_train[hold]) ** 2)
            lam = min(scores, key=scores.get)
            W = ridge(P_tr, c_train, lam, prior)
            res[f"{kind} (lam {lam:g})"] = (np.mean((P_val @ W - c_val) ** 2), features(b_all[sel], kind) @ W)
        res["span (oracle)"] = (0.0, c_val[np.searchsorted(p.val_idx, sel)])
        line = []
        for key, (mse, c) in res.items():
            mm = face_error(tr, sel, torch.as_tensor(c))
            line.append((key, mse, mm))
        rows.append([r[2] for r in line])
        print(f"{name} ({len(p.train_idx)} training, {len(p.val_idx)} validation frames, "
              f"{time.perf_counter() - t0:.0f} s): "
              + "; ".join(f"{k}: weights mse {m:.4f}, {e:.4f} mm" for k, m, e in line), flush=True)  # fmt: skip
    print("mean mm: " + ", ".join(f"{k} {v:.4f}" for k, v in zip([r[0] for r in line], np.mean(rows, axis=0))))


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:] or ["id0", "id1", "id2", "id3", "id4", "id5"])

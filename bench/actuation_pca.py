"""A basis of the training frames' own inverted actuations (PCA), and how well its coefficients are learned.

    python bench/actuation_pca.py RUN_DIR [id0 id1 ...]

Per identity: the inverted actuations A*_t of its training frames (but the validation sequence), their principal
components (uncentred: the rest actuation is the origin) in ``A - I`` (``lin``) or in log A (``log``), J of them;
on the validation frames the simulated face (tracked mandible, 10 frames) for
``proj``: the frame's own A* projected on the J components (an oracle for the basis), and ``ridge``/``mlp``: the
coefficients predicted from the blendweights (a quadratic ridge map, and a 2 x 128 MLP), fitted on the training
frames but their last sequence, which chooses the ridge weight and the MLP's stopping step. The test split is not
read.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from actuation_mixing import features, ridge
from actuation_rig import CONFIG, WEIGHTS, each_identity
from physface.layer import simulate, sym_from6
from physface.networks import jaw_to_identity, rigid_from6
from physface.train import actuation_targets

IDX = torch.tensor([[0, 0], [1, 1], [2, 2], [1, 2], [0, 2], [0, 1]])


def sym_fn(a6: torch.Tensor, fn) -> torch.Tensor:
    """(..., 6) of A - I -> (..., 6) of fn applied to A's eigenvalues (log), or its inverse map for exp."""
    A = torch.eye(3, dtype=a6.dtype) + sym_from6(a6)
    w, Q = torch.linalg.eigh(A)
    M = Q @ torch.diag_embed(fn(w)) @ Q.transpose(-1, -2)
    return M[..., IDX[:, 0], IDX[:, 1]]


def to_log(a6):
    return sym_fn(a6, lambda w: torch.log(w.clamp_min(1e-3)))


def from_log(l6):
    w, Q = torch.linalg.eigh(sym_from6(l6))
    A = Q @ torch.diag_embed(torch.exp(w)) @ Q.transpose(-1, -2)
    return (A - torch.eye(3, dtype=A.dtype))[..., IDX[:, 0], IDX[:, 1]]


def face_error(tr, sel, a6, jaw=None):
    """Mean face error [mm] of identity 0's frames ``sel`` simulated with A - I = a6 (T,n,6) and the tracked
    mandible, or the jaw transforms ``jaw`` (T,4,4)."""
    p = tr.ids[0]
    Ac = torch.eye(3, dtype=torch.float64) + sym_from6(a6.double())
    A = Ac if p.R is None else p.R.double().transpose(1, 2)[None] @ Ac @ p.R.double()[None]
    with torch.no_grad():
        jaw = p.jaw_target[torch.as_tensor(sel)] if jaw is None else jaw
        x = simulate(p.sim, A.reshape(len(sel), p.sim.H, 8, 3, 3), p.bones.targets(jaw))
    return float((tr.embed_face(0, x) - p.target[torch.as_tensor(sel)]).norm(dim=-1).mean())


def mlp_fit(b_tr, q_tr, b_ho, q_ho, steps=4000, seed=0):
    torch.manual_seed(seed)
    K, J = b_tr.shape[1], q_tr.shape[1]
    net = torch.nn.Sequential(torch.nn.Linear(K, 128), torch.nn.SiLU(), torch.nn.Linear(128, 128), torch.nn.SiLU(),
                              torch.nn.Linear(128, J)).double()  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-5)
    bt, qt, bh, qh = (torch.as_tensor(v) for v in (b_tr, q_tr, b_ho, q_ho))
    best, state = np.inf, None
    for s in range(steps):
        opt.zero_grad()
        loss = ((net(bt) - qt) ** 2).mean()
        loss.backward()
        opt.step()
        if s % 50 == 0:
            with torch.no_grad():
                h = float(((net(bh) - qh) ** 2).mean())
            if h < best:
                best, state = h, (s, {k: v.clone() for k, v in net.state_dict().items()})
    net.load_state_dict(state[1])
    return net, state[0]


def main(run: Path, names: list[str], J: int) -> None:
    cfg, wts = CONFIG, WEIGHTS
    for name, t0, d, tr, p, sel in each_identity(run, names):
        T_tr = actuation_targets(d.hexmesh, d.lattice_fit[p.train_idx], p.R, cfg)[0].double()
        T_val = actuation_targets(d.hexmesh, d.lattice_fit[sel], p.R, cfg)[0].double()
        b_all = p.weights.double().numpy()
        b_tr, b_val = b_all[p.train_idx], b_all[sel]
        seq = np.asarray(d.sequence)[p.train_idx]
        hold = seq == list(dict.fromkeys(seq.tolist()))[-1]
        jaw_rig = jaw_to_identity(
            rigid_from6(torch.as_tensor(b_val) @ p.jaw_basis.double()), torch.as_tensor(d.jaw_frame)
        )
        out = [
            f"{name}: rest {face_error(tr, sel, torch.zeros_like(T_val)):.4f}",
            f"own A* {face_error(tr, sel, T_val):.4f} (jaw rig {face_error(tr, sel, T_val, jaw_rig):.4f})",
        ]
        for space in ("lin", "log"):
            X_tr = (to_log(T_tr) if space == "log" else T_tr) * wts
            X_val = (to_log(T_val) if space == "log" else T_val) * wts
            n = X_tr.shape[1]
            F_tr, F_val = X_tr.reshape(len(X_tr), -1), X_val.reshape(len(X_val), -1)
            w, V = torch.linalg.eigh(F_tr @ F_tr.T)
            order = torch.argsort(w, descending=True)[:J]
            comps = (V[:, order].T @ F_tr) / w[order].sqrt()[:, None]  # (J, n*6) orthonormal
            q_tr, q_val = (F_tr @ comps.T).numpy(), (F_val @ comps.T).numpy()

            def field(q, comps=comps, n=n, space=space):
                f = (torch.as_tensor(q) @ comps).reshape(len(q), n, 6) / wts
                return from_log(f) if space == "log" else f

            P_tr = features(b_tr, "quadratic")
            scores = {lam: np.mean((P_tr[hold] @ ridge(P_tr[~hold], q_tr[~hold], lam, 0 * np.zeros((P_tr.shape[1], J)))
                                    - q_tr[hold]) ** 2) for lam in 10.0 ** np.arange(-4, 3)}  # fmt: skip
            lam = min(scores, key=scores.get)
            W = ridge(P_tr, q_tr, lam, np.zeros((P_tr.shape[1], J)))
            q_ridge = features(b_val, "quadratic") @ W
            net, stop = mlp_fit(b_tr[~hold], q_tr[~hold], b_tr[hold], q_tr[hold])
            with torch.no_grad():
                q_mlp = net(torch.as_tensor(b_val)).numpy()

            def rel(q, q_val=q_val):
                return np.sum((q - q_val) ** 2) / np.sum(q_val**2)

            out.append(f"{space} J={J}: proj {face_error(tr, sel, field(q_val)):.4f}, ridge (lam {lam:g}, rel "
                       f"{rel(q_ridge):.3f}) {face_error(tr, sel, field(q_ridge)):.4f}, mlp (stop {stop}, rel "
                       f"{rel(q_mlp):.3f}) {face_error(tr, sel, field(q_mlp)):.4f} (jaw rig "
                       f"{face_error(tr, sel, field(q_mlp), jaw_rig):.4f})")  # fmt: skip
        print("; ".join(out) + f" ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    J = int(sys.argv[2])
    main(Path(sys.argv[1]), sys.argv[3:] or ["id0", "id1", "id2", "id3", "id4", "id5"], J)

"""The forward local step of shape targeting as one compiled loop over Gauss points (numba), for float64 on the CPU.

Per Gauss point it does what :meth:`physface.sim.ShapeTargetingSim.local_step` does with whole-array torch operations:
the deformation gradient from the hex's 8 nodes, ``M = F A``, the rotation of ``M`` by the warm-started Newton
iteration of :func:`physface.polar.polar_rotation` (the same steps, the same stop), ``P = R A``, the point's
``||F - P||^2`` and its share of the per-corner forces ``G^T P``. With the state in registers instead of one
array per component and operation it is several times faster on one core (bench/RESULTS.md). Points where the
warm iteration is not safe are flagged for the caller's cold path, as in ``polar_rotation``; where any is, the
forces are the caller's to redo.

Serial: physface's stages run one torch thread per job by default and Snakemake runs jobs side by side.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .polar import cayley_entries, rotation_step_terms

# the polar iteration's formulas, shared with the torch path, compiled for floats and inlined
_step_terms = njit(inline="always")(rotation_step_terms)
_cayley = njit(inline="always")(cayley_entries)


@njit(cache=True, fastmath=False, nogil=True)
def local_step(x, hexes, D, A, R0, step_tol, max_iter, F, R, P, e, unsafe, force):  # pragma: no cover (compiled)
    """x (T,N,3) nodes, hexes (H,8), D (8 q, 3 j, 8 k) Gauss gradients, A and R0 (3,3,T*H*8) component layout
    (item (t, h, q) at t*H*8 + h*8 + q). Writes F, R, P (3,3,T*H*8), e (T*H*8,) = ||F - P||^2, unsafe (T*H*8,)
    and force (H,8,3,T) = sum_q D_q^T P_q per corner (unweighted)."""
    T = x.shape[0]
    H = hexes.shape[0]
    f = np.empty((3, 3))
    a = np.empty((3, 3))
    m = np.empty((3, 3))
    r = np.empty((3, 3))
    y = np.empty((3, 3))
    c = np.empty((3, 3))
    p = np.empty((3, 3))
    corners = np.empty((8, 3))
    fh = np.empty((8, 3))  # the hex's corner forces
    for t in range(T):
        for h in range(H):
            for k in range(8):
                node = hexes[h, k]
                for u in range(3):
                    corners[k, u] = x[t, node, u]
                    fh[k, u] = 0.0
            for q in range(8):
                i = (t * H + h) * 8 + q
                for u in range(3):
                    for v in range(3):
                        s = 0.0
                        for k in range(8):
                            s += corners[k, u] * D[q, v, k]
                        f[u, v] = s
                        a[u, v] = A[u, v, i]
                        r[u, v] = R0[u, v, i]
                for u in range(3):
                    for v in range(3):
                        m[u, v] = f[u, 0] * a[0, v] + f[u, 1] * a[1, v] + f[u, 2] * a[2, v]
                bad = False
                for _ in range(max_iter):
                    for u in range(3):
                        for v in range(3):
                            y[u, v] = r[0, u] * m[0, v] + r[1, u] * m[1, v] + r[2, u] * m[2, v]
                    # Newton step w = (tr(S) I - S)^-1 vee(Y - Y^T), S = sym(Y); R <- R cay(w) (polar_rotation)
                    n0, n1, n2, dB, definite = _step_terms(y[0, 0], y[0, 1], y[0, 2], y[1, 0], y[1, 1], y[1, 2],
                                                           y[2, 0], y[2, 1], y[2, 2])  # fmt: skip
                    if not definite:
                        bad = True
                        break
                    w0, w1, w2 = n0 / dB, n1 / dB, n2 / dB
                    wmax = max(abs(w0), abs(w1), abs(w2))
                    if not wmax < 0.5:
                        bad = True
                        break
                    (c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2],
                     c[2, 0], c[2, 1], c[2, 2]) = _cayley(w0, w1, w2)  # fmt: skip
                    for u in range(3):
                        r0, r1, r2 = r[u, 0], r[u, 1], r[u, 2]
                        for v in range(3):
                            r[u, v] = r0 * c[0, v] + r1 * c[1, v] + r2 * c[2, v]
                    if wmax <= step_tol:
                        break
                unsafe[i] = bad
                acc = 0.0
                for u in range(3):
                    for v in range(3):
                        pv = r[u, 0] * a[0, v] + r[u, 1] * a[1, v] + r[u, 2] * a[2, v]
                        p[u, v] = pv
                        F[u, v, i] = f[u, v]
                        R[u, v, i] = r[u, v]
                        P[u, v, i] = pv
                        d = f[u, v] - pv
                        acc += d * d
                e[i] = acc
                for k in range(8):
                    for u in range(3):
                        fh[k, u] += p[u, 0] * D[q, 0, k] + p[u, 1] * D[q, 1, k] + p[u, 2] * D[q, 2, k]
            for k in range(8):
                for u in range(3):
                    force[h, k, u, t] = fh[k, u]

"""Sparse Cholesky factorization of the constant Projective Dynamics matrix, behind one small interface.

Backends (measured on our lattice matrices in bench/RESULTS.md, chosen in the README):
- ``cholmod``: SuiteSparse CHOLMOD through scikit-sparse (CPU; supernodal, fastest to factor here),
- ``cholespy``: cholespy (CPU and CUDA; solves take torch tensors on the factor's device),
- ``superlu``: scipy's SuperLU (a general LU; the slow baseline).
``auto`` picks CHOLMOD on the CPU when scikit-sparse is installed, cholespy otherwise (always on CUDA).
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp
import torch

log = logging.getLogger("physface.linsolve")

BACKENDS = ("auto", "cholmod", "cholespy", "superlu")


def cholmod_available() -> bool:
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


class Factor:
    """A factorization of a sparse SPD matrix ``K`` (n,n). ``solve(B)`` takes and returns (n,k) torch tensors."""

    backend: str
    factor_seconds: float

    def __init__(self, K: sp.spmatrix, backend: str = "auto", device: torch.device | str = "cpu"):
        device = torch.device(device)
        if backend not in BACKENDS:
            raise ValueError(f"unknown linear solver backend {backend!r}; expected one of {BACKENDS}")
        if backend == "auto":
            backend = "cholmod" if device.type == "cpu" and cholmod_available() else "cholespy"
        if backend in ("cholmod", "superlu") and device.type != "cpu":
            raise ValueError(f"backend {backend!r} runs on the CPU only; use cholespy on {device}")
        self.backend, self.device, self.n = backend, device, K.shape[0]
        K = sp.csc_matrix(K)
        t0 = time.perf_counter()
        if backend == "cholmod":
            from sksparse.cholmod import cholesky

            self._f = cholesky(K)
        elif backend == "cholespy":
            from cholespy import CholeskySolverD, MatrixType

            coo = K.tocoo()
            self._f = CholeskySolverD(
                self.n,
                torch.as_tensor(coo.row.astype(np.int32), device=device),
                torch.as_tensor(coo.col.astype(np.int32), device=device),
                torch.as_tensor(coo.data.astype(np.float64), device=device),
                MatrixType.COO,
            )
        else:
            from scipy.sparse.linalg import splu

            self._f = splu(K)
        self.factor_seconds = time.perf_counter() - t0
        log.debug("factored %d x %d (%d nnz) with %s in %.3f s", self.n, self.n, K.nnz, backend, self.factor_seconds)

    def solve(self, B: torch.Tensor) -> torch.Tensor:
        """Solve ``K X = B`` for B (n,k) float64 on this factor's device."""
        if B.shape[0] != self.n:
            raise ValueError(f"right-hand side must have {self.n} rows, got {tuple(B.shape)}")
        if self.backend == "cholespy":
            B = B.contiguous()
            if self.device.type == "cuda" and B.ndim == 2 and B.shape[1] > 128:
                return torch.cat([self.solve(B[:, i : i + 128]) for i in range(0, B.shape[1], 128)], dim=1)
            X = torch.empty_like(B)
            self._f.solve(B, X)
            return X
        Bn = B.detach().cpu().numpy()
        Xn = self._f(Bn) if self.backend == "cholmod" else self._f.solve(np.asfortranarray(Bn))
        return torch.from_numpy(np.ascontiguousarray(Xn)).to(B.device)


def solve_symmetric(K: sp.spmatrix, b: np.ndarray) -> tuple[np.ndarray, str]:
    """Solve ``K x = b`` once for an assembled sparse symmetric K (n,n) and b (n,) or (n,k) [numpy]: CHOLMOD's
    Cholesky factorization where it is installed and K is positive definite (3.5 s against SuperLU's 43 s on a
    33k-DOF head lattice), else SuperLU (an indefinite K: an equilibrium that is not a minimum).
    Returns (x, the backend used)."""
    factor = None
    if cholmod_available():
        from sksparse.cholmod import CholmodNotPositiveDefiniteError

        try:
            factor = Factor(K, backend="cholmod")
        except CholmodNotPositiveDefiniteError:
            log.debug("the %d x %d system is not positive definite; SuperLU instead", K.shape[0], K.shape[0])
    if factor is None:
        factor = Factor(K, backend="superlu")
    b = np.asarray(b, np.float64)
    x = factor.solve(torch.from_numpy(np.ascontiguousarray(b.reshape(b.shape[0], -1)))).numpy()
    return x.reshape(b.shape), factor.backend


def minres_solve(apply_H, apply_M, b: np.ndarray, rtol: float, max_iter: int) -> tuple[np.ndarray | None, int, float]:
    """Solve ``H x = b`` by preconditioned MINRES (scipy) for a symmetric, possibly indefinite H given as
    ``apply_H`` (v (n,) -> H v) and an SPD preconditioner ``apply_M`` (r -> M^-1 r), to the true relative residual
    ``||H x - b|| <= rtol ||b||``. MINRES stops on the preconditioned residual, so the true one is checked and the
    stop tightened by their ratio (restarting from the iterate) while iterations are left.
    Returns (x, iterations, the true relative residual), x None when the tolerance is not met within ``max_iter``."""
    from scipy.sparse.linalg import LinearOperator, minres

    b = np.asarray(b, np.float64)
    n = b.shape[0]
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    Hop = LinearOperator((n, n), matvec=apply_H, dtype=np.float64)
    Mop = LinearOperator((n, n), matvec=apply_M, dtype=np.float64)
    count = [0]

    def tick(_xk):
        count[0] += 1

    x, inner, rel = None, 0.1 * rtol, 1.0
    for _ in range(4):
        left = max_iter - count[0]
        if left <= 0:
            break
        x, _ = minres(Hop, b, x0=x, rtol=inner, maxiter=left, M=Mop, callback=tick)
        rel = float(np.linalg.norm(apply_H(x) - b)) / bnorm
        if rel <= rtol:
            return x, count[0], rel
        inner *= 0.5 * rtol / rel
    return None, count[0], rel

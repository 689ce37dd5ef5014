"""Actuation fields on a lattice's Gauss points: identity and smooth random fields ``A = expm(S)``.

Layout: (T,H,8,3,3) float64 symmetric, Gauss point q of hex e next to its corner q (VTK order).
"""

from __future__ import annotations

import numpy as np
import torch

from .lattice import HexMesh


def identity_actuation(T: int, H: int, device="cpu") -> torch.Tensor:
    """(T,H,8,3,3) identity actuations (the rest state)."""
    return torch.eye(3, dtype=torch.float64, device=device).repeat(T, H, 8, 1, 1)


def smooth_random_actuation(
    mesh: HexMesh, seed: int = 0, modes: int = 4, eig_range=(0.8, 1.25), scale: float = 1.0
) -> torch.Tensor:
    """A (1,H,8,3,3) = expm(s S): S symmetric, a sum of ``modes`` low-frequency cosine modes over the lattice.

    S is normalized so the eigenvalues of A = expm(S) lie in ``eig_range``; ``scale`` multiplies S afterwards
    (1.05 gives the 5%-perturbed field of the benchmarks). Deterministic for a given seed.
    """
    rng = np.random.default_rng(seed)
    X = mesh.gauss_points().reshape(-1, 3)
    ext = np.maximum(np.ptp(mesh.nodes, axis=0), mesh.spacing)
    S = np.zeros((len(X), 3, 3))
    for _ in range(modes):
        k = np.pi * rng.integers(0, 3, size=3) / ext  # at most one period across the lattice
        C = rng.normal(size=(3, 3))
        S += np.cos(X @ k + rng.uniform(0, 2 * np.pi))[:, None, None] * 0.5 * (C + C.T)
    ev = np.linalg.eigvalsh(S)
    lo, hi = np.log(eig_range[0]), np.log(eig_range[1])
    S *= min(hi / max(ev.max(), 1e-12), lo / min(ev.min(), -1e-12)) * scale
    return torch.linalg.matrix_exp(torch.as_tensor(S)).reshape(1, mesh.n_hexes, 8, 3, 3)

"""Synthetic identities: smooth, non-folding deformations ``psi`` of the canonical template (method.md section 6).

    psi(X) = X + L (X - c) + sum_j a_j exp(-|X - p_j|^2 / (2 s_j^2))

with ``L`` (3,3) a small linear part about the centre ``c``, and Gaussian radial modes (centre ``p_j`` [mm], width
``s_j`` [mm], vector amplitude ``a_j`` [mm]): semantic ones (jaw width, lip thickness, nose, chin, cheeks,
forehead) plus a few random wide ones, placed in the procedural template's frame and carried onto the template in
use. The same ``psi`` moves every template mesh, so identities are in exact
topological correspondence with the template (the canonical space of the paper, section 4.2) and with each
other. ``psi`` is checked not to fold (``det d psi / dX > 0`` on sample points); ``psi^{-1}`` is evaluated by
Newton iterations started from a fixed-point step.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .template import JAW_AXIS, JAW_ORIGIN, MOUTH_Y, Template


def rng_for(seed: int, *names: str) -> np.random.Generator:
    """A generator that depends only on the seed and the given names (stable across processes and platforms)."""
    words = [int(seed) & 0xFFFFFFFF, (int(seed) >> 32) & 0xFFFFFFFF]
    for n in names:
        words.extend(np.frombuffer(hashlib.sha256(n.encode()).digest()[:8], dtype=np.uint32).tolist())
    return np.random.default_rng(np.random.SeedSequence(words))


@dataclass(frozen=True)
class IdentityParams:
    """Parameters of ``psi`` (all mm): linear (3,3), centre (3,), rbf_centers (J,3), rbf_sigma (J,), rbf_amp (J,3)."""

    linear: np.ndarray
    centre: np.ndarray
    rbf_centers: np.ndarray
    rbf_sigma: np.ndarray
    rbf_amp: np.ndarray

    def to_arrays(self, prefix: str = "psi_") -> dict[str, np.ndarray]:
        return {prefix + k: np.asarray(getattr(self, k), np.float64)
                for k in ("linear", "centre", "rbf_centers", "rbf_sigma", "rbf_amp")}  # fmt: skip

    @classmethod
    def from_arrays(cls, d, prefix: str = "psi_") -> IdentityParams:
        return cls(**{k: np.asarray(d[prefix + k], np.float64)
                      for k in ("linear", "centre", "rbf_centers", "rbf_sigma", "rbf_amp")})  # fmt: skip

    def scaled(self, s: float) -> IdentityParams:
        return IdentityParams(self.linear * s, self.centre, self.rbf_centers, self.rbf_sigma, self.rbf_amp * s)


def psi(p: IdentityParams, X: np.ndarray) -> np.ndarray:
    """Canonical -> identity: X (n,3) [mm] -> x (n,3) [mm]."""
    X = np.asarray(X, np.float64)
    D = X[:, None, :] - p.rbf_centers[None]
    g = np.exp(-np.einsum("njc,njc->nj", D, D) / (2 * p.rbf_sigma**2))
    return X + (X - p.centre) @ p.linear.T + g @ p.rbf_amp


def psi_jacobian(p: IdentityParams, X: np.ndarray) -> np.ndarray:
    """d psi / dX at X (n,3): (n,3,3), J[n, i, j] = d psi_i / d X_j."""
    X = np.asarray(X, np.float64)
    D = X[:, None, :] - p.rbf_centers[None]
    g = np.exp(-np.einsum("njc,njc->nj", D, D) / (2 * p.rbf_sigma**2))
    grad = -D * (g / p.rbf_sigma**2)[..., None]  # (n,J,3) gradient of each Gaussian
    return np.eye(3) + p.linear + np.einsum("ji,njk->nik", p.rbf_amp, grad)


def psi_inverse(p: IdentityParams, x: np.ndarray, tol: float = 1e-10, max_iter: int = 50) -> np.ndarray:
    """Identity -> canonical: X = psi^{-1}(x) for x (n,3) [mm], to ``tol`` mm (Newton; raises if it fails)."""
    x = np.asarray(x, np.float64)
    X = x.copy()
    for _ in range(3):  # fixed point X <- x - u(X): a good start for Newton
        X = x - (psi(p, X) - X)
    for _ in range(max_iter):
        r = psi(p, X) - x
        if np.abs(r).max(initial=0.0) <= tol:
            return X
        X = X - np.linalg.solve(psi_jacobian(p, X), r[..., None])[..., 0]
    err = np.abs(psi(p, X) - x).max(initial=0.0)
    if err > 1e3 * tol:
        raise RuntimeError(f"psi^-1 did not converge (max residual {err:.3g} mm)")
    return X


def _semantic_modes(rng: np.random.Generator, scale: float):
    """(centres, sigmas, amplitudes) of the named modes with random coefficients."""
    C, S, A = [], [], []

    def add(c, s, a):
        C.append(c)
        S.append(s)
        A.append(a)

    n = lambda sd: scale * sd * rng.standard_normal()  # noqa: E731
    jaw = n(3.0)  # jaw width (mirrored)
    for s in (-1, 1):
        add((s * 33, -38, 0), 18.0, (s * jaw, 0, 0))
    add((0, MOUTH_Y + 5, 50), 8.0, (0, n(0.4), n(1.5)))  # upper lip thickness
    add((0, MOUTH_Y - 5, 49), 8.0, (0, n(0.4), n(1.5)))  # lower lip thickness
    add((0, 5, 58), 10.0, (0, n(1.5), n(3.0)))  # nose
    add((0, -48, 45), 14.0, (0, n(2.0), n(3.0)))  # chin
    cheek = (n(2.0), n(2.0))
    for s in (-1, 1):
        add((s * 30, 8, 40), 14.0, (s * cheek[0], 0, cheek[1]))
    add((0, 50, 40), 20.0, (0, 0, n(3.0)))  # forehead
    return C, S, A


def sample_identity(seed: int, name: str, scale: float = 1.0, n_random: int = 4,
                    template: Template | None = None) -> IdentityParams:  # fmt: skip
    """The deformation of identity ``name``: deterministic in (seed, name); ``scale`` multiplies every amplitude.

    The modes are drawn in the procedural template's frame; on another ``template`` (None: the procedural one)
    their centres are carried over by :meth:`Template.place` and their widths and amplitudes scaled by
    :attr:`Template.scale`. Shrinks the amplitudes until ``det d psi/dX >= 0.5`` on a dense sample of the
    template's bounding box.
    """
    rng = rng_for(seed, "identity", name)
    lin = scale * np.diag(rng.normal(0.0, 0.05, 3)) + scale * rng.normal(0.0, 0.015, (3, 3))
    C, S, A = _semantic_modes(rng, scale)
    lo, hi = np.array([-55.0, -66.0, -22.0]), np.array([55.0, 82.0, 65.0])
    for _ in range(n_random):
        C.append(rng.uniform(lo, hi))
        S.append(rng.uniform(20.0, 32.0))
        A.append(scale * rng.normal(0.0, 2.0, 3))
    p = IdentityParams(np.asarray(lin), np.array([0.0, 8.0, 20.0]), np.asarray(C, np.float64),
                       np.asarray(S, np.float64), np.asarray(A, np.float64))  # fmt: skip
    if template is not None and template.source != "procedural":
        s = template.scale
        p = IdentityParams(p.linear, template.place(p.centre), template.place(p.rbf_centers), s * p.rbf_sigma,
                           s * p.rbf_amp)  # fmt: skip
        V = np.concatenate([V for V, _ in template.meshes().values()])
        lo, hi = V.min(0), V.max(0)
    grid = np.stack(np.meshgrid(*[np.linspace(lo[i] - 5, hi[i] + 5, 16) for i in range(3)], indexing="ij"), -1)
    Q = np.concatenate([grid.reshape(-1, 3), np.asarray(p.rbf_centers)])
    for _ in range(20):
        if np.linalg.det(psi_jacobian(p, Q)).min() >= 0.5:
            return p
        p = p.scaled(0.7)
    raise RuntimeError(f"could not make a non-folding deformation for identity {name!r}")


def min_jacobian_det(p: IdentityParams, X: np.ndarray) -> float:
    """Smallest ``det d psi/dX`` over the points X (n,3) (> 0: the map does not fold there)."""
    return float(np.linalg.det(psi_jacobian(p, X)).min())


def identity_meshes(p: IdentityParams, template: Template) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The identity's neutral face, skull and mandible: psi of the template's vertices, the template's triangles."""
    return {k: (psi(p, V), F) for k, (V, F) in template.meshes().items()}


def jaw_frame(p: IdentityParams, origin=JAW_ORIGIN, axis=JAW_AXIS) -> np.ndarray:
    """(4,4) identity jaw frame -> world: origin psi(o), x axis along d psi * hinge axis, z forward (orthonormal);
    origin and axis: the template's hinge (default: the procedural one's)."""
    o = psi(p, origin[None])[0]
    J = psi_jacobian(p, origin[None])[0]
    ex = J @ axis
    ex /= np.linalg.norm(ex)
    fz = J @ np.array([0.0, 0.0, 1.0])
    ez = fz - (fz @ ex) * ex
    ez /= np.linalg.norm(ez)
    ey = np.cross(ez, ex)
    M = np.eye(4)
    M[:3, :3] = np.stack([ex, ey, ez], axis=1)
    M[:3, 3] = o
    return M

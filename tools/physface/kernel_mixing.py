"""A closed-form mixing of an identity's actuation basis: the rows' weights as a kernel ridge map of the blendweights.

The actuation basis (the K static expressions' inverted actuations, plus the network's basis_components) is mixed
by weights c(b). With ``train_actuation.kernel_mixing`` those weights start from a map fitted per identity to its
training frames: each frame's least-squares weights ``y_t`` of the basis against its inverted actuation A*_t,
regressed on the frame's blendweights ``b_t`` as

    c(b) = [1, b] W + sum_t k(b, b_t) alpha_t,        k(b, b') = exp(-gamma |b - b'|^2)

(a ridge-regularized linear part, and an RBF kernel ridge on its residual); gamma and the kernel's ridge weight
are chosen on the last sequence of the training frames (never the validation or test split), then the map is
refitted on every training frame. The network's MLP_c adds its output to it (basis_mixing). The style nonlinearity
of a performance (which expressions are active together, how each saturates) is what a linear blend misses and
what a few hundred frames of one identity teach a kernel map better than a network shared by every identity.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

log = logging.getLogger(__name__)

GAMMAS = (0.05, 0.1, 0.2, 0.4)
"""Kernel widths tried [per squared blendweight distance summed over the K weights]."""
RIDGES = (3e-3, 1e-2, 3e-2)
"""Ridge weights of the kernel part tried."""
LINEAR_RIDGE = 0.1
"""Ridge weight of the linear part (on its blendweight columns; the constant is not penalized)."""


class KernelMixing:
    """c(b) = [1, b] W + k(b, anchors) alpha: anchors (T,K), W (K+1,R), alpha (T,R) float32 tensors, gamma."""

    def __init__(self, anchors: torch.Tensor, lin: torch.Tensor, alpha: torch.Tensor, gamma: float):
        self.anchors, self.lin, self.alpha, self.gamma = anchors, lin, alpha, float(gamma)

    @property
    def rows(self) -> int:
        return self.alpha.shape[1]

    def __call__(self, b: torch.Tensor) -> torch.Tensor:
        """Mixing weights (T,R) of blendweights b (T,K)."""
        A = self.anchors.to(b)
        k = torch.exp(-self.gamma * torch.cdist(b, A).square())
        return self.lin[0].to(b) + b @ self.lin[1:].to(b) + k @ self.alpha.to(b)

    def to(self, device) -> KernelMixing:
        return KernelMixing(self.anchors.to(device), self.lin.to(device), self.alpha.to(device), self.gamma)

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}anchors": self.anchors.cpu().numpy().astype(np.float32),
                f"{prefix}lin": self.lin.cpu().numpy().astype(np.float32),
                f"{prefix}alpha": self.alpha.cpu().numpy().astype(np.float32),
                f"{prefix}gamma": np.float64(self.gamma)}  # fmt: skip

    @classmethod
    def from_arrays(cls, d, prefix: str) -> KernelMixing | None:
        """The map stored by :meth:`to_arrays` under ``prefix``, or None where the file holds none."""
        if f"{prefix}anchors" not in d:
            return None
        return cls(*(torch.as_tensor(np.asarray(d[f"{prefix}{n}"]), dtype=torch.float32)
                     for n in ("anchors", "lin", "alpha")), float(d[f"{prefix}gamma"]))  # fmt: skip

    @classmethod
    def fit(cls, b: torch.Tensor, y: torch.Tensor, hold: np.ndarray, name: str = "") -> KernelMixing:
        """The map of training frames' blendweights b (T,K) to their basis weights y (T,R); ``hold`` (T,) bool
        marks the frames that choose gamma and the ridge weight (fitted on the rest), after which it is refitted
        on all of them. Without held frames the middle of each grid is used."""
        b64, y64 = b.double().cpu(), y.double().cpu()
        hold = torch.as_tensor(np.asarray(hold, bool))
        choice = (GAMMAS[len(GAMMAS) // 2], RIDGES[len(RIDGES) // 2])
        held = "no held-out frames: the middle of the grid"
        if hold.any() and int((~hold).sum()) > b.shape[1] + 1:

            def score(gamma, lam):
                return float(((cls._solve(b64[~hold], y64[~hold], gamma, lam)(b64[hold]) - y64[hold]) ** 2).mean())

            scores = {(g, lam): score(g, lam) for g in GAMMAS for lam in RIDGES}
            choice = min(scores, key=scores.get)
            held = f"held-out weight error {scores[choice]:.4g} (the linear part alone {score(1.0, np.inf):.4g})"
        m = cls._solve(b64, y64, *choice)
        log.info("identity %s: kernel mixing of %d basis rows on %d frames, gamma %g, ridge %g; %s", name,
                 y.shape[1], len(b), choice[0], choice[1], held)  # fmt: skip
        return KernelMixing(m.anchors.float(), m.lin.float(), m.alpha.float(), m.gamma).to(b.device)

    @staticmethod
    def _solve(b: torch.Tensor, y: torch.Tensor, gamma: float, lam: float) -> KernelMixing:
        """Float64 fit; lam = inf: the linear part alone."""
        P = torch.cat([torch.ones(len(b), 1, dtype=b.dtype), b], 1)
        reg = LINEAR_RIDGE * torch.eye(P.shape[1], dtype=b.dtype)
        reg[0, 0] = 0.0
        lin = torch.linalg.solve(P.T @ P + reg, P.T @ y)
        if np.isinf(lam):
            alpha = torch.zeros_like(y)
        else:
            k = torch.exp(-gamma * torch.cdist(b, b).square())
            alpha = torch.linalg.solve(k + lam * torch.eye(len(b), dtype=b.dtype), y - P @ lin)
        return KernelMixing(b, lin, alpha, gamma)


class MixingBlend:
    """A blend of styles' mixings: c(b) = sum_s w_s c_s(b) (style blending; one style: its own map)."""

    def __init__(self, parts: list[tuple[float, KernelMixing]]):
        self.parts = parts

    def __call__(self, b: torch.Tensor) -> torch.Tensor:
        return sum(w * m(b) for w, m in self.parts)


def basis_weights(basis: torch.Tensor, targets: torch.Tensor, chunk: int = 64) -> torch.Tensor:
    """Each frame's least-squares weights (T,R) float32 of the basis rows (R,n,6) against its inverted actuation
    ``targets`` (T,n,6), in the Frobenius norm of the 3x3 actuations."""
    from .train import SYM6_WEIGHTS

    w = torch.tensor(SYM6_WEIGHTS, dtype=torch.float64, device=basis.device).sqrt()
    B = (basis.double() * w).reshape(len(basis), -1)
    G = B @ B.T
    G = G + 1e-9 * G.diagonal().mean() * torch.eye(len(G), dtype=G.dtype, device=G.device)
    out = []
    for s in range(0, len(targets), chunk):
        t = (targets[s : s + chunk].to(basis.device).double() * w).reshape(len(targets[s : s + chunk]), -1)
        out.append(torch.linalg.solve(G, B @ t.T).T)
    return torch.cat(out).to(torch.float32)

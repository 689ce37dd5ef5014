"""A closed-form mixing of an identity's actuation basis: the rows' weights as a kernel ridge map of the blendweights.

The actuation basis (the K static expressions' inverted actuations, plus the network's basis_components) is mixed
by weights c(b). With ``train_actuation.kernel_mixing`` those weights start from a map fitted per identity to its
training frames: each frame's least-squares weights ``y_t`` of the basis against its inverted actuation A*_t,
regressed on the frame's blendweights ``b_t`` as

    c(b) = [b, 0] + [1, b] W + sum_t k(b, b_t) alpha_t,        k(b, b') = exp(-gamma |b - b'|^2)

(the actuation rig ``[b, 0]``, a ridge-regularized linear correction, and an RBF kernel ridge on what is left; both
shrink towards the rig, so little data gives the rig back); gamma and the kernel's ridge weight are chosen on the
last sequence of the training frames (never the validation or test split), with the rig alone and its linear
correction alone among the candidates, then the map is refitted on every training frame. Without such a sequence
(or with fewer other frames than weights) the map is the rig. The network's MLP_c adds its output to it
(basis_mixing). The style nonlinearity of a performance (which expressions are active together, how each
saturates) is what a linear blend misses and what a few hundred frames of one identity teach a kernel map better
than a network shared by every identity.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

log = logging.getLogger(__name__)

GAMMAS = (0.05, 0.1, 0.2, 0.4, 0.8, 1.6)
"""Kernel widths tried [per squared blendweight distance summed over the K weights]."""
RIDGES = (3e-3, 1e-2, 3e-2, 0.1, 0.3)
"""Ridge weights of the kernel part tried."""
LINEAR_RIDGE = 0.1
"""Ridge weight of the linear part (on its blendweight columns; the constant is not penalized)."""


class KernelMixing:
    """c(b) = [1, b] W + k(b, anchors) alpha: anchors (T,K), W (K+1,R) (the rig [b, 0] included), alpha (T,R)
    float32 tensors, gamma."""

    def __init__(self, anchors: torch.Tensor, lin: torch.Tensor, alpha: torch.Tensor, gamma: float):
        self.anchors, self.lin, self.alpha, self.gamma = anchors, lin, alpha, float(gamma)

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
    def fit(cls, b: torch.Tensor, y: torch.Tensor, hold: np.ndarray, name: str = "",
            metric: torch.Tensor | None = None) -> KernelMixing:  # fmt: skip
        """The map of training frames' blendweights b (T,K) to their basis weights y (T,R); ``hold`` (T,) bool
        marks the frames that choose gamma and the ridge weight (fitted on the rest), after which it is refitted
        on all of them. The choice minimizes the held frames' error ``e^T M e`` in the metric M (R,R) (the basis
        rows' Gram matrix: the error of the mixed actuations; default the identity), reported relative to
        ``y^T M y``. Without held frames the middle of each grid is used."""
        b64, y64 = b.double().cpu(), y.double().cpu()
        M = torch.eye(y.shape[1], dtype=torch.float64) if metric is None else metric.double().cpu()
        hold = torch.as_tensor(np.asarray(hold, bool))
        rig = (None, np.inf, np.inf)  # (gamma, linear ridge, kernel ridge): the rig alone
        choice, held = rig, "no held-out sequence with enough frames beside it: the rig alone"
        if hold.any() and int((~hold).sum()) > b.shape[1] + 1:

            def sq(e):
                return float(torch.einsum("ti,ij,tj->", e, M, e))

            ref = max(sq(y64[hold]), 1e-300)
            candidates = [rig, (None, LINEAR_RIDGE, np.inf)]
            candidates += [(g, LINEAR_RIDGE, lam) for g in GAMMAS for lam in RIDGES]
            scores = {c: sq(cls._solve(b64[~hold], y64[~hold], *c)(b64[hold]) - y64[hold]) / ref for c in candidates}
            choice = min(scores, key=scores.get)
            held = (f"held-out relative actuation error {scores[choice]:.4g} (the rig {scores[rig]:.4g}, with its "
                    f"linear correction {scores[candidates[1]]:.4g})")
        m = cls._solve(b64, y64, *choice)
        what = "the rig" if choice[1] == np.inf else "a linear correction" if choice[2] == np.inf else \
            f"gamma {choice[0]:g}, ridge {choice[2]:g}"  # fmt: skip
        log.info("identity %s: kernel mixing of %d basis rows on %d frames: %s; %s", name, y.shape[1], len(b), what,
                 held)  # fmt: skip
        return KernelMixing(m.anchors.float(), m.lin.float(), m.alpha.float(), m.gamma).to(b.device)

    @staticmethod
    def _solve(b: torch.Tensor, y: torch.Tensor, gamma: float | None, linear_ridge: float,
               ridge: float) -> KernelMixing:  # fmt: skip
        """Float64 fit of y (T,R) on b (T,K) over the rig [b, 0]; ridge weights inf: that part is 0."""
        T, K = b.shape
        P = torch.cat([torch.ones(T, 1, dtype=b.dtype), b], 1)
        lin = torch.zeros((K + 1, y.shape[1]), dtype=b.dtype)
        lin[1:, :K] = torch.eye(K, dtype=b.dtype)[:, : y.shape[1]]
        r = y - P @ lin
        if not np.isinf(linear_ridge):
            reg = linear_ridge * torch.eye(K + 1, dtype=b.dtype)
            reg[0, 0] = 0.0
            W = torch.linalg.solve(P.T @ P + reg, P.T @ r)
            lin, r = lin + W, r - P @ W
        alpha = torch.zeros_like(y)
        if not np.isinf(ridge):
            k = torch.exp(-gamma * torch.cdist(b, b).square())
            alpha = torch.linalg.solve(k + ridge * torch.eye(T, dtype=b.dtype), r)
        return KernelMixing(b, lin, alpha, 0.0 if gamma is None else gamma)


class MixingBlend:
    """A blend of styles' mixings: c(b) = sum_s w_s c_s(b) (style blending; one style: its own map)."""

    def __init__(self, parts: list[tuple[float, KernelMixing]]):
        self.parts = parts

    def __call__(self, b: torch.Tensor) -> torch.Tensor:
        return sum(w * m(b) for w, m in self.parts)


def basis_weights(basis: torch.Tensor, targets: torch.Tensor, chunk: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    """Each frame's least-squares weights (T,R) float32 of the basis rows (R,n,6) against its inverted actuation
    ``targets`` (T,n,6), in the Frobenius norm of the 3x3 actuations, and the rows' Gram matrix (R,R) float64 in
    that norm (the metric of KernelMixing.fit)."""
    from .train import sym6_weights

    w = sym6_weights(basis.shape[1], torch.float64, basis.device)
    B = basis.double().reshape(len(basis), -1) * w
    gram = B @ B.T
    G = gram + 1e-9 * gram.diagonal().mean() * torch.eye(len(gram), dtype=gram.dtype, device=gram.device)
    out = []
    for s in range(0, len(targets), chunk):
        t = targets[s : s + chunk].to(basis.device).double().flatten(1) * w
        out.append(torch.linalg.solve(G, B @ t.T).T)
    return torch.cat(out).to(torch.float32), gram

"""Ground-truth physics of the synthetic data: muscle actuation fields, the style map and the jaw model.

Muscles live in the canonical space (the template). Muscle m has a smooth support ``w_m(X)`` in [0,1] (a tube of
radius ``r_m`` around the segment origin -> insertion, or a ring around the mouth for the orbicularis oris) and
a unit fibre direction ``d_m(X)``. With activations ``a_m >= 0`` the actuation is volume preserving (method.md
section 6):

    A(X) = expm(-sum_m a_m w_m(X) (d_m d_m^T - (I - d_m d_m^T) / 2))          (trace of the exponent = 0)

so a muscle contracts along its fibres by ``exp(-a w)`` and thickens across them; ``a = 0`` gives ``A = I``.
In an identity's material space the field is warped as in Eq. 3 of the paper: ``A_id(x) = R^T A(X) R`` with
``X = psi^{-1}(x)`` and ``R = polar(d psi^{-1} / dx)``; since ``R^T expm(S) R = expm(R^T S R)`` only the fibre
directions are rotated (``d' = R^T d``).

Style: an identity's map from K blendweights ``b`` in [0,1]^K to the M muscle activations, the jaw opening angle
[rad] and the jaw protrusion [mm]: a shared semantic base matrix (expression k -> channels) perturbed per identity
(channel gains, left/right asymmetry, cross-talk, per-expression response exponents, pairwise interactions), then
a saturation ``a_max tanh(u / a_max)``:

    u = (b ** gamma) @ B_id + sum_p b_{k_p} b_{l_p} c_p,    a = a_max tanh(max(u, 0) / a_max)

The jaw rotates about the identity's hinge axis (the x axis of its jaw frame) and slides forward along its z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .identity import rng_for
from .template import MOUTH_Y, Template

#: ARKit-like names of the first 20 expressions; more are numbered ``expr20``, ``expr21``, ...
EXPRESSION_NAMES = (
    "jawOpen", "mouthSmile_L", "mouthSmile_R", "mouthFrown_L", "mouthFrown_R", "mouthPucker", "mouthFunnel",
    "mouthPress", "mouthUpperUp", "mouthLowerDown", "cheekPuff", "browDown_L", "browDown_R", "browInnerUp",
    "noseSneer_L", "noseSneer_R", "mouthStretch_L", "mouthStretch_R", "mouthRollLower", "jawForward",
)  # fmt: skip

# (name, origin, insertion) in the procedural template's frame [mm], x to the face's left; None = the orbicularis
# oris ring (the template's). Points are rough: carried onto the template in use (Template.place), snapped to its
# skin and moved inward by the muscle depth.
_MUSCLES = [
    ("zygomaticus_L", (38, 6, 36), (22, MOUTH_Y, 45)),
    ("zygomaticus_R", (-38, 6, 36), (-22, MOUTH_Y, 45)),
    ("levator_L", (14, 8, 50), (9, MOUTH_Y + 6, 52)),
    ("levator_R", (-14, 8, 50), (-9, MOUTH_Y + 6, 52)),
    ("depressor_L", (24, -50, 40), (21, MOUTH_Y - 3, 46)),
    ("depressor_R", (-24, -50, 40), (-21, MOUTH_Y - 3, 46)),
    ("buccinator_L", (44, -22, 16), (22, MOUTH_Y, 44)),
    ("buccinator_R", (-44, -22, 16), (-22, MOUTH_Y, 44)),
    ("mentalis", (0, -50, 44), (0, MOUTH_Y - 9, 50)),
    ("orbicularis_oris", None, None),
    ("frontalis_L", (20, 62, 36), (20, 34, 48)),
    ("frontalis_R", (-20, 62, 36), (-20, 34, 48)),
    ("corrugator_L", (6, 30, 54), (24, 34, 48)),
    ("corrugator_R", (-6, 30, 54), (-24, 34, 48)),
    ("nasalis_L", (8, 22, 56), (11, 2, 55)),
    ("nasalis_R", (-8, 22, 56), (-11, 2, 55)),
]
MUSCLE_NAMES = tuple(m[0] for m in _MUSCLES)
M_MUSCLES = len(_MUSCLES)
JAW_CHANNELS = ("jaw_angle", "jaw_protrusion")
ACTIVATION_EPS, ANGLE_EPS, PROTRUSION_EPS = 1e-4, 1e-5, 1e-4
"""Activations [-], jaw angles [rad] and protrusions [mm] smaller than these are set to exactly 0."""
_IDX = {n: i for i, n in enumerate(MUSCLE_NAMES + JAW_CHANNELS)}

# expression -> {channel: strength at b = 1} (muscle activations; jaw angle in rad; protrusion in mm). Strengths
# are pre-saturation (a = a_max tanh(u / a_max), a_max = 1 by default): the main muscle of an expression is driven
# past the knee (u ~ 1.2-1.6: about 0.85-0.9 a_max, while b = 0.5 already gives 0.55-0.65 a_max), its helpers stay
# near-linear, so the shape of an expression changes with its weight; expressions share muscles, so overlapping
# ones saturate each other; the jaw angle is driven by several expressions and saturates too.
_BASE = {
    "jawOpen": {
        "jaw_angle": 0.34,
        "jaw_protrusion": 0.8,
        "depressor_L": 0.3,
        "depressor_R": 0.3,
        "mentalis": 0.2,
        "orbicularis_oris": 0.15,
    },  # fmt: skip
    "mouthSmile_L": {"zygomaticus_L": 1.5, "buccinator_L": 0.4, "levator_L": 0.3, "orbicularis_oris": 0.1},
    "mouthSmile_R": {"zygomaticus_R": 1.5, "buccinator_R": 0.4, "levator_R": 0.3, "orbicularis_oris": 0.1},
    "mouthFrown_L": {"depressor_L": 1.4, "mentalis": 0.4, "buccinator_L": 0.2},
    "mouthFrown_R": {"depressor_R": 1.4, "mentalis": 0.4, "buccinator_R": 0.2},
    "mouthPucker": {"orbicularis_oris": 1.5, "mentalis": 0.3, "buccinator_L": 0.2, "buccinator_R": 0.2},
    "mouthFunnel": {
        "orbicularis_oris": 0.9,
        "levator_L": 0.4,
        "levator_R": 0.4,
        "depressor_L": 0.35,
        "depressor_R": 0.35,
        "jaw_angle": 0.1,
    },  # fmt: skip
    "mouthPress": {"orbicularis_oris": 0.8, "mentalis": 1.0, "buccinator_L": 0.3, "buccinator_R": 0.3},
    "mouthUpperUp": {"levator_L": 1.4, "levator_R": 1.4, "nasalis_L": 0.3, "nasalis_R": 0.3},
    "mouthLowerDown": {"depressor_L": 0.9, "depressor_R": 0.9, "mentalis": 0.3, "jaw_angle": 0.1},
    "cheekPuff": {
        "buccinator_L": 1.0,
        "buccinator_R": 1.0,
        "orbicularis_oris": 0.6,
        "zygomaticus_L": 0.2,
        "zygomaticus_R": 0.2,
    },  # fmt: skip
    "browDown_L": {"corrugator_L": 1.5, "frontalis_L": 0.2, "nasalis_L": 0.2},
    "browDown_R": {"corrugator_R": 1.5, "frontalis_R": 0.2, "nasalis_R": 0.2},
    "browInnerUp": {"frontalis_L": 1.2, "frontalis_R": 1.2, "corrugator_L": 0.4, "corrugator_R": 0.4},
    "noseSneer_L": {"nasalis_L": 1.5, "levator_L": 0.6, "corrugator_L": 0.2},
    "noseSneer_R": {"nasalis_R": 1.5, "levator_R": 0.6, "corrugator_R": 0.2},
    "mouthStretch_L": {"buccinator_L": 1.4, "depressor_L": 0.4, "zygomaticus_L": 0.3, "jaw_angle": 0.08},
    "mouthStretch_R": {"buccinator_R": 1.4, "depressor_R": 0.4, "zygomaticus_R": 0.3, "jaw_angle": 0.08},
    "mouthRollLower": {"mentalis": 1.3, "orbicularis_oris": 0.5, "depressor_L": 0.2, "depressor_R": 0.2},
    "jawForward": {"jaw_protrusion": 3.0, "jaw_angle": 0.06, "mentalis": 0.3},
}


def expression_names(K: int) -> list[str]:
    """K expression names: the ARKit-like list, truncated, or extended by ``expr20``, ``expr21``, ..."""
    return [EXPRESSION_NAMES[k] if k < len(EXPRESSION_NAMES) else f"expr{k}" for k in range(K)]


def base_matrix(K: int, seed: int) -> np.ndarray:
    """(K, M+2) shared semantic base: row k holds expression k's channel strengths (named rows from _BASE, the
    rest random sparse mixtures deterministic in the seed)."""
    C = M_MUSCLES + len(JAW_CHANNELS)
    B = np.zeros((K, C))
    rng = rng_for(seed, "base")
    for k, name in enumerate(expression_names(K)):
        if name in _BASE:
            for ch, v in _BASE[name].items():
                B[k, _IDX[ch]] = v
        else:
            pick = rng.choice(M_MUSCLES, size=3, replace=False)
            B[k, pick] = rng.uniform(0.3, 1.5, size=3)
    return B


# ------------------------------------------------------------------------------------------ muscles


@dataclass(frozen=True)
class Muscles:
    """M canonical muscles [mm]: origin/insertion (M,3) (NaN for the ring), radius (M,), is_ring (M,) bool,
    ring_centre (3,), ring_radii (2,) (x, y half axes) and ring_depth (z half extent) of the orbicularis oris."""

    names: tuple
    origin: np.ndarray
    insertion: np.ndarray
    radius: np.ndarray
    is_ring: np.ndarray
    ring_centre: np.ndarray
    ring_radii: np.ndarray
    ring_depth: float

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"muscle_names": np.array(self.names), "muscle_origin": self.origin,
                "muscle_insertion": self.insertion, "muscle_radius": self.radius, "muscle_is_ring": self.is_ring,
                "ring_centre": self.ring_centre, "ring_radii": self.ring_radii,
                "ring_depth": np.float64(self.ring_depth)}  # fmt: skip

    def support(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Support w (M,n) in [0,1] and unit fibre direction d (M,n,3) at canonical points X (n,3) [mm]."""
        X = np.asarray(X, np.float64)
        M, n = len(self.names), len(X)
        w = np.zeros((M, n))
        d = np.zeros((M, n, 3))
        for m in range(M):
            if self.is_ring[m]:
                q = X - self.ring_centre
                ax, ay = self.ring_radii
                rho = np.hypot(q[:, 0] / ax, q[:, 1] / ay)
                th = np.arctan2(q[:, 1] / ay, q[:, 0] / ax)
                w[m] = np.exp(-0.5 * ((rho - 1.0) * ay / self.radius[m]) ** 2 - 0.5 * (q[:, 2] / self.ring_depth) ** 2)
                t = np.stack([-ax * np.sin(th), ay * np.cos(th), np.zeros(n)], axis=1)
                d[m] = t / np.linalg.norm(t, axis=1, keepdims=True)
            else:
                a, b = self.origin[m], self.insertion[m]
                ab = b - a
                L2 = ab @ ab
                t = np.clip(((X - a) @ ab) / L2, 0.0, 1.0)
                dist2 = np.sum((X - (a + t[:, None] * ab)) ** 2, axis=1)
                w[m] = np.exp(-0.5 * dist2 / self.radius[m] ** 2)
                d[m] = ab / np.sqrt(L2)
        return w, d


def build_muscles(template: Template, depth_mm: float = 4.0, radius_mm: float = 6.0) -> Muscles:
    """Carry the rough muscle points onto the template (:meth:`Template.place`), snap them to its skin and move
    them ``depth_mm`` inward; the ring is the template's."""
    import igl

    V, F = template.face_vertices, template.face_faces
    N = igl.per_vertex_normals(V, F)
    from scipy.spatial import cKDTree

    skin = np.arange(len(V)) if template.skin is None else np.flatnonzero(template.skin)
    tree = cKDTree(V[skin])

    def inward(p):
        _, i = tree.query(template.place(p))
        return V[skin[i]] - depth_mm * N[skin[i]]

    M = len(_MUSCLES)
    o = np.full((M, 3), np.nan)
    ins = np.full((M, 3), np.nan)
    ring = np.zeros(M, bool)
    for m, (_, a, b) in enumerate(_MUSCLES):
        if a is None:
            ring[m] = True
        else:
            o[m], ins[m] = inward(a), inward(b)
    return Muscles(MUSCLE_NAMES, o, ins, np.full(M, radius_mm), ring, template.ring_centre.copy(),
                   template.ring_radii.copy(), float(template.ring_depth))  # fmt: skip


def fibre_exponents(w: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Per muscle the traceless exponent w (d d^T - (I - d d^T)/2) = w (1.5 d d^T - 0.5 I): (M,n,3,3)."""
    return w[..., None, None] * (1.5 * d[..., :, None] * d[..., None, :] - 0.5 * np.eye(3))


def actuation(a: np.ndarray, G: np.ndarray):
    """A = expm(-sum_m a_m G_m): a (T,M) activations, G (M,n,3,3) fibre exponents -> torch (T,n,3,3) float64."""
    import torch

    S = -np.einsum("tm,mnij->tnij", np.asarray(a, np.float64), G)
    return sym_expm(torch.as_tensor(S))


#: Taylor degree and the norm every scaled exponent is brought under: truncation below 0.25^13 / 13! ~ 2e-18
_EXPM_DEGREE, _EXPM_NORM = 12, 0.25


def sym_expm(S):
    """Matrix exponential of symmetric matrices S (*b,3,3) (torch): scaling and squaring of the Taylor series, in
    elementwise arithmetic on the 6 independent components (every product is of commuting symmetric matrices,
    so it stays symmetric). One squaring count for the batch, from its largest Frobenius norm; agrees with
    torch.linalg.matrix_exp to about 1e-15 relative, several times faster on many small matrices."""
    import torch

    from ..polar import SYM6, sym6_matrix, sym6_product

    norm = float(S.square().sum((-1, -2)).sqrt().max()) if S.numel() else 0.0
    squarings = max(0, math.ceil(math.log2(norm / _EXPM_NORM))) if norm > _EXPM_NORM else 0
    T = [S[..., a, b] / 2.0**squarings for a, b in SYM6]
    one = torch.ones_like(T[0])
    X = [one + T[i] / _EXPM_DEGREE if i < 3 else T[i] / _EXPM_DEGREE for i in range(6)]  # Horner, innermost
    for k in range(_EXPM_DEGREE - 1, 0, -1):
        P = sym6_product(T, X)
        X = [(one if i < 3 else 0.0) + P[i] / k for i in range(6)]
    for _ in range(squarings):
        X = sym6_product(X, X)
    return sym6_matrix(X).movedim((0, 1), (-2, -1)).contiguous()


def polar_rotation(J: np.ndarray) -> np.ndarray:
    """Rotation factor (n,3,3) of the polar decomposition of J (n,3,3) with det J > 0 (via SVD)."""
    U, _, Vt = np.linalg.svd(J)
    R = U @ Vt
    bad = np.linalg.det(R) < 0
    if bad.any():
        U[bad, :, -1] *= -1
        R[bad] = U[bad] @ Vt[bad]
    return R


# ------------------------------------------------------------------------------------------ style


@dataclass(frozen=True)
class StyleParams:
    """An identity's style: B (K,C) perturbed base, gamma (K,) response exponents, pairs (P,2) int, pair_coef (P,C),
    a_max, angle_max [rad], protrusion_max [mm]. C = M muscles + jaw angle + jaw protrusion."""

    B: np.ndarray
    gamma: np.ndarray
    pairs: np.ndarray
    pair_coef: np.ndarray
    a_max: float
    angle_max: float
    protrusion_max: float

    def to_arrays(self, prefix: str = "style_") -> dict[str, np.ndarray]:
        return {prefix + "B": self.B, prefix + "gamma": self.gamma, prefix + "pairs": self.pairs,
                prefix + "pair_coef": self.pair_coef, prefix + "a_max": np.float64(self.a_max),
                prefix + "angle_max": np.float64(self.angle_max),
                prefix + "protrusion_max": np.float64(self.protrusion_max)}  # fmt: skip

    @classmethod
    def from_arrays(cls, d, prefix: str = "style_") -> StyleParams:
        return cls(np.asarray(d[prefix + "B"]), np.asarray(d[prefix + "gamma"]), np.asarray(d[prefix + "pairs"]),
                   np.asarray(d[prefix + "pair_coef"]), float(d[prefix + "a_max"]), float(d[prefix + "angle_max"]),
                   float(d[prefix + "protrusion_max"]))  # fmt: skip

    def __call__(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """b (T,K) in [0,1] -> activations (T,M) >= 0, jaw angle (T,) [rad] >= 0, protrusion (T,) [mm]."""
        b = np.clip(np.asarray(b, np.float64), 0.0, 1.0)
        u = (b**self.gamma) @ self.B
        if len(self.pairs):
            u = u + (b[:, self.pairs[:, 0]] * b[:, self.pairs[:, 1]]) @ self.pair_coef
        a = self.a_max * np.tanh(np.maximum(u[:, :M_MUSCLES], 0.0) / self.a_max)
        ang = self.angle_max * np.tanh(np.maximum(u[:, M_MUSCLES], 0.0) / self.angle_max)
        pro = self.protrusion_max * np.tanh(u[:, M_MUSCLES + 1] / self.protrusion_max)
        # drives below these are exactly zero: the simulator's relative stop needs a rest gradient well above
        # round-off, and a frame with no drive at all is the rest shape (not solved)
        a[a < ACTIVATION_EPS] = 0.0
        ang[ang < ANGLE_EPS] = 0.0
        pro[np.abs(pro) < PROTRUSION_EPS] = 0.0
        return a, ang, pro


def sample_style(seed: int, name: str, K: int, strength: float = 1.0, a_max: float = 1.0,
                 angle_max: float = 0.3, protrusion_max: float = 3.0) -> StyleParams:  # fmt: skip
    """Identity ``name``'s style, deterministic in (seed, name); ``strength`` scales every perturbation."""
    rng = rng_for(seed, "style", name)
    B0 = base_matrix(K, seed)
    C = B0.shape[1]
    gains = np.exp(strength * rng.normal(0.0, 0.3, C))
    # left/right asymmetry: paired channels get opposite factors
    asym = np.ones(C)
    for i, n in enumerate(MUSCLE_NAMES):
        if n.endswith("_L"):
            s = np.exp(strength * rng.normal(0.0, 0.25))
            asym[i], asym[_IDX[n[:-2] + "_R"]] = s, 1.0 / s
    B = B0 * gains * asym * np.exp(strength * rng.normal(0.0, 0.2, B0.shape)) * (B0 > 0)
    # cross-talk: some expressions also drive other muscles
    talk = (rng.random((K, M_MUSCLES)) < 0.15) & (B0[:, :M_MUSCLES] == 0)
    B[:, :M_MUSCLES] += talk * strength * rng.uniform(0.1, 0.5, (K, M_MUSCLES))
    gamma = np.exp(strength * rng.normal(0.0, 0.3, K))
    # pairwise interactions: mostly between expressions that share a channel (they compete for it or reinforce
    # it), some random; c_p (b_k b_l) (B_k + B_l) with c_p in U(-0.8, 0.6), plus one new muscle per pair (U(0.3, 1)
    # at b_k = b_l = 1, where neither drives it) and a jaw-angle coupling on pairs
    # where one expression opens the jaw (the jaw angle is a nonlinear function of several weights)
    P = min(4 * K, K * (K - 1) // 2)
    pairs = np.zeros((0, 2), np.int64)
    coef = np.zeros((0, C))
    if P:
        allp = np.array([(i, j) for i in range(K) for j in range(i + 1, K)], np.int64)
        share = ((B0[allp[:, 0]] > 0) & (B0[allp[:, 1]] > 0)).any(axis=1)
        prob = np.where(share, 4.0, 1.0)
        pairs = allp[rng.choice(len(allp), size=P, replace=False, p=prob / prob.sum())]
        c = strength * rng.uniform(-0.8, 0.6, P)
        coef = c[:, None] * (B[pairs[:, 0]] + B[pairs[:, 1]])
        # and a muscle that neither expression drives alone (a shape no blend of the two contains)
        extra = rng.integers(M_MUSCLES, size=P)
        coef[np.arange(P), extra] += strength * rng.uniform(0.5, 1.2, P) * (B[pairs, extra[:, None]] == 0).all(1)
        jaw = (B0[pairs, _IDX["jaw_angle"]] > 0).any(axis=1)
        coef[:, _IDX["jaw_angle"]] += jaw * strength * rng.uniform(-0.08, 0.08, P)
    return StyleParams(B, gamma, pairs, coef, float(a_max), float(angle_max), float(protrusion_max))


def jaw_transforms(frame: np.ndarray, angle: np.ndarray, protrusion: np.ndarray) -> np.ndarray:
    """(T,4,4) mandible transforms from rest: rotation by ``angle`` [rad] about the jaw frame's x axis (the hinge)
    and a slide of ``protrusion`` [mm] along its z axis, expressed in world coordinates."""
    angle, protrusion = np.asarray(angle, np.float64), np.asarray(protrusion, np.float64)
    T = len(angle)
    local = np.tile(np.eye(4), (T, 1, 1))
    c, s = np.cos(angle), np.sin(angle)
    local[:, 1, 1], local[:, 1, 2], local[:, 2, 1], local[:, 2, 2] = c, -s, s, c
    local[:, 2, 3] = protrusion
    out = frame[None] @ local @ np.linalg.inv(frame)[None]
    out[(angle == 0) & (protrusion == 0)] = np.eye(4)  # exactly the rest (no round-off drive)
    out[:, 3] = (0.0, 0.0, 0.0, 1.0)
    return out

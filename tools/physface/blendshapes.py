"""Projection of performance frames onto an identity's own blendshape basis (section 4.1 of the paper).

For frame ``t`` with face vertices ``y_t`` (V,3) the blendweights ``w_t`` in [0, 1]^K minimize

    f(W) = sum_t (1/V) ||D w_t - (y_t - n)||^2  +  s * sum_{(t, t+1) in one sequence} ||w_{t+1} - w_t||^2

where ``n`` (V,3) is the neutral face, ``D`` (3V,K) holds the K expression deltas ``e_k - n`` as columns and
``s`` the temporal-smoothness weight [mm^2 per unit blendweight^2] (0: an independent bounded least-squares fit
per frame, the paper's per-frame projection). Smoothness couples only consecutive frames of the same
``sequence``.

All frames are solved at once. With the shared Gram matrix ``G = D^T D / V`` (K,K) and ``B = Y D / V`` (T,K),
``grad f / 2 = W G - B + s L W`` (``L`` the path Laplacian of each sequence), so one iteration costs O(T K^2)
whatever V. Solver: FISTA (accelerated projected gradient, Beck & Teboulle 2009) with step ``1 / Lip``,
``Lip = lambda_max(G) + 4 s``, projection = clipping to [0, 1], and gradient-based adaptive restart
(O'Donoghue & Candes 2015), which makes it converge linearly on this strongly convex problem. It stops when the
projected-gradient step ``max |W - clip(W - grad/Lip)|`` (blendweight units, max over frames and expressions)
is at most ``tol``.

Conventions: millimetres, float64, frames ``(T,V,3)``, weights ``(T,K)``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from .config import build_config
from .io import InputError

log = logging.getLogger("physface.blendshapes")


@dataclass(frozen=True)
class ProjectConfig:
    """Settings of the blendshape projection (the ``project_blendshapes`` section of config.yaml)."""

    smoothness: float = 0.0
    """Temporal-smoothness weight s [mm^2 per unit blendweight^2] between consecutive frames of a sequence;
    0 gives the independent per-frame bounded least squares."""
    tol: float = 1e-10
    """Stop when the projected-gradient step max |W - clip(W - grad/Lip)| is at most this (blendweight units)."""
    max_iter: int = 50_000
    """Iteration cap of the solver; not converging by then is an error."""

    def __post_init__(self):
        if not (np.isfinite(self.smoothness) and self.smoothness >= 0):
            raise ValueError(f"smoothness must be a finite number >= 0, got {self.smoothness}")
        if not (np.isfinite(self.tol) and self.tol > 0):
            raise ValueError(f"tol must be > 0, got {self.tol}")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ValueError(f"max_iter must be an integer >= 1, got {self.max_iter}")

    @classmethod
    def from_dict(cls, values: dict | None) -> ProjectConfig:
        """Build from a mapping of field names (a stage's JSON); unknown keys are refused with ValueError."""
        return build_config(cls, values, "project_blendshapes")


@dataclass
class Projection:
    """Blendweights of one split and how well they fit."""

    weights: np.ndarray
    """(T,K) float64 in [0,1]"""
    residual_mm: np.ndarray
    """(T,) mean per-vertex Euclidean distance between the frame and its reconstruction n + D w [mm]"""
    iterations: int
    """solver iterations"""
    step: float
    """final projected-gradient step (<= tol)"""
    seconds: float

    @property
    def rig_error_mm(self) -> float:
        """Mean over frames and vertices of the reconstruction distance (the linear-rig row of Table 1) [mm]."""
        return float(self.residual_mm.mean())


# ----------------------------------------------------------------------------------------------------
# the solver


def sequence_pairs(sequence: np.ndarray) -> np.ndarray:
    """(P,) indices t with ``sequence[t] == sequence[t+1]``: the consecutive pairs the smoothness term joins."""
    sequence = np.asarray(sequence)
    return np.flatnonzero(sequence[1:] == sequence[:-1])


def _laplacian_apply(W: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """L W for the path Laplacian over ``pairs`` (t, t+1): (T,K) -> (T,K)."""
    out = np.zeros_like(W)
    if len(pairs):
        d = W[pairs] - W[pairs + 1]
        out[pairs] += d
        out[pairs + 1] -= d
    return out


def solve_box_qp(
    G: np.ndarray,
    B: np.ndarray,
    pairs: np.ndarray | None = None,
    smoothness: float = 0.0,
    tol: float = 1e-10,
    max_iter: int = 50_000,
    W0: np.ndarray | None = None,
) -> tuple[np.ndarray, int, float]:
    """Minimize ``sum_t (w_t^T G w_t / 2 - b_t^T w_t) + (s/2) sum_pairs ||w_{t+1} - w_t||^2`` over [0,1]^(T,K).

    Parameters
    ----------
    G : (K,K) symmetric positive (semi)definite Gram matrix, shared by all frames
    B : (T,K) linear terms, one row per frame
    pairs : (P,) frame indices t joined to t+1 by the smoothness term (see :func:`sequence_pairs`)
    smoothness : s >= 0
    tol : stop when ``max |W - clip(W - grad / Lip)| <= tol``
    max_iter : iteration cap
    W0 : (T,K) start (default: the unconstrained per-frame solution, clipped)

    Returns
    -------
    W : (T,K) minimizer
    iterations : int
    step : float, the final projected-gradient step

    Raises
    ------
    RuntimeError : not converged within ``max_iter`` (the message gives the step reached).
    """
    G = np.asarray(G, np.float64)
    B = np.asarray(B, np.float64)
    K = G.shape[0]
    if G.shape != (K, K) or B.ndim != 2 or B.shape[1] != K:
        raise ValueError(f"expected G (K,K) and B (T,K), got {G.shape} and {B.shape}")
    pairs = np.zeros(0, np.int64) if pairs is None else np.asarray(pairs, np.int64)
    s = float(smoothness)
    lip = float(np.linalg.eigvalsh(G)[-1]) + (4.0 * s if len(pairs) else 0.0)
    if lip <= 0:  # all expression deltas zero: every weight vector fits equally; take 0
        return np.zeros_like(B), 0, 0.0

    def grad(W):
        g = W @ G - B
        if s > 0 and len(pairs):
            g += s * _laplacian_apply(W, pairs)
        return g

    if W0 is None:
        W0 = np.linalg.lstsq(G, B.T, rcond=None)[0].T
    X = np.clip(W0, 0.0, 1.0)
    Yk = X.copy()
    theta = 1.0
    step = np.inf
    for it in range(1, max_iter + 1):
        gY = grad(Yk)
        Xn = np.clip(Yk - gY / lip, 0.0, 1.0)
        # convergence: the projected-gradient step at the new point
        if it % 10 == 0 or it == 1:
            step = float(np.abs(Xn - np.clip(Xn - grad(Xn) / lip, 0.0, 1.0)).max())
            if step <= tol:
                return Xn, it, step
        # adaptive restart: momentum against the descent direction
        if np.einsum("ij,ij->", Yk - Xn, Xn - X) > 0:
            theta = 1.0
            Yk = Xn.copy()
        else:
            theta_n = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * theta * theta))
            Yk = Xn + ((theta - 1.0) / theta_n) * (Xn - X)
            theta = theta_n
        X = Xn
    raise RuntimeError(f"bounded least squares did not reach tol {tol:g} in {max_iter} iterations (step {step:.3g})")


# ----------------------------------------------------------------------------------------------------
# the stage


def blendshape_basis(neutral: np.ndarray, expressions: np.ndarray) -> np.ndarray:
    """Expression deltas as columns: ``D[:, k] = (expressions[k] - neutral).ravel()``, (3V,K) [mm]."""
    K, V = expressions.shape[:2]
    return (expressions - neutral[None]).reshape(K, 3 * V).T.copy()


def linear_rig(neutral: np.ndarray, expressions: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The linear blendshape rig ``neutral + sum_k w_k (E_k - neutral)``: (T,V,3) [mm] for neutral (V,3),
    expressions (K,V,3) and weights (T,K)."""
    neutral = np.asarray(neutral, np.float64)
    return neutral[None] + np.einsum("tk,kvc->tvc", np.asarray(weights, np.float64),
                                     np.asarray(expressions, np.float64) - neutral[None])  # fmt: skip


def project_frames(
    neutral: np.ndarray,
    expressions: np.ndarray,
    frames: np.ndarray,
    sequence: np.ndarray,
    config: ProjectConfig,
    chunk: int = 256,
) -> Projection:
    """Blendweights of every frame in the basis ``expressions`` (bounded, optionally smoothed least squares).

    Parameters
    ----------
    neutral : (V,3) neutral face [mm]
    expressions : (K,V,3) static expressions, same topology [mm]
    frames : (T,V,3) performance frames [mm]
    sequence : (T,) int, sequence id of each frame (frames of a sequence consecutive)
    config : ProjectConfig
    chunk : frames processed together when forming ``B`` and the residuals (memory bound)

    Returns
    -------
    Projection with weights (T,K), residual_mm (T,), iterations, step, seconds.
    """
    t0 = time.perf_counter()
    neutral = np.asarray(neutral, np.float64)
    V = neutral.shape[0]
    if neutral.shape != (V, 3) or expressions.ndim != 3 or expressions.shape[1:] != (V, 3):
        raise ValueError(f"expected neutral (V,3) and expressions (K,V,3), got {neutral.shape}, {expressions.shape}")
    if frames.ndim != 3 or frames.shape[1:] != (V, 3):
        raise ValueError(f"expected frames (T,{V},3), got {frames.shape}")
    T = frames.shape[0]
    if np.shape(sequence) != (T,):
        raise ValueError(f"expected sequence ({T},), got {np.shape(sequence)}")
    D = blendshape_basis(neutral, np.asarray(expressions, np.float64))  # (3V,K)
    G = D.T @ D / V
    flat_n = neutral.reshape(-1)
    B = np.empty((T, D.shape[1]))
    for a in range(0, T, chunk):
        Y = np.asarray(frames[a : a + chunk], np.float64).reshape(-1, 3 * V) - flat_n
        B[a : a + chunk] = Y @ D / V
    W, iterations, step = solve_box_qp(G, B, sequence_pairs(sequence), config.smoothness, config.tol, config.max_iter)
    residual = np.empty(T)
    for a in range(0, T, chunk):
        Y = np.asarray(frames[a : a + chunk], np.float64).reshape(-1, 3 * V) - flat_n
        E = (Y - W[a : a + chunk] @ D.T).reshape(-1, V, 3)
        residual[a : a + chunk] = np.linalg.norm(E, axis=2).mean(axis=1)
    seconds = time.perf_counter() - t0
    log.info("projected %d frames onto %d expressions: %d iterations, step %.2g, %.2f s",
             T, D.shape[1], iterations, step, seconds)  # fmt: skip
    return Projection(W, residual, iterations, step, seconds)


def check_capture_inputs(face: dict, expressions: dict, splits: dict, names: np.ndarray | None, paths: dict) -> None:
    """Raise :class:`InputError` (naming the file) unless the capture arrays are consistent.

    ``face`` holds ``vertices`` (V,3); ``expressions`` holds ``face`` (K,V,3); ``splits`` maps a split name to a
    dict with ``face`` (T,V,3) and ``sequence`` (T,); ``names`` the K expression names or None; ``paths`` maps
    'face', 'expressions', 'meta' and each split name to its file (for the messages).
    """
    n = face["vertices"]
    if n.ndim != 2 or n.shape[1] != 3 or len(n) == 0:
        raise InputError(paths["face"], f"expected vertices (V,3), got {n.shape}")
    if not np.isfinite(n).all():
        raise InputError(paths["face"], "the neutral face has NaN or infinite coordinates")
    V = n.shape[0]
    E = expressions["face"]
    if E.ndim != 3 or E.shape[2] != 3 or E.shape[0] == 0:
        raise InputError(paths["expressions"], f"expected face (K,V,3) with K >= 1, got {E.shape}")
    if E.shape[1] != V:
        raise InputError(
            paths["expressions"],
            f"the expressions have {E.shape[1]} vertices but the neutral face {paths['face']} has {V}",
        )
    bad = np.flatnonzero(~np.isfinite(E).all(axis=(1, 2)))
    if len(bad):
        raise InputError(paths["expressions"], f"expression(s) {_list(bad)} have NaN or infinite coordinates")
    K = E.shape[0]
    if names is not None and len(names) != K:
        raise InputError(
            paths["meta"], f"lists {len(names)} expression names but {paths['expressions']} holds {K} expressions"
        )
    if "mandible" in expressions and expressions["mandible"].shape[0] != K:
        raise InputError(
            paths["expressions"], f"face has {K} expressions but mandible {expressions['mandible'].shape[0]}"
        )
    for split, data in splits.items():
        Y, seq = data["face"], data["sequence"]
        p = paths[split]
        if Y.ndim != 3 or Y.shape[2] != 3:
            raise InputError(p, f"expected face (T,V,3), got {Y.shape}")
        if Y.shape[0] == 0:
            raise InputError(p, "the sequence is empty (T = 0 frames)")
        if Y.shape[1] != V:
            raise InputError(p, f"the frames have {Y.shape[1]} vertices but the neutral face {paths['face']} has {V}")
        if seq.shape != (Y.shape[0],):
            raise InputError(p, f"sequence has shape {seq.shape}, expected ({Y.shape[0]},) like face")
        bad = np.flatnonzero(~np.isfinite(Y).all(axis=(1, 2)))
        if len(bad):
            raise InputError(p, f"frame(s) {_list(bad)} have NaN or infinite coordinates")
        ids = seq[np.r_[True, seq[1:] != seq[:-1]]]
        if len(np.unique(ids)) != len(ids):
            raise InputError(p, "the frames of a sequence are not consecutive (a sequence id appears in two runs)")


def _list(idx: np.ndarray, n: int = 10) -> str:
    s = ", ".join(str(int(i)) for i in idx[:n])
    return s + (f" (+{len(idx) - n} more)" if len(idx) > n else "")


def project_capture(
    face: dict, expressions: dict, splits: dict, config: ProjectConfig, names=None, paths: dict | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """Project every split of an identity's capture; returns (weights.npz arrays, JSON report).

    Parameters are those of :func:`check_capture_inputs` (loaded capture files) plus the config. The arrays are
    ``{split}_weights`` (T,K), ``{split}_residual_mm`` (T,), ``{split}_rig_error_mm`` (), ``{split}_sequence``
    (T,), ``{split}_iterations`` () per split and ``expression_names`` (K,) when names are given.
    """
    paths = {"face": "face", "expressions": "expressions", "meta": "meta", **{s: s for s in splits}, **(paths or {})}
    check_capture_inputs(face, expressions, splits, names, paths)
    out: dict[str, np.ndarray] = {}
    report: dict = {"config": asdict(config), "n_expressions": int(expressions["face"].shape[0]), "splits": {}}
    for split, data in splits.items():
        try:
            proj = project_frames(face["vertices"], expressions["face"], data["face"], data["sequence"], config)
        except RuntimeError as exc:
            raise InputError(paths[split], str(exc)) from exc
        out[f"{split}_weights"] = proj.weights
        out[f"{split}_residual_mm"] = proj.residual_mm
        out[f"{split}_rig_error_mm"] = np.float64(proj.rig_error_mm)
        out[f"{split}_sequence"] = np.asarray(data["sequence"], np.int64)
        out[f"{split}_iterations"] = np.int64(proj.iterations)
        report["splits"][split] = {
            "n_frames": int(len(proj.weights)),
            "n_sequences": int(len(np.unique(data["sequence"]))),
            "rig_error_mm": proj.rig_error_mm,
            "max_residual_mm": float(proj.residual_mm.max()),
            "iterations": int(proj.iterations),
            "final_step": proj.step,
            "seconds": proj.seconds,
            "fraction_at_bounds": float(np.mean((proj.weights <= 0.0) | (proj.weights >= 1.0))),
        }
    if names is not None:
        out["expression_names"] = np.asarray(names).astype(str)
    return out, report

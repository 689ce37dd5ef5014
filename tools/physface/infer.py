"""Inference: (blendweights, style, target identity) -> collision-free face animation (paper 4.4, 5.2-5.4).

The trained constraint generator gives per frame the actuations and the jaw; the simulator gives the
equilibrium without contact (warm-started frame to frame) and, with ``ipc``, the contact-aware equilibrium of
:class:`physface.contact.ContactSolver` on the lip region, each frame started from the previous frame's
collision-free result (the first from the rest shape). Intersections are counted on the whole face surface
(:func:`physface.contact.surface_intersections`), not only where the barrier acts. Effects: style blends
(style interpolation), driving blendweights of any identity (retargeting), lip friction, paralysis (actuation
blended to identity in a region) and osteotomy (the mandible reshaped, the tissue re-voxelized, the same actuation
sequence replayed).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from .config import build_config
from .contact import ContactConfig, ContactSolver, solve_sequence
from .io import InputError
from .train import ModelDriver

log = logging.getLogger("physface.infer")

WEIGHTS_REFUSED = (-1.0, 2.0)
"""Blendweights outside this range can only be a mistake (percent, or another rig's scale) and are refused."""

REGIONS = ("left", "right", "upper", "lower")


@dataclass(frozen=True)
class InferConfig:
    """Settings of ``physface infer`` (config key ``infer``)."""

    batch: int = 8
    """Frames solved together without contact."""
    contact: dict | None = None
    """ContactConfig fields for the IPC solve (dhat_mm, friction, ...)."""
    paralysis_strength: float = 1.0
    """Blend of the actuation towards identity inside the paralysis region (1: fully paralysed)."""
    allow_unconverged: bool = False
    """Keep IPC frames that miss the contact tolerance (recorded as unconverged in anim.npz and report.json)
    instead of stopping with an error naming the frame."""

    @classmethod
    def from_dict(cls, d: dict | None) -> InferConfig:
        cfg = build_config(cls, d, "infer")
        ContactConfig.from_dict(cfg.contact)
        if not 0.0 <= cfg.paralysis_strength <= 1.0 or cfg.batch < 1:
            raise ValueError("paralysis_strength must lie in [0, 1] and batch be >= 1")
        return cfg


def parse_style(spec: str) -> dict[str, float]:
    """'id0' -> {'id0': 1}; 'id0:0.3,id1:0.7' -> {'id0': 0.3, 'id1': 0.7} (weights must sum to 1)."""
    out = {}
    for part in spec.split(","):
        name, _, w = part.strip().partition(":")
        if not name:
            raise ValueError(f"empty style name in {spec!r}")
        try:
            out[name] = float(w) if w else 1.0
        except ValueError as exc:
            raise ValueError(f"style weight {w!r} of {name!r} is not a number") from exc
    if abs(sum(out.values()) - 1.0) > 1e-6:
        raise ValueError(f"style blend weights must sum to 1, {spec!r} sums to {sum(out.values()):g}")
    return out


def region_mask(region: str, face: np.ndarray, lip_mask: np.ndarray | None = None) -> np.ndarray:
    """(V,) bool face-vertex mask of a named region: left / right (x of the head's own left, +x), upper / lower
    (above / below the mouth: the lip vertices' mean height, else the face centre)."""
    if region not in REGIONS:
        raise ValueError(f"unknown region {region!r}; expected one of {REGIONS} or a vertex list file")
    c = face.mean(0)
    if region in ("left", "right"):
        return face[:, 0] > c[0] if region == "left" else face[:, 0] < c[0]
    y0 = face[lip_mask, 1].mean() if lip_mask is not None and lip_mask.any() else c[1]
    return face[:, 1] > y0 if region == "upper" else face[:, 1] < y0


def gauss_point_mask(face_mask: np.ndarray, face: np.ndarray, gauss_points: np.ndarray) -> np.ndarray:
    """(n,) float mask of Gauss points: the mask value of the nearest face vertex (the region's tissue)."""
    _, idx = cKDTree(face).query(gauss_points)
    return face_mask[idx].astype(np.float64)


@dataclass
class Animation:
    """face (T,V,3) [mm]; nodes (T,N,3) [mm]; per-frame stats (arrays of length T); jaw (T,4,4) world mandible
    transforms the model generated."""

    face: np.ndarray
    nodes: np.ndarray
    stats: dict
    jaw: np.ndarray | None = None


def animate(trainer: ModelDriver, weights: np.ndarray, style: torch.Tensor, cfg: InferConfig, ipc: bool = False,
            lip_mask: np.ndarray | None = None, paralysis: np.ndarray | None = None, progress: bool = False,
            jaw_offset: np.ndarray | None = None) -> dict[str, Animation]:  # fmt: skip
    """Animate identity 0 of ``trainer`` (an Inference, or a Trainer). Returns {"noipc": ..., "ipc": ...}.

    ``jaw_offset`` (4,4): a rigid mandible motion applied before the model's jaw transform in every frame (e.g.
    :func:`jaw_closing` to press the lips together)."""
    p = trainer.ids[0]
    if p.sim is None:
        raise InputError(None, "the displacement variant has no physics to run inference with")
    T = len(weights)
    W = torch.as_tensor(weights, dtype=torch.float32)
    S = style.expand(T, -1)
    mask = None
    if paralysis is not None:
        gp = p.data.hexmesh.gauss_points().reshape(-1, 3)
        face0 = p.neutral.cpu().numpy()
        mask = torch.as_tensor(cfg.paralysis_strength * gauss_point_mask(paralysis, face0, gp), device=trainer.device)
    out = {}
    offset = None if jaw_offset is None else torch.as_tensor(jaw_offset, dtype=torch.float64, device=trainer.device)

    def drive(fr):
        A, _, jaw, targets = trainer.constraints(0, W[fr], S[fr], mask)
        if offset is not None and p.bones is not None:
            jaw = jaw.double() @ offset
            targets = p.bones.targets(jaw)
        return A, jaw, targets

    with torch.no_grad():
        nodes, its, secs, jaws = [], [], [], []
        prev = None
        for s in tqdm(range(0, T, cfg.batch), desc="infer", disable=not progress):
            fr = slice(s, min(T, s + cfg.batch))
            A, jaw, targets = drive(fr)
            jaws.append(jaw.double().cpu().numpy())
            t0 = time.perf_counter()
            x, info, _ = p.sim.forward(A, targets, x0=None if prev is None else prev.expand(A.shape[0], -1, -1))
            secs += [(time.perf_counter() - t0) / A.shape[0]] * A.shape[0]
            its += info.iterations.tolist()
            nodes.append(x)
            prev = x[-1:]
        x = torch.cat(nodes)
        jaws = np.concatenate(jaws)
        out["noipc"] = Animation(face=trainer.embed_face(0, x).cpu().numpy(), nodes=x.cpu().numpy(),
                                 stats={"iterations": np.array(its), "seconds": np.array(secs)}, jaw=jaws)  # fmt: skip
        if ipc:
            if lip_mask is None:
                raise InputError(None, "IPC needs the lip mask (capture meta.npz)")
            Wf = p.data.embedding["face"].matrix(p.data.hexmesh.hexes, p.sim.N)
            solver = ContactSolver.for_lips(p.sim, Wf, p.data.faces, lip_mask, cfg.contact)
            x_free = x.cpu().numpy()

            def frame(t):
                A, _, targets = drive(slice(t, t + 1))
                return A, targets

            # each frame starts on the way to its contact-free result (whose time is its own)
            xi, st = solve_sequence(solver, frame, T, p.data.hexmesh.nodes.copy(),
                                    raise_on_failure=not cfg.allow_unconverged,
                                    start=lambda t, x_prev: solver.toward(x_prev, x_free[t]), progress=progress,
                                    desc="IPC contact solve")  # fmt: skip
            out["ipc"] = Animation(face=np.stack([Wf @ xt for xt in xi]), nodes=xi,
                                   stats={k: np.array([getattr(s_, k) for s_ in st]) for k in
                                          ("iterations", "residual", "min_distance_mm", "n_collisions", "seconds",
                                           "converged")}, jaw=jaws)  # fmt: skip
    return out


def jaw_closing(jaw_frame: np.ndarray, degrees: float) -> np.ndarray:
    """(4,4) world transform closing the mandible by ``degrees`` about the hinge: the x axis of ``jaw_frame``
    (frame -> world; the synthetic identities open with a positive angle about it)."""
    a = -np.deg2rad(degrees)
    local = np.eye(4)
    local[1, 1], local[1, 2], local[2, 1], local[2, 2] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    return jaw_frame @ local @ np.linalg.inv(jaw_frame)


def scale_mandible(vertices: np.ndarray, scale: float, about: np.ndarray) -> np.ndarray:
    """Osteotomy: the mandible scaled by ``scale`` about the point ``about`` (e.g. its hinge origin)."""
    if not scale > 0:
        raise ValueError(f"osteotomy scale must be positive, got {scale}")
    return about + scale * (np.asarray(vertices) - about)


def load_target(name, hexmesh, embedding, meta, mapping, mapping_meta, n_expressions: int, expressions=None):
    """The identity to animate (its geometry, jaw frame, lip mask, mapping and, given ``expressions``, its static
    expressions) as IdentityData + lip mask."""
    from .embedding import Embedding
    from .io import InputError, load_npz
    from .lattice import HexMesh
    from .mapping import load_mapping
    from .train import IdentityData, load_expressions

    mesh = HexMesh.from_npz(hexmesh)
    emb = Embedding.from_npz(embedding, n_hexes=mesh.n_hexes)
    if "face" not in emb or "face" not in emb.faces:
        raise InputError(embedding, "holds no embedded face with its triangles (face_hex, face_faces)")
    m = load_npz(meta, required=("jaw_frame", "lip_mask"))
    V = len(emb["face"].hex)
    if m["lip_mask"].shape != (V,):
        raise InputError(meta, f"lip_mask must be ({V},) to match the embedded face, got {m['lip_mask'].shape}")
    neutral = emb["face"].matrix(mesh.hexes, mesh.n_nodes) @ mesh.nodes
    data = IdentityData(name=name, hexmesh=mesh, embedding=emb, faces=emb.faces["face"], jaw_frame=m["jaw_frame"],
                        frames_face=neutral[None], frames_jaw=np.eye(4)[None], weights=np.zeros((1, n_expressions)),
                        mapping=load_mapping(mapping, mapping_meta),
                        expressions=load_expressions(expressions, V, n_expressions))  # fmt: skip
    return data, m["lip_mask"].astype(bool), m


def load_weights(path, key: str | None, n_expressions: int) -> np.ndarray:
    """Blendweights (T,K) from a weights file: ``key`` or, by default, test_weights / weights."""
    from .io import InputError, load_npz

    d = load_npz(path)
    key = key or next((k for k in ("test_weights", "weights") if k in d), None)
    if key is None or key not in d:
        raise InputError(path, f"holds no blendweights (keys {sorted(d)}; give --weights-key)")
    w = np.asarray(d[key], np.float64)
    if w.ndim != 2 or w.shape[1] != n_expressions:
        raise InputError(path, f"{key} must be (T,{n_expressions}) for this model, got {w.shape}")
    if len(w) == 0 or not np.isfinite(w).all():
        raise InputError(path, f"{key} is empty or holds NaN")
    lo, hi = float(w.min()), float(w.max())
    if lo < WEIGHTS_REFUSED[0] or hi > WEIGHTS_REFUSED[1]:
        raise InputError(path, f"{key} lie in [{lo:.3g}, {hi:.3g}], far outside [0, 1] (percent instead of "
                               "fractions?)")  # fmt: skip
    if lo < -0.05 or hi > 1.05:
        log.warning("%s: %s lie in [%.3g, %.3g], beyond [0, 1]: the model extrapolates", path, key, lo, hi)
    return w


def apply_osteotomy(trainer: ModelDriver, scale: float, about: np.ndarray) -> float:
    """Osteotomy: the mandible reshaped by scaling about ``about`` (e.g. its hinge origin). The tissue keeps its
    material space and its attachment to the bone; the attachment targets of the mandible vertices become their
    scaled positions (moved by the jaw per frame), so replaying the same actuations makes the face follow the
    new bone. Returns the mean displacement [mm] of the mandible's attached vertices."""
    from dataclasses import replace

    p = trainer.ids[0]
    if p.bones is None or not p.bones.jaw_mask.any():
        raise InputError(None, "the identity has no attached mandible vertices to reshape")
    rest = p.bones.rest.copy()
    moved = scale_mandible(rest[p.bones.jaw_mask], scale, np.asarray(about, np.float64))
    shift = float(np.linalg.norm(moved - rest[p.bones.jaw_mask], axis=1).mean())
    rest[p.bones.jaw_mask] = moved
    p.bones = replace(p.bones, rest=rest)
    log.info("osteotomy: mandible scaled by %g about %s (attached vertices moved %.2f mm on average)", scale,
             np.round(about, 2).tolist(), shift)  # fmt: skip
    return shift

"""Shape targeting inverted per frame: the physics-informed start of actuation training.

For a lattice deformation ``x`` whose embedded face matches a captured frame and whose attached nodes follow the
bones, the actuation ``A* = S(F(x))`` (the symmetric factor of the polar decomposition ``F = R S`` at every Gauss
point) gives zero shape-targeting energy at ``x`` (paper Eq. 1: ``min_R ||F - R A||`` vanishes at ``R``), so the
simulator started anywhere returns to ``x``. Learning then starts from a supervised regression of the actuation
network onto ``A*`` over every training frame (no simulation in the loop) before the end-to-end training through
the differentiable simulator (Eq. 4-7) takes the residual.

``x`` per frame is the as-rigid-as-possible deformation that meets the face and the bones:

    x_t = argmin_x  sum_{e,q} (mu w / 2) ||F_eq(x) - R_eq||^2
                    + (w_f mu h / 2) ||W_f x - s_t||^2 + (w_b mu h / 2) ||W_b x - p_t||^2

(the shape-targeting energy with ``A = I`` plus soft face and bone constraints, solved by the project's own
Projective Dynamics solver with one factorization per identity). Its first PD iterate from the rest shape is the
Dirichlet-smoothest deformation; the later iterates remove the stretch that a smooth interpolation of rotations
(the jaw) would put into ``A*``. Gauss points where ``det F <= 0`` (not reproducible by a symmetric positive
actuation) are counted; the principal stretches of ``A*`` are clamped by the training (stretch_targets).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from . import polar as pol
from .config import build_config
from .lattice import HexMesh, gauss_gradients
from .sim import ShapeTargetingSim, SimConfig
from .simulate import BoneAttachment

log = logging.getLogger("physface.inversion")


@dataclass(frozen=True)
class InversionConfig:
    """Settings of ``physface fit-lattice`` (config key ``fit_lattice``)."""

    face_weight: float = 10.0
    """w_f: stiffness of the face constraint per face vertex, in units of mu * h."""
    bone_weight: float = 1000.0
    """w_b: stiffness of the bone constraint per attached bone vertex, in units of mu * h; at least the
    simulator's attachment_weight, or the simulator pulls the bones back."""
    rtol: float = 1e-4
    """Stop of the as-rigid-as-possible solve: ||grad|| <= rtol ||grad(rest)||."""
    max_iter: int = 1000
    """Iteration cap of the as-rigid-as-possible solve (frames that do not converge are an error)."""
    anderson: int = 10
    """Anderson history of the solve."""
    batch: int = 16
    """Frames solved together (warm-started from the previous batch of the same sequence)."""
    backend: str = "auto"
    """Sparse Cholesky backend (as simulate.backend)."""

    @classmethod
    def from_dict(cls, d: dict | None) -> InversionConfig:
        cfg = build_config(cls, d, "fit_lattice")
        if not (cfg.face_weight > 0 and cfg.bone_weight > 0):
            raise ValueError("face_weight > 0 and bone_weight > 0 are required")
        return cfg


def fit_lattice(mesh: HexMesh, W_face: sp.spmatrix, bones: BoneAttachment | None, faces: np.ndarray,
                jaws: np.ndarray, sequence: np.ndarray | None = None, cfg: InversionConfig = InversionConfig(),
                mu: float = 1.0, progress: bool = False) -> dict:  # fmt: skip
    """Per frame the lattice deformation that meets the captured face and the bones (see the module docstring).

    mesh : the lattice (N nodes, H hexes); W_face : (V,N) sparse trilinear embedding of the face
    bones : attached bone vertices (None: face constraint alone; the lattice then needs no anchor beyond it)
    faces : (T,V,3) captured face vertices [mm]; jaws : (T,4,4) mandible transforms (world)
    sequence : (T,) sequence label per frame (frames of a sequence warm-start from their predecessors)
    Returns x (T,N,3) [mm], face_error_mm (T,) mean distance of the embedded face to the capture,
    bone_error_mm (T,), iterations (T,), inverted (T,) Gauss points with det F <= 0.
    """
    from tqdm.auto import tqdm

    T, V = faces.shape[:2]
    if faces.ndim != 3 or faces.shape[2] != 3 or W_face.shape != (V, mesh.n_nodes):
        raise ValueError(f"faces must be (T,{W_face.shape[0]},3) for a ({W_face.shape[0]},{mesh.n_nodes}) embedding,"
                         f" got {faces.shape}")  # fmt: skip
    if jaws.shape != (T, 4, 4):
        raise ValueError(f"jaws must be ({T},4,4), got {jaws.shape}")
    W_face = sp.csr_matrix(W_face)
    sf, sb = math.sqrt(cfg.face_weight), math.sqrt(cfg.bone_weight)
    blocks = [sf * W_face] + ([] if bones is None else [sb * bones.W])
    sim = ShapeTargetingSim(mesh, SimConfig(mu=mu, attachment_weight=1.0, rtol=cfg.rtol, max_iter=cfg.max_iter,
                                            anderson=cfg.anderson, backend=cfg.backend),
                            attachment=sp.vstack(blocks).tocsr())  # fmt: skip
    seq = np.zeros(T, np.int64) if sequence is None else np.asarray(sequence)
    eye = torch.eye(3, dtype=torch.float64).expand(1, mesh.n_hexes, 8, 3, 3)
    x = np.empty((T, mesh.n_nodes, 3))
    iterations = np.zeros(T, np.int64)
    prev = None  # (sequence label, last solved nodes)
    for s in tqdm(range(0, T, cfg.batch), desc="fit lattice", unit="batch", disable=not progress):
        idx = np.arange(s, min(s + cfg.batch, T))
        face = torch.as_tensor(faces[idx], dtype=torch.float64)
        p = [sf * face]
        if bones is not None:
            p.append(sb * bones.targets(torch.as_tensor(jaws[idx], dtype=torch.float64)))
        x0 = None
        if prev is not None and prev[0] == seq[idx[0]]:
            x0 = torch.as_tensor(prev[1]).expand(len(idx), -1, -1)
        xs, info, _ = sim.forward(eye.expand(len(idx), -1, -1, -1, -1), torch.cat(p, dim=1), x0=x0)
        x[idx] = xs.numpy()
        iterations[idx] = info.iterations
        prev = (seq[idx[-1]], x[idx[-1]])
    emb_face = np.stack([W_face @ xt for xt in x])
    face_err = np.linalg.norm(emb_face - faces, axis=-1).mean(1)
    bone_err = np.zeros(T)
    if bones is not None:
        tgt = bones.targets(torch.as_tensor(jaws, dtype=torch.float64)).numpy()
        bone_err = np.linalg.norm(np.stack([bones.W @ xt for xt in x]) - tgt, axis=-1).mean(1)
    inverted = np.concatenate([(pol.det(deformation_gradients(mesh, torch.as_tensor(x[s : s + 64]), True)) <= 0)
                               .flatten(1).sum(1).numpy() for s in range(0, max(T, 1), 64)])  # fmt: skip
    log.info("fitted %d frames: face %.4f mm mean (max frame %.4f), bones %.4f mm, %.1f iterations per frame, "
             "%d inverted Gauss points in all", T, face_err.mean(), face_err.max(), bone_err.mean(),
             iterations.mean(), inverted.sum())  # fmt: skip
    return {"x": x, "face_error_mm": face_err, "bone_error_mm": bone_err, "iterations": iterations,
            "inverted": inverted}  # fmt: skip


def deformation_gradients(mesh: HexMesh, x: torch.Tensor, components: bool = False) -> torch.Tensor:
    """Deformation gradients (T,H,8,3,3) at the Gauss points of lattice nodes x (T,N,3) [mm]; with
    ``components``, in polar's component layout (3,3,T,H,8)."""
    D = torch.as_tensor(gauss_gradients(mesh.spacing), dtype=x.dtype, device=x.device)  # (8 q, 3 j, 8 k)
    X = x[:, torch.as_tensor(mesh.hexes, device=x.device)]  # (T,H,8 k,3 c)
    return torch.einsum("thkc,qjk->cjthq" if components else "thkc,qjk->thqcj", X, D)


def stretch_targets(mesh: HexMesh, x: torch.Tensor, min_stretch: float = 0.2, max_stretch: float = 5.0):
    """A* = S(F(x)) = (F^T F)^(1/2) per Gauss point, principal stretches clamped: (T,H,8,3,3), same dtype as x.

    Where det F > 0 and no clamp applies, ``min_R ||F - R A*|| = 0``. Returns (A*, clamped (T,) counts)."""
    A, clamped = stretch_components(mesh, x, min_stretch, max_stretch)
    return A.permute(2, 3, 0, 1).reshape(A.shape[2], mesh.n_hexes, 8, 3, 3), clamped


def stretch_components(mesh: HexMesh, x: torch.Tensor, min_stretch: float = 0.2, max_stretch: float = 5.0):
    """stretch_targets in polar's component layout: A* (3,3,T,H*8) and the clamped counts (T,).

    In closed form (polar.right_stretch), with an eigendecomposition only for the points whose stretches are
    clamped."""
    F = deformation_gradients(mesh, x, components=True).reshape(3, 3, -1)
    A, s = pol.right_stretch(F)
    out = ((s < min_stretch) | (s > max_stretch)).any(0)
    idx = out.nonzero().squeeze(1)
    if len(idx):
        Fo = F[:, :, idx].permute(2, 0, 1)
        lam, Q = torch.linalg.eigh(Fo.transpose(-1, -2) @ Fo)
        so = lam.clamp_min(0).sqrt().clamp(min_stretch, max_stretch)
        A[:, :, idx] = ((Q * so[..., None, :]) @ Q.transpose(-1, -2)).permute(1, 2, 0)
    T = x.shape[0]
    return A.reshape(3, 3, T, -1), out.reshape(T, -1).sum(1)


def fit_capture(mesh: HexMesh, embedding, capture: dict, cfg: InversionConfig, mu: float = 1.0,
                progress: bool = False) -> tuple[dict, dict]:  # fmt: skip
    """fit_lattice on a capture split (keys face (T,V,3), mandible (T,4,4), sequence (T,)) of an embedded
    identity. Returns (arrays for lattice_fit.npz, a JSON-able report)."""
    W_face = embedding["face"].matrix(mesh.hexes, mesh.n_nodes)
    bones = BoneAttachment.from_embedding(mesh, embedding)
    out = fit_lattice(mesh, W_face, bones, capture["face"], capture["mandible"], capture.get("sequence"), cfg, mu,
                      progress)  # fmt: skip
    from dataclasses import asdict

    report = {"config": asdict(cfg), "n_frames": len(out["x"]), "n_nodes": mesh.n_nodes, "n_hexes": mesh.n_hexes,
              "face_error_mm": float(out["face_error_mm"].mean()),
              "face_error_max_frame_mm": float(out["face_error_mm"].max()),
              "bone_error_mm": float(out["bone_error_mm"].mean()), "iterations_mean": float(out["iterations"].mean()),
              "inverted_gauss_points": int(out["inverted"].sum()),
              "frames_with_inverted": int((out["inverted"] > 0).sum())}  # fmt: skip
    return out, report

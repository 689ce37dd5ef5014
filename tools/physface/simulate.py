"""Running the simulator on files: bone targets from the embedding and jaw transforms, batched frames.

The bone attachment ties every attached skull vertex to its rest position and every attached mandible vertex
to ``R_t p + t_t`` for the frame's jaw transform ``[[R_t, t_t], [0, 1]]`` (p the vertex's embedded rest
position, so identity transforms and ``A = I`` return the rest shape exactly).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch
from tqdm.auto import tqdm

from .embedding import Embedding
from .io import InputError, load_npz, save_npz
from .lattice import HexMesh
from .sim import ShapeTargetingSim, SimConfig

log = logging.getLogger("physface.simulate")

STRETCH_WARN = 10.0
"""Actuation eigenvalues beyond 1/10..10 (a tenfold stretch or squeeze of the rest shape) are warned about."""


@dataclass
class SimulationInputs:
    """Everything one run needs. A (T,H,8,3,3); jaw (T,4,4) or None; fixed (n,) node indices or None."""

    hexmesh: HexMesh
    A: np.ndarray
    embedding: Embedding | None = None
    jaw: np.ndarray | None = None
    fixed: np.ndarray | None = None

    @classmethod
    def load(cls, hexmesh, actuation, embedding=None, jaw=None, fixed=None) -> SimulationInputs:
        mesh = HexMesh.from_npz(hexmesh)
        A = load_npz(actuation, required=("A",))["A"]
        H = mesh.n_hexes
        if A.ndim != 5 or A.shape[1:] != (H, 8, 3, 3):
            raise InputError(actuation, f"A must be (T,{H},8,3,3) for this hex mesh, got {A.shape}")
        if A.shape[0] == 0:
            raise InputError(actuation, "A holds no frame")
        if not np.isfinite(A).all():
            frames = np.flatnonzero(~np.isfinite(A).reshape(len(A), -1).all(1))
            raise InputError(actuation, f"A holds NaN or infinite values in frames {frames[:10].tolist()}")
        if np.abs(A - np.swapaxes(A, -1, -2)).max() > 1e-9 * max(1.0, np.abs(A).max()):
            raise InputError(actuation, "A must be symmetric (A[..., i, j] == A[..., j, i])")
        ev = np.linalg.eigvalsh(A.reshape(-1, 3, 3)).reshape(len(A), -1)
        if (ev <= 0).any():
            frames = np.flatnonzero((ev <= 0).any(1))
            raise InputError(actuation, f"A must be positive definite (a rest shape to target), but has "
                                        f"eigenvalues <= 0 (down to {ev.min():.3g}) in frames {frames[:10].tolist()}")
        if ev.max() > STRETCH_WARN or ev.min() < 1.0 / STRETCH_WARN:
            log.warning("%s: A stretches by %.3g..%.3g (beyond 1/%g..%g): meant as a stretch ratio, not a "
                        "displacement?", actuation, ev.min(), ev.max(), STRETCH_WARN, STRETCH_WARN)  # fmt: skip
        emb = Embedding.from_npz(embedding, n_hexes=H) if embedding else None
        T = None
        if jaw:
            T = load_npz(jaw, required=("transforms",))["transforms"]
            if T.shape != (len(A), 4, 4):
                raise InputError(jaw, f"transforms must be ({len(A)},4,4) to match A, got {T.shape}")
            if not np.isfinite(T).all():
                raise InputError(jaw, "transforms hold NaN or infinite values")
            Rj = T[:, :3, :3]
            err = np.abs(Rj @ np.swapaxes(Rj, 1, 2) - np.eye(3)).max()
            if err > 1e-6 or (np.linalg.det(Rj) <= 0).any():
                raise InputError(jaw, f"transforms are not rigid (rotation error {err:.2g})")
            if emb is None or "mandible" not in emb:
                raise InputError(jaw, "jaw transforms given but no embedding with a mandible (--embedding)")
        fx = None
        if fixed:
            fx = np.asarray(load_npz(fixed, required=("nodes",))["nodes"], np.int64).ravel()
            if len(fx) and (fx.min() < 0 or fx.max() >= mesh.n_nodes):
                raise InputError(fixed, f"node indices out of range [0, {mesh.n_nodes})")
        if emb is None and fx is None:
            raise InputError(hexmesh, "nothing holds the lattice: give --embedding (bones) or --fixed nodes")
        return cls(hexmesh=mesh, A=A, embedding=emb, jaw=T, fixed=fx)


@dataclass
class SimulationResult:
    """nodes (T,N,3) [mm]; face (T,V,3) [mm] or None; iterations (T,); residual (T,); seconds (T,)."""

    nodes: np.ndarray
    face: np.ndarray | None
    iterations: np.ndarray
    residual: np.ndarray
    seconds: np.ndarray
    face_faces: np.ndarray | None = None
    contact: dict | None = None
    """With contact: per-frame ``min_distance_mm``, ``n_collisions``, ``converged`` (T,) of the IPC solves."""

    def save(self, path) -> None:
        arrays = {"nodes": self.nodes, "iterations": self.iterations, "residual": self.residual,
                  "seconds": self.seconds}  # fmt: skip
        for k, v in (self.contact or {}).items():
            arrays[f"contact_{k}"] = np.asarray(v)
        if self.face is not None:
            arrays["face"] = self.face
            if self.face_faces is not None:
                arrays["faces"] = self.face_faces
        save_npz(path, arrays)


@dataclass
class BoneAttachment:
    """Attached skull and mandible vertices: W (B,N) sparse, rest targets (B,3) [mm], jaw mask (B,) bool."""

    W: sp.csr_matrix
    rest: np.ndarray
    jaw_mask: np.ndarray

    @classmethod
    def from_embedding(cls, mesh: HexMesh, emb: Embedding | None) -> BoneAttachment | None:
        blocks, rests, is_jaw = [], [], []
        for name in ("skull", "mandible"):
            if emb is not None and name in emb and emb[name].attached.any():
                W = emb[name].matrix(mesh.hexes, mesh.n_nodes, only_attached=True)
                blocks.append(W)
                rests.append(W @ mesh.nodes)  # embedded rest positions: A = I, identity jaw -> rest exactly
                is_jaw.append(np.full(W.shape[0], name == "mandible"))
        if not blocks:
            return None
        return cls(W=sp.vstack(blocks).tocsr(), rest=np.concatenate(rests), jaw_mask=np.concatenate(is_jaw))

    def targets(self, jaw: torch.Tensor | None, T: int | None = None) -> torch.Tensor:
        """Bone targets (T,B,3): skull at rest, mandible moved by the jaw transforms (T,4,4) (torch, differentiable)."""
        rest = torch.as_tensor(self.rest, dtype=torch.float64, device=None if jaw is None else jaw.device)
        if jaw is None:
            return rest.expand(T or 1, -1, -1).clone()
        mask = torch.as_tensor(self.jaw_mask, device=jaw.device)
        moved = rigid_transform(jaw, rest)
        return torch.where(mask[None, :, None], moved, rest.expand_as(moved))


def rigid_transform(T: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """Points P (B,3) moved by the transforms T (T,4,4): (T,B,3) (torch, differentiable)."""
    return torch.einsum("tij,bj->tbi", T[:, :3, :3], P) + T[:, None, :3, 3]


def build_simulator(inputs: SimulationInputs, config: SimConfig, device="cpu"):
    """The simulator plus a function giving the bone targets (t,B,3) of frames ``frames``."""
    mesh = inputs.hexmesh
    bones = BoneAttachment.from_embedding(mesh, inputs.embedding)
    sim = ShapeTargetingSim(mesh, config, attachment=None if bones is None else bones.W, fixed_nodes=inputs.fixed,
                            device=device)  # fmt: skip
    if bones is None:
        return sim, lambda frames: None

    def targets(frames: np.ndarray) -> torch.Tensor:
        jaw = None if inputs.jaw is None else torch.as_tensor(inputs.jaw[frames], dtype=torch.float64)
        return bones.targets(jaw, len(frames)).to(sim.device)

    return sim, targets


def run_simulation(inputs: SimulationInputs, config: SimConfig, device="cpu", batch: int = 16,
                   progress: bool = False, contact_lips: np.ndarray | None = None,
                   contact: dict | None = None) -> SimulationResult:  # fmt: skip
    """Solve all frames, ``batch`` at a time, each batch warm-started from the last solution.

    ``contact_lips`` (V,) bool face-vertex mask: solve with IPC contact on that part of the embedded face instead
    (ContactConfig fields ``contact``), frame after frame from the rest shape, each from the previous result.
    """
    sim, targets = build_simulator(inputs, config, device)
    T = len(inputs.A)
    if contact_lips is not None:
        return _run_contact(inputs, sim, targets, contact_lips, contact, progress)
    nodes = np.empty((T, sim.N, 3))
    its, res, secs = np.zeros(T, np.int64), np.zeros(T), np.zeros(T)
    prev = None
    for start in tqdm(range(0, T, batch), desc="simulate", unit="batch", disable=not progress):
        frames = np.arange(start, min(T, start + batch))
        A = torch.as_tensor(inputs.A[frames], device=sim.device)
        x0 = None if prev is None else prev.expand(len(frames), -1, -1)
        x, info, _ = sim.forward(A, targets(frames), x0=x0)
        nodes[frames] = x.cpu().numpy()
        its[frames], res[frames] = info.iterations, info.residual
        secs[frames] = info.seconds["total"] / len(frames)
        prev = x[-1:]
    face = faces = None
    if inputs.embedding is not None and "face" in inputs.embedding:
        Wf = inputs.embedding["face"].matrix(inputs.hexmesh.hexes, sim.N)
        face = np.stack([Wf @ n for n in nodes])
        faces = inputs.embedding.faces.get("face")
    return SimulationResult(nodes=nodes, face=face, iterations=its, residual=res, seconds=secs, face_faces=faces)


def _run_contact(inputs, sim, targets, lips, contact, progress) -> SimulationResult:
    from .contact import ContactSolver, solve_sequence

    if inputs.embedding is None or "face" not in inputs.embedding:
        raise InputError(None, "contact needs the embedded face (--embedding with a face)")
    Wf = inputs.embedding["face"].matrix(inputs.hexmesh.hexes, sim.N)
    solver = ContactSolver.for_lips(sim, Wf, inputs.embedding.faces["face"], lips, contact)
    T = len(inputs.A)
    A = torch.as_tensor(inputs.A, device=sim.device)
    bone = targets(np.arange(T))
    nodes, stats = solve_sequence(solver, lambda t: (A[t : t + 1], None if bone is None else bone[t : t + 1]), T,
                                  inputs.hexmesh.nodes.copy(), progress=progress)  # fmt: skip
    face = np.stack([Wf @ n for n in nodes])
    arr = {k: np.array([getattr(s, k) for s in stats]) for k in ("min_distance_mm", "n_collisions", "converged")}
    return SimulationResult(nodes=nodes, face=face, iterations=np.array([s.iterations for s in stats]),
                            residual=np.array([s.residual for s in stats]),
                            seconds=np.array([s.seconds for s in stats]), face_faces=inputs.embedding.faces.get("face"),
                            contact=arr)  # fmt: skip

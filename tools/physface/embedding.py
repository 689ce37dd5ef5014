"""Trilinear embedding of surfaces (face, skull, mandible) in a hex lattice.

Each embedded vertex v has a hex ``e = <name>_hex[v]`` and 8 weights ``w = <name>_weights[v]`` (rows sum to 1),
and its position is ``sum_k w_k nodes[hexes[e, k]]``: as a sparse matrix, ``W @ nodes`` with ``W`` (V,N).
``<name>_attached[v]`` says whether the vertex lies in tissue; only attached bone vertices are tied to their
bone by the attachment energy. ``<name>_clamp_mm[v]`` is how far the embedded position lies from the vertex
(0 where the vertex lies inside its cell).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .io import InputError, load_npz, save_npz

SURFACES = ("face", "skull", "mandible")


@dataclass(frozen=True)
class SurfaceEmbedding:
    """Embedding of one surface. hex (V,) int64; weights (V,8) float64; attached (V,) bool; clamp_mm (V,)."""

    hex: np.ndarray
    weights: np.ndarray
    attached: np.ndarray
    clamp_mm: np.ndarray

    def matrix(self, hexes: np.ndarray, n_nodes: int, only_attached: bool = False) -> sp.csr_matrix:
        """Sparse (V,N) (or (V_attached,N)) matrix W with ``W @ nodes`` = embedded positions."""
        sel = np.flatnonzero(self.attached) if only_attached else np.arange(len(self.hex))
        rows = np.repeat(np.arange(len(sel)), 8)
        cols = hexes[self.hex[sel]].ravel()
        W = sp.csr_matrix((self.weights[sel].ravel(), (rows, cols)), shape=(len(sel), n_nodes))
        W.sum_duplicates()
        return W


@dataclass(frozen=True)
class Embedding:
    """The embedded surfaces of one identity, by name (a subset of ``face``, ``skull``, ``mandible``)."""

    surfaces: dict[str, SurfaceEmbedding] = field(default_factory=dict)
    faces: dict[str, np.ndarray] = field(default_factory=dict)  # triangles of each surface, (F,3) int64

    def __contains__(self, name: str) -> bool:
        return name in self.surfaces

    def __getitem__(self, name: str) -> SurfaceEmbedding:
        return self.surfaces[name]

    def to_npz(self, path, extra: dict | None = None) -> None:
        arrays: dict[str, np.ndarray] = {}
        for name, s in self.surfaces.items():
            arrays[f"{name}_hex"] = s.hex
            arrays[f"{name}_weights"] = s.weights
            arrays[f"{name}_attached"] = s.attached
            arrays[f"{name}_clamp_mm"] = s.clamp_mm
            if name in self.faces:
                arrays[f"{name}_faces"] = self.faces[name]
        arrays.update(extra or {})
        save_npz(path, arrays)

    @classmethod
    def from_npz(cls, path, n_hexes: int | None = None) -> Embedding:
        d = load_npz(path)
        surfaces, faces = {}, {}
        for name in SURFACES:
            if f"{name}_hex" not in d:
                continue
            hx = np.asarray(d[f"{name}_hex"], np.int64)
            w = np.asarray(d.get(f"{name}_weights"), np.float64)
            if w.shape != (len(hx), 8):
                raise InputError(path, f"{name}_weights must be ({len(hx)},8), got {w.shape}")
            if n_hexes is not None and len(hx) and (hx.min() < 0 or hx.max() >= n_hexes):
                raise InputError(path, f"{name}_hex indices out of range [0, {n_hexes}) of the hex mesh")
            att = np.asarray(d.get(f"{name}_attached", np.ones(len(hx), bool)), bool)
            clamp = np.asarray(d.get(f"{name}_clamp_mm", np.zeros(len(hx))), np.float64)
            surfaces[name] = SurfaceEmbedding(hex=hx, weights=w, attached=att, clamp_mm=clamp)
            if f"{name}_faces" in d:
                faces[name] = np.asarray(d[f"{name}_faces"], np.int64)
        if not surfaces:
            raise InputError(path, f"no embedded surface found (expected keys like face_hex; one of {SURFACES})")
        return cls(surfaces=surfaces, faces=faces)

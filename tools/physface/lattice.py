"""Regular hexahedral lattices: corner order, trilinear shape functions, 2x2x2 Gauss quadrature.

A lattice of spacing ``h`` [mm] has cells indexed by integer ``ijk``; cell ``ijk`` spans
``origin + h * [ijk, ijk + 1]``. A cell may appear several times (one copy per disconnected piece of tissue
inside it, the virtual-node construction of Nesme et al. 2009): every copy keeps the same geometry and thus
the same shape-function gradients, so the 8 gradient matrices ``D_q`` are precomputed once for all hexes.

Corner order is VTK's (``VTK_HEXAHEDRON``): the bottom face (z = 0) counter-clockwise seen from +z, then the top
face in the same order. Gauss point ``q`` sits next to corner ``q`` at local coordinates
``0.5 + (corner_q - 0.5) / sqrt(3)``, weight ``h^3 / 8``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import InputError, load_npz, save_npz

#: (8,3) local coordinates of the corners in VTK order.
VTK_CORNERS = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.int64
)

#: DiffPD's lexicographic corner ``4*i + 2*j + k`` -> VTK corner order.
LEXICOGRAPHIC_TO_VTK = np.array([0, 4, 6, 2, 1, 5, 7, 3], dtype=np.int64)

#: (8,3) local coordinates of the 2x2x2 Gauss points, point q next to corner q.
GAUSS_POINTS = 0.5 + (VTK_CORNERS - 0.5) / np.sqrt(3.0)


def trilinear_weights(u: np.ndarray) -> np.ndarray:
    """Trilinear shape functions of the 8 VTK corners.

    u : (n,3) local coordinates in the cell (0..1 inside) -> (n,8) weights, rows summing to 1.
    """
    u = np.asarray(u, dtype=np.float64)
    c = VTK_CORNERS[None, :, :]
    return np.prod(np.where(c == 1, u[:, None, :], 1.0 - u[:, None, :]), axis=2)


def trilinear_gradients(u: np.ndarray) -> np.ndarray:
    """Gradients of the 8 shape functions with respect to local coordinates: (n,3) -> (n,3,8)."""
    u = np.asarray(u, dtype=np.float64)
    c = VTK_CORNERS[None, :, :]  # (1,8,3)
    f = np.where(c == 1, u[:, None, :], 1.0 - u[:, None, :])  # (n,8,3) factor per axis
    df = np.where(c == 1, 1.0, -1.0) * np.ones_like(f)  # derivative of each factor
    out = np.empty((len(u), 3, 8))
    for j in range(3):
        others = [a for a in range(3) if a != j]
        out[:, j, :] = df[:, :, j] * f[:, :, others[0]] * f[:, :, others[1]]
    return out


def gauss_gradients(h: float) -> np.ndarray:
    """The 8 shape-function gradient matrices ``D_q`` [1/mm] of a cell of spacing ``h``: (8 gauss, 3, 8 corners).

    The deformation gradient at Gauss point q of a hex with corner positions ``X`` (8,3) is ``F = X.T @ D_q.T``.
    """
    return trilinear_gradients(GAUSS_POINTS) / float(h)


@dataclass(frozen=True)
class HexMesh:
    """A regular hexahedral simulation lattice.

    nodes : (N,3) float64, rest positions [mm]
    hexes : (H,8) int64, node indices in VTK corner order
    spacing : float, cell edge length h [mm]
    origin : (3,) float64, lattice origin [mm]; cell ijk spans origin + h * [ijk, ijk + 1]
    ijk : (H,3) int64, integer cell of each hex (repeated for virtual copies of one cell)
    """

    nodes: np.ndarray
    hexes: np.ndarray
    spacing: float
    origin: np.ndarray
    ijk: np.ndarray

    def __post_init__(self):
        if self.nodes.ndim != 2 or self.nodes.shape[1] != 3:
            raise ValueError(f"nodes must be (N,3), got {self.nodes.shape}")
        if self.hexes.ndim != 2 or self.hexes.shape[1] != 8:
            raise ValueError(f"hexes must be (H,8), got {self.hexes.shape}")
        if self.ijk.shape != (len(self.hexes), 3):
            raise ValueError(f"ijk must be (H,3) = ({len(self.hexes)},3), got {self.ijk.shape}")
        if not self.spacing > 0:
            raise ValueError(f"spacing must be positive, got {self.spacing}")

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def n_hexes(self) -> int:
        return len(self.hexes)

    def gauss_points(self) -> np.ndarray:
        """(H,8,3) rest positions [mm] of the Gauss points, point q next to corner q."""
        w = trilinear_weights(GAUSS_POINTS)  # (8 gauss, 8 corners)
        return np.einsum("qk,hkc->hqc", w, self.nodes[self.hexes])

    def components(self, through: str = "node") -> tuple[int, np.ndarray]:
        """Connected pieces of the lattice: (count, (H,) label per hex). ``through`` "node": hexes sharing a node
        are connected; "face": only hexes sharing a face (4 nodes). A face-connected piece that meets the rest
        by an edge or a node alone turns freely about it (the shape-targeting energy does not change)."""
        import scipy.sparse as sp
        from scipy.sparse.csgraph import connected_components

        if through not in ("node", "face"):
            raise ValueError(f"through must be node or face, got {through!r}")
        H = self.n_hexes
        rows = np.repeat(np.arange(H), 8)
        inc = sp.csr_matrix((np.ones(8 * H), (rows, self.hexes.ravel())), shape=(H, self.n_nodes))
        shared = (inc @ inc.T).tocsr()
        if through == "face":
            shared.data = (shared.data >= 4).astype(np.float64)
            shared.eliminate_zeros()
        n, labels = connected_components(shared, directed=False)
        return n, labels

    def to_npz(self, path, extra: dict | None = None) -> None:
        save_npz(
            path,
            {
                "nodes": self.nodes,
                "hexes": self.hexes,
                "spacing_mm": np.float64(self.spacing),
                "origin_mm": self.origin,
                "ijk": self.ijk,
                **(extra or {}),
            },
        )

    @classmethod
    def from_npz(cls, path) -> HexMesh:
        d = load_npz(path, required=("nodes", "hexes", "spacing_mm", "origin_mm", "ijk"))
        try:
            mesh = cls(
                nodes=np.asarray(d["nodes"], np.float64),
                hexes=np.asarray(d["hexes"], np.int64),
                spacing=float(d["spacing_mm"]),
                origin=np.asarray(d["origin_mm"], np.float64),
                ijk=np.asarray(d["ijk"], np.int64),
            )
        except ValueError as exc:
            raise InputError(path, str(exc)) from exc
        if len(mesh.hexes) and (mesh.hexes.min() < 0 or mesh.hexes.max() >= mesh.n_nodes):
            raise InputError(path, f"hex node indices out of range [0, {mesh.n_nodes})")
        if not np.isfinite(mesh.nodes).all():
            raise InputError(path, "nodes hold NaN or infinite coordinates")
        # the rest lattice is regular: corner c of hex e lies at origin + h (ijk_e + corner_c)
        want = mesh.origin + mesh.spacing * (mesh.ijk[:, None, :] + VTK_CORNERS[None, :, :])
        err = np.abs(mesh.nodes[mesh.hexes] - want).max(axis=(1, 2)) if len(mesh.hexes) else np.zeros(0)
        bad = np.flatnonzero(err > 1e-6 * max(1.0, mesh.spacing))
        if len(bad):
            raise InputError(path, f"{len(bad)} hexes disagree with their cell ijk (hex {bad[0]}: a corner "
                                   f"{err[bad[0]]:.3g} mm from origin_mm + spacing_mm * (ijk + corner); VTK corner "
                                   "order expected)")  # fmt: skip
        return mesh


def box_lattice(shape: tuple[int, int, int], spacing: float, origin=(0.0, 0.0, 0.0)) -> HexMesh:
    """A full box of ``nx*ny*nz`` cells (benchmarks and tests). Node index = i + (nx+1) * (j + (ny+1) * k)."""
    nx, ny, nz = (int(s) for s in shape)
    origin = np.asarray(origin, dtype=np.float64)
    gi, gj, gk = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij")
    grid = np.stack([gi.ravel(order="F"), gj.ravel(order="F"), gk.ravel(order="F")], axis=1)
    nodes = origin + spacing * grid.astype(np.float64)
    ci, cj, ck = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    ijk = np.stack([ci.ravel(order="F"), cj.ravel(order="F"), ck.ravel(order="F")], axis=1)
    corner = ijk[:, None, :] + VTK_CORNERS[None, :, :]
    hexes = corner[..., 0] + (nx + 1) * (corner[..., 1] + (ny + 1) * corner[..., 2])
    return HexMesh(nodes=nodes, hexes=hexes.astype(np.int64), spacing=float(spacing), origin=origin, ijk=ijk)


def load_hexmesh(path: str | Path) -> HexMesh:
    return HexMesh.from_npz(path)

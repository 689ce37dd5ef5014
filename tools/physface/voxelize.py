"""Soft-tissue voxelization: a hex lattice with virtual copies of cut cells, and the surface embedding.

Method notes section 2 (the paper's section 4.4): the material space is the soft tissue, i.e. the points ``x``
with ``w_face(x) > 1/2`` (generalized winding number, Jacobson et al. 2013, so the open ICT head still has an
inside), ``w_bone(x) < 1/2`` for every bone and, optionally, ``d_face(x) < shell_depth``. It is covered by the
cells of a lattice of spacing ``h`` that hold some tissue.

Thin gaps (lips at rest, touching or thinner than a cell) must stay open. Following Nesme et al. 2009
("Preserving topology and elasticity for embedded deformable models"), each cell is split into the connected
pieces of tissue it holds; every piece becomes its own hex (a virtual copy with the cell's geometry), and a
lattice vertex gets one node per group of incident pieces that are connected to each other. Connectivity is
measured on a graph of tissue samples (``s^3`` per cell at sub-cell centres, only in cells a surface passes
through; other cells are uniform and count as one fully connected piece) plus every surface vertex pushed a
little into the tissue. A graph edge is dropped when its segment crosses any surface (ray test), which is what
separates two lips that touch.

Every surface vertex is embedded in the hex copy holding its piece with exact trilinear weights
(``sum_k w_k nodes[hexes[e, k]] = v``). Bone vertices that lie outside the tissue (bones cross the mouth
cavity, or stick out of the face) go to the nearest hex copy with clamped local coordinates; they are not
``attached`` and the clamp distance is recorded.

Conventions: millimetres, float64, row-major, VTK hex corner order, cell ``ijk`` spans
``origin + h * [ijk, ijk + 1]``, linear cell index ``i + nx * (j + ny * k)``.
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .config import build_config
from .embedding import Embedding, SurfaceEmbedding
from .io import InputError, atomic_path, check_surface
from .lattice import VTK_CORNERS, HexMesh, trilinear_weights

log = logging.getLogger("physface.voxelize")

#: the surfaces, in the order their vertex points enter the graph; bones are ``skull`` and ``mandible``
_NAMES = ("face", "skull", "mandible")


@dataclass(frozen=True)
class VoxelizeConfig:
    """Settings of the voxelization stage (the ``voxelize`` section of config.yaml)."""

    spacing_mm: float
    """Cell edge length h [mm], > 0."""
    subsamples: int = 4
    """Samples per cell and axis (s) for tissue classification and piece detection in cells a surface cuts."""
    max_cells: int = 2_000_000
    """Budget: refuse a face whose padded bounding-box lattice has more cells than this."""
    shell_depth_mm: float | None = None
    """If set, tissue is also limited to cells holding a point within this distance [mm] of the face surface
    (cut at cell resolution: kept if the cell centre lies within shell_depth + h*sqrt(3)/2)."""
    min_bone_inside_fraction: float = 0.5
    """Refuse a bone when fewer of its vertices than this fraction lie inside the face: winding number above
    the threshold, or enclosed by it (rays along all six axis directions hit the face; the mouth counts)."""
    winding_threshold: float = 0.5
    """A point is inside a surface when its generalized winding number exceeds this value."""
    unanchored: str = "drop"
    """Pieces of tissue (hexes connected through shared faces) that no bone holds, touching none or at fewer than
    three points off one line (slivers and islands of a real head): ``drop`` them from the lattice
    (a warning counts them; their surface vertices are clamped to the nearest kept hex), or ``keep`` them for
    fixed nodes to hold (``simulate --fixed``; a simulation with bones alone is singular with them)."""

    def __post_init__(self):
        if self.unanchored not in ("drop", "keep"):
            raise ValueError(f"unanchored must be drop or keep, got {self.unanchored!r}")
        if not (np.isfinite(self.spacing_mm) and self.spacing_mm > 0):
            raise ValueError(f"spacing_mm must be a positive number of millimetres, got {self.spacing_mm}")
        if int(self.subsamples) != self.subsamples or self.subsamples < 1:
            raise ValueError(f"subsamples must be an integer >= 1, got {self.subsamples}")
        if int(self.max_cells) != self.max_cells or self.max_cells < 1:
            raise ValueError(f"max_cells must be an integer >= 1, got {self.max_cells}")
        if self.shell_depth_mm is not None and not self.shell_depth_mm > 0:
            raise ValueError(f"shell_depth_mm must be > 0 or null, got {self.shell_depth_mm}")
        if not 0.0 <= self.min_bone_inside_fraction <= 1.0:
            raise ValueError(f"min_bone_inside_fraction must lie in [0, 1], got {self.min_bone_inside_fraction}")
        if not 0.0 < self.winding_threshold < 1.0:
            raise ValueError(f"winding_threshold must lie in (0, 1), got {self.winding_threshold}")

    @classmethod
    def from_dict(cls, values: dict) -> VoxelizeConfig:
        """Build from a mapping of field names (a stage's JSON); unknown keys are refused with ValueError."""
        if "spacing_mm" not in (values or {}):
            raise ValueError("spacing_mm is required")
        return build_config(cls, values, "voxelize")


@dataclass
class VoxelizeReport:
    """What the voxelization made; ``to_dict`` gives the JSON report."""

    n_cells: int
    """distinct cells ijk"""
    n_hexes: int
    """hexes, virtual copies included"""
    n_virtual_copies: int
    """n_hexes - n_cells"""
    n_nodes: int
    n_components: int
    """connected pieces of the lattice (hexes sharing a node)"""
    spacing_mm: float
    origin_mm: list[float]
    shape: list[int]
    """cells per axis of the bounding-box lattice"""
    seconds: float
    surfaces: dict[str, dict] = field(default_factory=dict)
    """per surface: n_vertices, n_attached, n_clamped, max_clamp_mm"""
    n_merged_pieces: int = 0
    """virtual copies cut off from every bone, merged back into an anchored copy of their cell"""
    n_unanchored_pieces: int = 0
    """pieces of tissue that no bone holds (left for fixed nodes to hold, or dropped: VoxelizeConfig.unanchored)"""
    n_unanchored_hexes: int = 0
    """hexes in those pieces"""

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------------
# geometry helpers


def _orientation(V: np.ndarray, F: np.ndarray) -> float:
    """+1 if the triangles face outward (positive signed volume), else -1 (also for open surfaces)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = np.einsum("ij,ij->", a - a.mean(0), np.cross(b - a.mean(0), c - a.mean(0))) / 6.0
    return 1.0 if vol >= 0 else -1.0


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(V,3) area-weighted unit vertex normals (zero for unreferenced vertices)."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # 2 * area * unit normal
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def _winding(V: np.ndarray, F: np.ndarray, sign: float, Q: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """Generalized winding number of ``Q`` (n,3) with respect to (V,F), oriented so inside is positive."""
    import igl

    out = np.empty(len(Q))
    for s in range(0, len(Q), chunk):
        out[s : s + chunk] = igl.fast_winding_number(V, F, np.ascontiguousarray(Q[s : s + chunk]))
    return sign * out


def _unsigned_distance(V: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    import igl

    if len(Q) == 0:
        return np.zeros(0)
    return np.sqrt(igl.point_mesh_squared_distance(np.ascontiguousarray(Q), V, F)[0])


def _subdivide(T: np.ndarray, max_edge: float) -> np.ndarray:
    """Split triangles (m,3,3) 1-to-4 until no edge is longer than ``max_edge``."""
    done = []
    while len(T):
        e = np.linalg.norm(T - np.roll(T, 1, axis=1), axis=2).max(axis=1)
        big = e > max_edge
        done.append(T[~big])
        B = T[big]
        if not len(B):
            break
        a, b, c = B[:, 0], B[:, 1], B[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        T = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], axis=0)
    return np.concatenate(done, axis=0) if done else np.zeros((0, 3, 3))


def _mark_subcells(V, F, origin, delta, grid_shape) -> np.ndarray:
    """Sub-cell coordinates (k,3) of the sample grid whose (closed) boxes meet a triangle's bounding box.

    Conservative: a segment between two samples can cross the surface only if one of their sub-cells is
    marked, and a cell without a marked sub-cell lies wholly on one side of the surface.
    """
    T = _subdivide(V[F], 2.0 * delta)
    tol = 1e-9
    lo = np.floor((T.min(axis=1) - origin) / delta - tol).astype(np.int64)
    hi = np.floor((T.max(axis=1) - origin) / delta + tol).astype(np.int64)
    top = np.asarray(grid_shape, np.int64) - 1
    inside = (hi >= 0).all(axis=1) & (lo <= top).all(axis=1)
    lo, hi = np.clip(lo[inside], 0, top), np.clip(hi[inside], 0, top)
    ext = hi - lo + 1
    K = int(ext.max()) if len(ext) else 0
    out = []
    for off in itertools.product(range(K), repeat=3):
        ok = (ext > np.asarray(off)).all(axis=1)
        out.append(lo[ok] + np.asarray(off))
    if not out:
        return np.zeros((0, 3), np.int64)
    sub = np.concatenate(out, axis=0)
    return np.unique(_lin(sub, grid_shape))


def _lin(c: np.ndarray, shape) -> np.ndarray:
    """Linear index ``i + nx * (j + ny * k)`` of integer coordinates (n,3)."""
    return c[:, 0] + shape[0] * (c[:, 1] + shape[1] * c[:, 2])


def _unlin(idx: np.ndarray, shape) -> np.ndarray:
    i = idx % shape[0]
    j = (idx // shape[0]) % shape[1]
    k = idx // (shape[0] * shape[1])
    return np.stack([i, j, k], axis=1)


def _lookup(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Position of each key in ``sorted_keys``, -1 where absent."""
    pos = np.searchsorted(sorted_keys, keys)
    pos = np.minimum(pos, max(len(sorted_keys) - 1, 0))
    found = (sorted_keys[pos] == keys) if len(sorted_keys) else np.zeros(len(keys), bool)
    return np.where(found, pos, -1)


class _SegmentTester:
    """Which segments P0 -> P1 cross any of the surfaces (embree through trimesh, distances in float64)."""

    def __init__(self, meshes: list[tuple[np.ndarray, np.ndarray]]):
        import trimesh

        V = np.concatenate([m[0] for m in meshes], axis=0)
        offs = np.cumsum([0] + [len(m[0]) for m in meshes[:-1]])
        F = np.concatenate([m[1] + o for m, o in zip(meshes, offs, strict=True)], axis=0)
        mesh = trimesh.Trimesh(V, F, process=False)
        if trimesh.ray.has_embree:
            from trimesh.ray.ray_pyembree import RayMeshIntersector
        else:  # pragma: no cover - embreex is a dependency; the pure-numpy tracer is much slower
            from trimesh.ray.ray_triangle import RayMeshIntersector

            log.warning("embreex not available: segment tests use trimesh's slow ray tracer")
        self._ray = RayMeshIntersector(mesh)
        self._p0 = V[F[:, 0]]
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        self._n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def hits(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) bool: the ray from each origin along its unit direction hits some triangle."""
        return self._ray.intersects_first(origins, directions) >= 0

    def crosses(self, P0: np.ndarray, P1: np.ndarray, chunk: int = 1 << 19) -> np.ndarray:
        out = np.zeros(len(P0), bool)
        for s in range(0, len(P0), chunk):
            a, b = P0[s : s + chunk], P1[s : s + chunk]
            d = b - a
            L = np.linalg.norm(d, axis=1)
            ok = L > 0
            hit = np.full(len(a), -1)
            if ok.any():
                hit[ok] = self._ray.intersects_first(a[ok], d[ok] / L[ok, None])
            h = hit >= 0
            # distance along the ray to the plane of the first triangle hit
            nd = np.einsum("ij,ij->i", self._n[hit[h]], d[h] / L[h, None])
            num = np.einsum("ij,ij->i", self._n[hit[h]], self._p0[hit[h]] - a[h])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(np.abs(nd) > 1e-12, num / nd, np.inf)
            res = np.zeros(len(a), bool)
            res[h] = t < L[h]
            out[s : s + chunk] = res
        return out


def _enclosed(V: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(n,) bool: rays from ``Q`` along all six axis directions hit the surface (Q lies in it or a cavity)."""
    if len(Q) == 0:
        return np.zeros(0, bool)
    tester = _SegmentTester([(V, F)])
    hit = np.ones(len(Q), bool)
    for d in np.concatenate([np.eye(3), -np.eye(3)]):
        hit &= tester.hits(Q, np.broadcast_to(d, Q.shape))
    return hit


# corner pairs shared by a cell and its neighbour at offset d: d -> (corners of A, corners of B)
def _shared_corners() -> dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]]:
    lut = {tuple(c): k for k, c in enumerate(VTK_CORNERS.tolist())}
    table = {}
    for d in itertools.product((-1, 0, 1), repeat=3):
        if d == (0, 0, 0):
            continue
        ka, kb = [], []
        for k, c in enumerate(VTK_CORNERS.tolist()):
            cb = tuple(ci - di for ci, di in zip(c, d, strict=True))
            if cb in lut:
                ka.append(k)
                kb.append(lut[cb])
        table[d] = (np.array(ka, np.int64), np.array(kb, np.int64))
    return table


_SHARED = _shared_corners()


# ----------------------------------------------------------------------------------------------------
# the stage


def voxelize(
    face: tuple[np.ndarray, np.ndarray],
    skull: tuple[np.ndarray, np.ndarray] | None,
    mandible: tuple[np.ndarray, np.ndarray] | None,
    config: VoxelizeConfig,
    paths: dict[str, str] | None = None,
    progress: bool = False,
) -> tuple[HexMesh, Embedding, VoxelizeReport]:
    """Voxelize the soft tissue between the face surface and the bones and embed the three surfaces.

    Parameters
    ----------
    face : (V,3) float64 vertex positions [mm] and (F,3) int64 triangles of the face surface (may be open)
    skull, mandible : the same for the bones, or None
    config : VoxelizeConfig
    paths : 'face'/'skull'/'mandible' -> file name, used only in error messages
    progress : show a progress bar over the phases

    Returns
    -------
    hexmesh : HexMesh, H hexes (virtual copies share ijk) over N nodes
    embedding : Embedding with one SurfaceEmbedding per given surface and its triangles
    report : VoxelizeReport

    Raises
    ------
    InputError : bad meshes, a lattice over ``config.max_cells``, a bone mostly outside the face, no tissue.
    """
    from tqdm import tqdm

    t_start = time.perf_counter()
    paths = dict(paths or {})
    surfaces = _read_surfaces(face, skull, mandible, paths, float(config.winding_threshold))
    face_path = paths.get("face", "face")
    grid = _lattice(surfaces.meshes["face"][0], config, face_path)
    _check_bones_inside(surfaces, config.min_bone_inside_fraction, paths)

    bar = tqdm(total=6, desc="voxelize", disable=not progress, leave=False)
    bar.set_postfix_str("surface cells")
    sub_marks, marked = _surface_cells(surfaces, grid)
    bar.update()
    bar.set_postfix_str("cell centres")
    cells = _classify_cells(surfaces, grid, sub_marks, marked, config.shell_depth_mm)
    bar.update()
    bar.set_postfix_str("samples")
    samples = _tissue_samples(surfaces, grid, cells)
    bar.update()
    bar.set_postfix_str("graph")
    graph, edges_free, edges_test = _graph(surfaces, grid, cells, samples)
    bar.update()
    bar.set_postfix_str("segment tests")
    E, n_tested, n_crossing = _segment_tests(surfaces, edges_free, edges_test)
    bar.update()
    bar.set_postfix_str("pieces and nodes")
    pieces = _anchored_pieces(surfaces, grid, graph, E, config.unanchored, face_path, bar)
    bar.update()
    embedding, surface_reports = _embed(surfaces, grid, graph, pieces)
    bar.update()
    bar.close()

    report = _report(grid, samples, pieces, surface_reports, n_tested, n_crossing, t_start)
    return pieces.hexmesh, embedding, report


# ----------------------------------------------------------------------------------------------------
# the stage's steps


@dataclass
class _Surfaces:
    """The checked input surfaces by name (in ``_NAMES`` order), their orientation and the inside test."""

    meshes: dict[str, tuple[np.ndarray, np.ndarray]]
    """name -> (V,3) float64 vertices and (F,3) int64 triangles"""
    sign: dict[str, float]
    """name -> +1 or -1, see ``_orientation``"""
    threshold: float
    """a point is inside a surface when its generalized winding number exceeds this value"""

    @property
    def bones(self) -> list[str]:
        return [b for b in ("skull", "mandible") if b in self.meshes]

    def winding(self, name: str, Q: np.ndarray) -> np.ndarray:
        """(n,) generalized winding number of ``Q`` (n,3) with respect to surface ``name``, inside positive."""
        return _winding(*self.meshes[name], self.sign[name], Q)

    def inside(self, name: str, Q: np.ndarray) -> np.ndarray:
        """(n,) bool: ``Q`` (n,3) lies inside surface ``name``."""
        return self.winding(name, Q) > self.threshold


@dataclass
class _Grid:
    """The lattice over the face's padded bounding box and its sample grid (``s`` samples per cell and axis)."""

    h: float
    """cell edge length [mm]"""
    s: int
    """samples per cell and axis"""
    origin: np.ndarray
    """(3,) corner of cell (0, 0, 0) [mm]"""
    shape: np.ndarray
    """(3,) int64 cells per axis"""

    @property
    def delta(self) -> float:
        """sample spacing h / s [mm]"""
        return self.h / self.s

    @property
    def gshape(self) -> np.ndarray:
        """(3,) int64 samples per axis"""
        return self.shape * self.s

    @property
    def n_box(self) -> int:
        return int(np.prod(self.shape))

    @cached_property
    def cell_ijk(self) -> np.ndarray:
        """(n_box,3) integer coordinates of every cell"""
        return _unlin(np.arange(self.n_box), self.shape)

    @cached_property
    def centres(self) -> np.ndarray:
        """(n_box,3) cell centres [mm]"""
        return self.origin + self.h * (self.cell_ijk + 0.5)


@dataclass
class _Cells:
    """Which cells a surface may pass through (they are sampled) and what the others are, by their centre."""

    sub_marks: np.ndarray
    """sorted linear sample-grid indices of the sub-cells some surface may pass through"""
    marked: dict[str, np.ndarray]
    """name -> (n_box,) bool, the surface may pass through the cell"""
    sampled: np.ndarray
    """(n_box,) bool, some surface may pass through the cell"""
    inside: dict[str, np.ndarray]
    """name -> (n_box,) bool, the cell centre lies inside the surface"""
    shell_ok: np.ndarray
    """(n_box,) bool, the cell lies within the shell depth (all True without one)"""
    uniform_tissue: np.ndarray
    """(n_box,) bool, the cell is tissue throughout (no surface passes through it)"""


@dataclass
class _Samples:
    """The tissue samples in the sampled cells, sorted by their linear sample-grid index."""

    n_cells: int
    """sampled cells (within the shell) they were drawn from"""
    key: np.ndarray
    """(M,) linear sample-grid index"""
    coord: np.ndarray
    """(M,3) sample-grid coordinates"""
    cell: np.ndarray
    """(M,) linear index of the cell holding the sample"""
    pos: np.ndarray
    """(M,3) positions [mm]"""


@dataclass
class _Graph:
    """The nodes of the sample graph: M tissue samples, one node per uniform tissue cell, the vertex points."""

    n_tissue: int
    """tissue samples and uniform tissue cells, the nodes before the vertex points"""
    node_cell: np.ndarray
    """(n_graph,) linear index of each node's cell"""
    node_pos: np.ndarray
    """(n_graph,3) node positions [mm] (a vertex point: the vertex pushed a little into the tissue)"""
    node_ok: np.ndarray
    """(n_graph,) bool, the node takes part in the pieces (every sample and uniform cell; a vertex point where
    ``vp_valid``)"""
    vp_offset: dict[str, int]
    """name -> graph index of the surface's first vertex point"""
    vp_valid: dict[str, np.ndarray]
    """name -> (V,) bool, the vertex can be attached: its point lies in the lattice's box (a bone's also in
    tissue)"""


@dataclass
class _Pieces:
    """The hexes (one per piece of tissue in a cell) held by the bones, and the surface vertices in them."""

    hexmesh: HexMesh
    piece: np.ndarray
    """(n_graph,) hex index of each graph node, -1 for unused vertex points and dropped pieces"""
    hex_cell: np.ndarray
    """(H,) linear cell index of each hex"""
    attached: dict[str, np.ndarray]
    """name -> (V,) bool, the vertex lies in a kept hex's piece (``_Graph.vp_valid`` less dropped pieces)"""
    n_merged: int
    """virtual copies cut off from every bone merged into an anchored copy of their cell"""
    unanchored: tuple[int, int]
    """pieces of tissue that no bone holds and their hexes (dropped or kept)"""


def _read_surfaces(
    face: tuple[np.ndarray, np.ndarray],
    skull: tuple[np.ndarray, np.ndarray] | None,
    mandible: tuple[np.ndarray, np.ndarray] | None,
    paths: dict[str, str],
    threshold: float,
) -> _Surfaces:
    """The given surfaces as contiguous float64 / int64 arrays, checked (InputError naming ``paths[name]``)."""
    meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, mesh in zip(_NAMES, (face, skull, mandible), strict=True):
        if mesh is None:
            continue
        V = np.ascontiguousarray(mesh[0], dtype=np.float64)
        F = np.ascontiguousarray(mesh[1], dtype=np.int64)
        check_surface(paths.get(name, name), V, F)
        meshes[name] = (V, F)
    return _Surfaces(meshes=meshes, sign={n: _orientation(*meshes[n]) for n in meshes}, threshold=threshold)


def _lattice(Vf: np.ndarray, config: VoxelizeConfig, face_path: str) -> _Grid:
    """The lattice over the bounding box of the face vertices ``Vf`` padded by a cell, at least 3 cells per axis.

    Raises InputError (naming ``face_path``) when it has more than ``config.max_cells`` cells.
    """
    h = float(config.spacing_mm)
    lo, hi = Vf.min(axis=0), Vf.max(axis=0)
    shape = (np.ceil((hi - lo) / h - 1e-9).astype(np.int64) + 2).clip(min=3)
    n_box = int(np.prod(shape))
    if n_box > config.max_cells:
        raise InputError(
            face_path,
            f"the bounding-box lattice at spacing {h:g} mm has {n_box:,} cells "
            f"({' x '.join(map(str, shape))}), "
            f"over the budget of max_cells = {config.max_cells:,}; use a larger spacing",
        )
    return _Grid(h=h, s=int(config.subsamples), origin=lo - h, shape=shape)


def _check_bones_inside(surfaces: _Surfaces, min_fraction: float, paths: dict[str, str]) -> None:
    """Raise InputError (naming the bone's file) for a bone with under ``min_fraction`` of its vertices inside
    the face; a cavity of it (the mouth) counts as inside."""
    Vf, Ff = surfaces.meshes["face"]
    for b in surfaces.bones:
        Vb = surfaces.meshes[b][0]
        inside = surfaces.inside("face", Vb)
        inside[~inside] = _enclosed(Vf, Ff, Vb[~inside])
        frac = float(np.mean(inside))
        if frac < min_fraction:
            raise InputError(
                paths.get(b, b),
                f"only {100 * frac:.0f}% of the {b} vertices lie inside the face surface "
                f"(need {100 * min_fraction:.0f}%): wrong units or placement?",
            )


def _surface_cells(surfaces: _Surfaces, grid: _Grid) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The sub-cells a surface may pass through and the cells holding them.

    Returns the sorted linear sample-grid indices of those sub-cells (all surfaces) and, per surface, an
    (n_box,) bool of the cells it may pass through.
    """
    sub_marks = {}
    cell_marked = {}
    for n, (V, F) in surfaces.meshes.items():
        sub_marks[n] = _mark_subcells(V, F, grid.origin, grid.delta, grid.gshape)
        cm = np.zeros(grid.n_box, bool)
        cm[_lin(_unlin(sub_marks[n], grid.gshape) // grid.s, grid.shape)] = True
        cell_marked[n] = cm
    return np.unique(np.concatenate(list(sub_marks.values()))), cell_marked


def _classify_cells(
    surfaces: _Surfaces,
    grid: _Grid,
    sub_marks: np.ndarray,
    marked: dict[str, np.ndarray],
    shell_depth_mm: float | None,
) -> _Cells:
    """Classify the cells by their centre (inside each surface, within the shell depth of the face).

    Returns the _Cells, with ``sub_marks`` and ``marked`` from ``_surface_cells``; a cell no surface passes
    through is uniform tissue when its centre is inside the face, in no bone and in the shell.
    """
    sampled_cell = np.logical_or.reduce(list(marked.values()))
    centres, n_box, h = grid.centres, grid.n_box, grid.h
    r_cell = h * np.sqrt(3.0) / 2.0
    inside_c = {}
    for n, (V, _) in surfaces.meshes.items():
        w = np.zeros(n_box)
        if n == "face":
            sel = np.arange(n_box)
        else:  # only cells near the bone's bounding box can be inside it
            blo, bhi = V.min(axis=0) - h, V.max(axis=0) + h
            sel = np.flatnonzero(((centres >= blo) & (centres <= bhi)).all(axis=1))
        w[sel] = surfaces.winding(n, centres[sel])
        inside_c[n] = w > surfaces.threshold
    bones = surfaces.bones
    in_bone_c = np.logical_or.reduce([inside_c[b] for b in bones]) if bones else np.zeros(n_box, bool)
    shell_ok = np.ones(n_box, bool)
    if shell_depth_mm is not None:
        cand = np.flatnonzero((inside_c["face"] & ~in_bone_c) | sampled_cell)
        d = _unsigned_distance(*surfaces.meshes["face"], centres[cand])
        shell_ok[:] = False
        shell_ok[cand] = d < shell_depth_mm + r_cell
    uniform_tissue = ~sampled_cell & inside_c["face"] & ~in_bone_c & shell_ok
    return _Cells(sub_marks, marked, sampled_cell, inside_c, shell_ok, uniform_tissue)


def _tissue_samples(surfaces: _Surfaces, grid: _Grid, cells: _Cells) -> _Samples:
    """The samples at the sub-cell centres of the sampled cells in the shell that lie in tissue."""
    s = grid.s
    S = np.flatnonzero(cells.sampled & cells.shell_ok)
    sub = np.stack(np.meshgrid(np.arange(s), np.arange(s), np.arange(s), indexing="ij"), -1).reshape(-1, 3)
    scoord = (grid.cell_ijk[S][:, None, :] * s + sub[None, :, :]).reshape(-1, 3)
    scell = np.repeat(S, len(sub))
    spos = grid.origin + grid.delta * (scoord + 0.5)
    tissue = np.ones(len(scoord), bool)
    for n in surfaces.meshes:
        inside = cells.inside[n][scell]
        near = cells.marked[n][scell]
        inside[near] = surfaces.inside(n, spos[near])
        tissue &= inside if n == "face" else ~inside
    skey = _lin(scoord[tissue], grid.gshape)
    order = np.argsort(skey)
    return _Samples(len(S), skey[order], scoord[tissue][order], scell[tissue][order], spos[tissue][order])


def _graph(
    surfaces: _Surfaces, grid: _Grid, cells: _Cells, samples: _Samples
) -> tuple[_Graph, list[np.ndarray], list[tuple]]:
    """The sample graph: tissue samples, one node per uniform tissue cell, surface vertex points.

    Returns the nodes, the edges that cannot cross a surface ((k,2) arrays of node pairs) and those to ray-test
    ((i, j, P0, P1) tuples: node indices and the segments' end points).
    """
    M = len(samples.key)
    U_cells = np.flatnonzero(cells.uniform_tissue)
    super_id = np.full(grid.n_box, -1, np.int64)
    super_id[U_cells] = M + np.arange(len(U_cells))
    vp_Q, vp_cell, vp_valid, vp_offset = _vertex_points(surfaces, grid, cells.shell_ok, M + len(U_cells))
    graph = _Graph(
        n_tissue=M + len(U_cells),
        node_cell=np.concatenate([samples.cell, U_cells] + [vp_cell[n] for n in surfaces.meshes]),
        node_pos=np.concatenate([samples.pos, grid.centres[U_cells]] + [vp_Q[n] for n in surfaces.meshes]),
        node_ok=np.concatenate([np.ones(M + len(U_cells), bool)] + [vp_valid[n] for n in surfaces.meshes]),
        vp_offset=vp_offset,
        vp_valid=vp_valid,
    )
    edges_free, edges_test = _lattice_edges(grid, cells.sub_marks, samples, U_cells, super_id)
    edges_test += _vertex_point_edges(surfaces, grid, samples.key, super_id, graph)
    return graph, edges_free, edges_test


def _vertex_points(
    surfaces: _Surfaces, grid: _Grid, shell_ok: np.ndarray, first: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray], dict[str, int]]:
    """Every surface vertex pushed a little into the tissue: a vertex point, graph nodes from index ``first``.

    Returns per surface the points (V,3), their cells (V,) (linear index, clamped to the box), whether each is a
    tissue node (V,) bool (a bone's only where its point lies in tissue) and the graph index of the first point.
    """
    origin, h, shape = grid.origin, grid.h, grid.shape
    vp_Q, vp_cell, vp_valid, vp_offset = {}, {}, {}, {}
    n_vp = 0
    eps = 0.05 * grid.delta
    for n, (V, F) in surfaces.meshes.items():
        nrm = _vertex_normals(V, F) * surfaces.sign[n]
        Q = V - eps * nrm if n == "face" else V + eps * nrm
        g, gq = (V - origin) / h, (Q - origin) / h
        rg = np.round(g)
        on_plane = np.abs(g - rg) < 1e-9
        c = np.where(on_plane, np.where(gq >= rg, rg, rg - 1), np.floor(g)).astype(np.int64)
        in_box = ((c >= 0) & (c < shape)).all(axis=1)
        c = np.clip(c, 0, shape - 1)
        lc = _lin(c, shape)
        if n == "face":
            valid = in_box
        else:  # a bone vertex is attached only where its pushed point lies in tissue
            valid = in_box & shell_ok[lc]
            valid &= surfaces.inside("face", Q)
            for b in surfaces.bones:
                valid &= ~surfaces.inside(b, Q)
        vp_Q[n], vp_cell[n], vp_valid[n] = Q, lc, valid
        vp_offset[n] = first + n_vp
        n_vp += len(V)
    return vp_Q, vp_cell, vp_valid, vp_offset


def _lattice_edges(
    grid: _Grid, sub_marks: np.ndarray, samples: _Samples, U_cells: np.ndarray, super_id: np.ndarray
) -> tuple[list[np.ndarray], list[tuple]]:
    """The graph edges along the axes between tissue samples and uniform tissue cells (node ``super_id``).

    Returns the edges that cannot cross a surface (neither end in a marked sub-cell) and those to ray-test.
    """
    origin, delta, s, shape, gshape = grid.origin, grid.delta, grid.s, grid.shape, grid.gshape
    skey, scoord, spos = samples.key, samples.coord, samples.pos
    edges_free = []  # (i, j) never crossing a surface
    edges_test = []  # (i, j, P0, P1) to ray-test
    sub_marked = _lookup(sub_marks, skey) >= 0
    for ax in range(3):
        e = np.zeros(3, np.int64)
        e[ax] = 1
        # (a) sample to sample (+axis)
        nb = scoord + e
        inr = nb[:, ax] < gshape[ax]
        idx = np.flatnonzero(inr)
        j = _lookup(skey, _lin(nb[idx], gshape))
        ok = j >= 0
        i, j = idx[ok], j[ok]
        test = sub_marked[i] | sub_marked[j]
        edges_free.append(np.stack([i[~test], j[~test]], 1))
        edges_test.append((i[test], j[test], spos[i[test]], spos[j[test]]))
        # (b) sample to a uniform tissue neighbour cell (both directions)
        for sgn in (1, -1):
            nb = scoord + sgn * e
            inr = (nb[:, ax] >= 0) & (nb[:, ax] < gshape[ax])
            idx = np.flatnonzero(inr)
            sup = super_id[_lin(nb[idx] // s, shape)]
            ok = sup >= 0
            i, j = idx[ok], sup[ok]
            test = sub_marked[i]
            edges_free.append(np.stack([i[~test], j[~test]], 1))
            P1 = origin + delta * (nb[idx[ok]][test] + 0.5)
            edges_test.append((i[test], j[test], spos[i[test]], P1))
        # (c) uniform cell to uniform cell
        cu = grid.cell_ijk[U_cells] + e
        inr = cu[:, ax] < shape[ax]
        sup = np.full(len(U_cells), -1, np.int64)
        sup[inr] = super_id[_lin(cu[inr], shape)]
        ok = sup >= 0
        edges_free.append(np.stack([super_id[U_cells[ok]], sup[ok]], 1))
    return edges_free, edges_test


def _vertex_point_edges(
    surfaces: _Surfaces, grid: _Grid, skey: np.ndarray, super_id: np.ndarray, graph: _Graph
) -> list[tuple]:
    """The graph edges to ray-test from each tissue vertex point: to the 8 surrounding samples (or their uniform
    tissue cells) and along the mesh edges to its neighbours."""
    origin, delta, s, shape, gshape = grid.origin, grid.delta, grid.s, grid.shape, grid.gshape
    edges_test = []
    # (d) vertex point to the 8 surrounding samples, (e) mesh edges between vertex points
    for n, (_, F) in surfaces.meshes.items():
        valid, offset = graph.vp_valid[n], graph.vp_offset[n]
        vid = np.flatnonzero(valid)
        Q = graph.node_pos[offset + vid]
        base = np.floor((Q - origin) / delta - 0.5).astype(np.int64)
        for off in VTK_CORNERS:
            cand = base + off
            inr = ((cand >= 0) & (cand < gshape)).all(axis=1)
            k = np.flatnonzero(inr)
            cc = _lin(cand[k] // s, shape)
            tgt = np.where(super_id[cc] >= 0, super_id[cc], -1)
            js = _lookup(skey, _lin(cand[k], gshape))
            tgt = np.where(js >= 0, js, tgt)
            ok = tgt >= 0
            k = k[ok]
            P1 = origin + delta * (cand[k] + 0.5)
            edges_test.append((offset + vid[k], tgt[ok], Q[k], P1))
        me = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
        me = me[valid[me[:, 0]] & valid[me[:, 1]]]
        a, b = offset + me[:, 0], offset + me[:, 1]
        edges_test.append((a, b, graph.node_pos[a], graph.node_pos[b]))
    return edges_test


def _segment_tests(
    surfaces: _Surfaces, edges_free: list[np.ndarray], edges_test: list[tuple]
) -> tuple[np.ndarray, int, int]:
    """Ray-test the segments of ``edges_test`` against all surfaces.

    Returns the graph's edges (E,2), the free ones and then the tested ones that cross no surface, the number of
    segments tested and the number crossing.
    """
    tester = _SegmentTester(list(surfaces.meshes.values()))
    ti = np.concatenate([t[0] for t in edges_test])
    tj = np.concatenate([t[1] for t in edges_test])
    crossing = tester.crosses(np.concatenate([t[2] for t in edges_test]), np.concatenate([t[3] for t in edges_test]))
    E = np.concatenate(edges_free + [np.stack([ti[~crossing], tj[~crossing]], 1)], axis=0)
    return E, len(ti), int(crossing.sum())


def _anchored_pieces(
    surfaces: _Surfaces, grid: _Grid, graph: _Graph, E: np.ndarray, unanchored_mode: str, face_path: str, bar
) -> _Pieces:
    """The pieces (components of the graph ``E`` restricted to each cell), one hex each, held by the bones.

    With bones, a virtual copy cut off from every bone is merged into an anchored copy of its cell (repeatedly);
    pieces of tissue (hexes connected through shared faces) that no bone holds even then (:func:`_held`) are
    dropped (``unanchored_mode`` ``drop``) or kept, with a warning. Raises InputError (naming ``face_path``, after
    closing the progress ``bar``) when there is no tissue.
    """
    n_graph = len(graph.node_cell)
    intra = graph.node_cell[E[:, 0]] == graph.node_cell[E[:, 1]]
    G = sp.coo_matrix((np.ones(int(intra.sum())), (E[intra, 0], E[intra, 1])), shape=(n_graph, n_graph))
    _, comp = connected_components(G, directed=False)
    bones = surfaces.bones
    vp_valid, vp_offset = graph.vp_valid, graph.vp_offset
    n_merged, unanchored = 0, (0, 0)
    while True:
        piece, hex_cell, hexmesh = _pieces_and_nodes(
            comp, graph.node_ok, graph.node_cell, grid.cell_ijk, E, intra, grid.origin, grid.h
        )
        if hexmesh is None or graph.n_tissue == 0:
            bar.close()
            raise InputError(face_path, "no soft tissue found inside the face surface (and outside the bones)")
        if not bones:
            break
        # a virtual copy cut off from every bone (a sliver of tissue split off by the surface, linked to no
        # neighbour) makes the quasi-static problem singular: merge it into an anchored copy of its cell
        # (pieces by shared faces: one hanging from the rest by an edge or a node turns freely about it, and its
        # Hessian's zero modes stall the adjoint's conjugate gradients)
        idx = {n: np.flatnonzero(vp_valid[n]) for n in bones}
        anchored_hexes = np.concatenate([piece[vp_offset[n] + idx[n]] for n in bones])
        points = np.concatenate([surfaces.meshes[n][0][idx[n]] for n in bones])
        n_lc, lc = hexmesh.components(through="face")
        ok = anchored_hexes >= 0
        anchored = _held(lc[anchored_hexes[ok]], points[ok], n_lc, 0.1 * grid.h)
        if anchored.all():
            break
        relabel, merged_now = _merge_cut_off_copies(comp, piece, hex_cell, anchored[lc])
        if merged_now == 0:
            free = np.flatnonzero(~anchored)
            sizes = np.bincount(lc, minlength=n_lc)[free]
            unanchored = (len(free), int(sizes.sum()))
            if unanchored_mode == "drop":
                # drop them: their hexes leave the lattice (their surface vertices are clamped to the nearest
                # kept hex below), so no piece is left without a bone to hold it
                hexmesh, piece, hex_cell = _drop_hexes(hexmesh, piece, hex_cell, anchored[lc])
                vp_valid = {nb: v & (piece[vp_offset[nb] + np.arange(len(v))] >= 0) for nb, v in vp_valid.items()}
                log.warning("%s: dropped %d of %d pieces of tissue (%d hexes; largest %d) that no bone (%s) holds at "
                            "spacing_mm %g; the surface vertices in them are clamped to the nearest kept hex",
                            face_path, len(free), n_lc, unanchored[1], int(sizes.max()), ", ".join(bones),
                            grid.h)  # fmt: skip
                break
            log.warning("%s: %d of %d pieces of tissue (%d hexes; largest %d) are held by no bone (%s) at "
                        "spacing_mm %g: a simulation must hold them by fixed nodes (simulate --fixed), or they make it "
                        "singular; check that the bones lie inside the face, or use a smaller spacing_mm", face_path,
                        len(free), n_lc, unanchored[1], int(sizes.max()), ", ".join(bones), grid.h)  # fmt: skip
            break
        comp = relabel[comp]
        n_merged += merged_now
    return _Pieces(hexmesh, piece, hex_cell, vp_valid, n_merged, unanchored)


def _held(label: np.ndarray, points: np.ndarray, n: int, spread: float) -> np.ndarray:
    """(n,) bool: the piece holds bone points ``points`` (m,3) [mm] (``label`` (m,) their pieces) that fix it
    rigidly: their second principal spread (the root of the second eigenvalue of their covariance) is at least
    ``spread``. Held by one point, or by points on a line, a piece turns freely about it (the bones' springs hold
    points, the shape-targeting energy is blind to rotations)."""
    count = np.bincount(label, minlength=n)
    mean = np.zeros((n, 3))
    np.add.at(mean, label, points)
    mean /= np.maximum(count, 1)[:, None]
    d = points - mean[label]
    cov = np.zeros((n, 3, 3))
    np.add.at(cov, label, d[:, :, None] * d[:, None, :])
    cov /= np.maximum(count, 1)[:, None, None]
    second = np.linalg.eigvalsh(cov)[:, 1]
    return (count >= 3) & (second >= spread**2)


def _merge_cut_off_copies(
    comp: np.ndarray, piece: np.ndarray, hex_cell: np.ndarray, anchored: np.ndarray
) -> tuple[np.ndarray, int]:
    """Relabel each hex that is not ``anchored`` (H,) bool onto the first anchored hex of its cell, if any.

    Returns the relabelling of the graph components ``comp`` and the number of hexes merged.
    """
    comp_of_piece = np.full(len(hex_cell), -1, np.int64)
    comp_of_piece[piece[piece >= 0]] = comp[piece >= 0]
    relabel = np.arange(comp.max() + 1)
    ok_hex = np.flatnonzero(anchored)
    first_ok = {}
    for q in ok_hex[::-1]:
        first_ok[hex_cell[q]] = q
    merged_now = 0
    for p in np.flatnonzero(~anchored):
        q = first_ok.get(hex_cell[p])
        if q is not None:
            relabel[comp_of_piece[p]] = comp_of_piece[q]
            merged_now += 1
    return relabel, merged_now


def _drop_hexes(
    hexmesh: HexMesh, piece: np.ndarray, hex_cell: np.ndarray, keep: np.ndarray
) -> tuple[HexMesh, np.ndarray, np.ndarray]:
    """The lattice with only the hexes ``keep`` (H,) bool and the nodes they use; ``piece`` and ``hex_cell`` to match.

    Returns the HexMesh, ``piece`` (-1 for the graph nodes of dropped hexes) and ``hex_cell``, renumbered.
    """
    old_to_new = np.full(hexmesh.n_hexes, -1, np.int64)
    old_to_new[keep] = np.arange(int(keep.sum()))
    used = np.unique(hexmesh.hexes[keep])
    node_map = np.full(hexmesh.n_nodes, -1, np.int64)
    node_map[used] = np.arange(len(used))
    kept = HexMesh(nodes=hexmesh.nodes[used], hexes=node_map[hexmesh.hexes[keep]],
                   spacing=hexmesh.spacing, origin=hexmesh.origin, ijk=hexmesh.ijk[keep])  # fmt: skip
    piece = np.where(piece >= 0, old_to_new[np.maximum(piece, 0)], -1)
    return kept, piece, hex_cell[keep]


def _embed(surfaces: _Surfaces, grid: _Grid, graph: _Graph, pieces: _Pieces) -> tuple[Embedding, dict[str, dict]]:
    """Embed every surface vertex in the hex holding its piece; a vertex not attached goes to the hex of the
    nearest graph node that has one, with clamped local coordinates.

    Returns the Embedding and per surface the report's n_vertices, n_attached, n_clamped, max_clamp_mm.
    """
    origin, h = grid.origin, grid.h
    piece, hex_ijk = pieces.piece, pieces.hexmesh.ijk
    tree = None
    emb_s, report_s = {}, {}
    for n, (V, _) in surfaces.meshes.items():
        valid = pieces.attached[n]
        hx = np.full(len(V), -1, np.int64)
        hx[valid] = piece[graph.vp_offset[n] + np.flatnonzero(valid)]
        if (~valid).any():
            if tree is None:
                from scipy.spatial import cKDTree

                usable = np.flatnonzero(piece >= 0)
                tree = (cKDTree(graph.node_pos[usable]), usable)
            _, nearest = tree[0].query(V[~valid])
            hx[~valid] = piece[tree[1][nearest]]
        u = np.clip((V - origin) / h - hex_ijk[hx], 0.0, 1.0)
        emb = origin + h * (hex_ijk[hx] + u)
        clamp = np.linalg.norm(emb - V, axis=1)
        clamp[valid] = 0.0
        emb_s[n] = SurfaceEmbedding(hex=hx, weights=trilinear_weights(u), attached=valid.copy(), clamp_mm=clamp)
        report_s[n] = {
            "n_vertices": int(len(V)),
            "n_attached": int(valid.sum()),
            "n_clamped": int((~valid).sum()),
            "max_clamp_mm": float(clamp.max()) if len(clamp) else 0.0,
        }
    embedding = Embedding(surfaces=emb_s, faces={n: F.copy() for n, (_, F) in surfaces.meshes.items()})
    return embedding, report_s


def _report(
    grid: _Grid,
    samples: _Samples,
    pieces: _Pieces,
    surface_reports: dict[str, dict],
    n_tested: int,
    n_crossing: int,
    t_start: float,
) -> VoxelizeReport:
    """The stage's report (``seconds`` counted from ``t_start``), also logged."""
    hexmesh, n_merged = pieces.hexmesh, pieces.n_merged
    H, n_nodes = hexmesh.n_hexes, hexmesh.n_nodes
    n_comp, _ = hexmesh.components()
    n_cells = len(np.unique(pieces.hex_cell))
    report = VoxelizeReport(
        n_cells=n_cells,
        n_hexes=H,
        n_virtual_copies=H - n_cells,
        n_nodes=int(n_nodes),
        n_components=int(n_comp),
        spacing_mm=grid.h,
        origin_mm=grid.origin.tolist(),
        shape=grid.shape.tolist(),
        seconds=round(time.perf_counter() - t_start, 3),
        surfaces=surface_reports,
        n_merged_pieces=int(n_merged),
        n_unanchored_pieces=pieces.unanchored[0],
        n_unanchored_hexes=pieces.unanchored[1],
    )
    if n_merged:
        log.info("%d virtual cop%s cut off from every bone merged into an anchored copy of the same cell",
                 n_merged, "y" if n_merged == 1 else "ies")  # fmt: skip
    log.info(
        "voxelized at h = %g mm: %d cells, %d hexes (%d virtual copies), %d nodes, %d component(s); "
        "%d sampled cells, %d tissue samples, %d segments tested, %d crossing; %.1f s",
        grid.h,
        n_cells,
        H,
        H - n_cells,
        n_nodes,
        n_comp,
        samples.n_cells,
        len(samples.key),
        n_tested,
        n_crossing,
        report.seconds,
    )
    for n, r in surface_reports.items():
        log.info(
            "%s: %d vertices, %d attached, %d clamped to the nearest hex (max %.3f mm)",
            n,
            r["n_vertices"],
            r["n_attached"],
            r["n_clamped"],
            r["max_clamp_mm"],
        )
    return report


def _pieces_and_nodes(comp, node_ok, node_cell, cell_ijk, E, intra, origin, h):
    """Hexes from the pieces of the sample graph (components ``comp`` restricted to cells) and their shared nodes.

    Returns piece (n_graph,) hex index per graph node (-1 unused), hex_cell (H,) and the HexMesh.
    """
    live = np.flatnonzero(node_ok)
    # number pieces by (cell, first member) so virtual copies of a cell are adjacent
    pieces, first = np.unique(comp[live], return_index=True)
    pcell = node_cell[live[first]]
    porder = np.lexsort((first, pcell))
    piece_of_comp = np.full(comp.max() + 1, -1, np.int64)
    piece_of_comp[pieces[porder]] = np.arange(len(pieces))
    piece = piece_of_comp[comp]  # (n_graph,) hex index, -1 for unused vertex points
    hex_cell = pcell[porder]
    H = len(hex_cell)
    if H == 0:
        return piece, hex_cell, None
    hex_ijk = cell_ijk[hex_cell]

    # pieces linked by an inter-cell edge share the nodes at the lattice vertices their cells share
    inter = ~intra & (piece[E[:, 0]] >= 0) & (piece[E[:, 1]] >= 0)
    pa, pb = piece[E[inter, 0]], piece[E[inter, 1]]
    d = hex_ijk[pb] - hex_ijk[pa]
    near = (np.abs(d) <= 1).all(axis=1)
    pair = np.unique(np.stack([pa[near], pb[near]], 1), axis=0)
    d = hex_ijk[pair[:, 1]] - hex_ijk[pair[:, 0]]
    dcode = (d[:, 0] + 1) + 3 * (d[:, 1] + 1) + 9 * (d[:, 2] + 1)
    rows, cols = [], []
    for off, (ka, kb) in _SHARED.items():
        code = (off[0] + 1) + 3 * (off[1] + 1) + 9 * (off[2] + 1)
        sel = pair[dcode == code]
        if len(sel):
            rows.append((8 * sel[:, :1] + ka[None, :]).ravel())
            cols.append((8 * sel[:, 1:] + kb[None, :]).ravel())
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    Gi = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(8 * H, 8 * H))
    n_nodes, item_node = connected_components(Gi, directed=False)
    hexes = item_node.reshape(H, 8).astype(np.int64)
    nodes = np.zeros((n_nodes, 3))
    nodes[hexes.ravel()] = (origin + h * (hex_ijk[:, None, :] + VTK_CORNERS[None, :, :])).reshape(-1, 3)
    hexmesh = HexMesh(nodes=nodes, hexes=hexes, spacing=h, origin=origin.copy(), ijk=hex_ijk)
    return piece, hex_cell, hexmesh


def write_vtu(path, hexmesh: HexMesh, cell_data: dict | None = None) -> None:
    """Write the lattice as a VTK unstructured grid of VTK_HEXAHEDRON cells, atomically.

    cell_data : name -> (H,) or (H,k) array, added as cell arrays. Always written: ``ijk`` (H,3) and
    ``copy`` (H,), the index of each hex among the virtual copies of its cell (0 for the first).
    """
    import pyvista as pv

    H = hexmesh.n_hexes
    grid = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: hexmesh.hexes}, hexmesh.nodes)
    ijk = hexmesh.ijk
    grid.cell_data["ijk"] = ijk
    if H:
        key = _lin(ijk - ijk.min(axis=0), ijk.max(axis=0) - ijk.min(axis=0) + 1)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        start = np.r_[0, np.flatnonzero(np.diff(ks)) + 1]
        rank = np.arange(H) - np.repeat(start, np.diff(np.r_[start, H]))
        copy = np.empty(H, np.int64)
        copy[order] = rank
    else:
        copy = np.zeros(0, np.int64)
    grid.cell_data["copy"] = copy
    for k, v in (cell_data or {}).items():
        v = np.asarray(v)
        if len(v) != H:
            raise ValueError(f"cell_data[{k!r}] has {len(v)} rows, expected one per hex ({H})")
        grid.cell_data[k] = v
    with atomic_path(path, suffix=".vtu") as tmp:
        grid.save(str(tmp))

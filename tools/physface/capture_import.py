"""Captures from a user's own meshes: the mandible tracked from vertices that move with it, the jaw hinge from its
motion, the lip mask from the mouth's boundary loop, bones warped onto a new head and kept inside it, and the
checks a capture must pass before any stage reads it (data_layout.md, "The capture format").

Everything here is in millimetres; the callers convert units when they read the files.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .io import InputError, check_same_scale, non_manifold_edges, rms_spread

log = logging.getLogger("physface.capture_import")

UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
"""Millimetres per unit of a capture folder's meshes."""

HEAD_SIZE_MM = (80.0, 600.0)
"""Plausible extent [mm] (largest side of the bounding box) of a face or head: outside it the units are wrong."""


# ------------------------------------------------------------------------------------------- rigid motion


def kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The rigid transform (4,4) that best maps points P (n,3) onto Q (n,3) in the least-squares sense."""
    mp, mq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - mp).T @ (Q - mq))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, mq - R @ mp
    return T


def track_rigid(rest: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame the rigid transform from ``rest`` (n,3) to ``frames[t]`` (T,n,3): (T,4,4) and the mean residual
    distance [mm] (T,) of the tracked points."""
    T = np.stack([kabsch(rest, f) for f in frames])
    moved = np.einsum("tij,nj->tni", T[:, :3, :3], rest) + T[:, None, :3, 3]
    return T, np.linalg.norm(moved - frames, axis=-1).mean(-1)


def screw_axis(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(point on the axis closest to the origin, unit axis, angle [rad]) of a rigid transform (4,4) with a rotation."""
    R, t = T[:3, :3], T[:3, 3]
    rv = _rotvec(T)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-6:
        raise ValueError("the transform does not rotate: no hinge axis")
    axis = rv / angle
    p = np.linalg.lstsq(np.eye(3) - R, t - (t @ axis) * axis, rcond=None)[0]
    return p - (p @ axis) * axis, axis, angle


def jaw_frame(origin: np.ndarray, axis: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """(4,4) jaw frame -> world: x the hinge axis, z ``forward`` made orthogonal to it, origin on the hinge."""
    ex = axis / np.linalg.norm(axis)
    ez = forward - (forward @ ex) * ex
    ez /= np.linalg.norm(ez)
    M = np.eye(4)
    M[:3, :3] = np.stack([ex, np.cross(ez, ex), ez], axis=1)
    M[:3, 3] = origin
    return M


def hinge_from_expressions(names: list[str], mandible: np.ndarray, condyles=None) -> dict:
    """The jaw hinge from the expressions' mandible transforms (K,4,4): the screw axis of the one that rotates the
    mandible most (the jaw opening), oriented so the opening rotates about +x with the chin going down, its point
    the closest to the condyles' midpoint when they are given. Returns origin, axis, the expression and angle."""
    angles = [np.linalg.norm(_rotvec(T)) for T in mandible]
    k = int(np.argmax(angles))
    if angles[k] < np.radians(2.0):
        raise ValueError("no expression rotates the mandible by 2 degrees or more: the hinge cannot be found from "
                         "the expressions (give jaw_origin and jaw_axis)")  # fmt: skip
    p, axis, angle = screw_axis(mandible[k])
    ref = p if condyles is None else np.asarray(condyles, np.float64).mean(0)
    origin = p + ((ref - p) @ axis) * axis
    # the rotation vector's axis makes the opening a positive rotation about +x, as the jaw frame wants
    return {"origin": origin, "axis": axis, "expression": names[k], "angle_deg": float(np.degrees(angle))}


def _rotvec(T):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(T[:3, :3]).as_rotvec()


# ------------------------------------------------------------------------------------------- lips


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """Every boundary loop of the triangles F (m,3), as vertex index arrays."""
    import igl

    return [np.asarray(loop, np.int64) for loop in igl.boundary_loop_all(np.ascontiguousarray(F, np.int64))]


def cap_holes(V: np.ndarray, F: np.ndarray, loops: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The surface (V,F) with each boundary loop closed by a fan about its centroid (a vertex appended per loop),
    oriented as the triangles beside it."""
    V, F = [np.asarray(V, np.float64)], [np.asarray(F, np.int64)]
    edges = {(int(a), int(b)) for a, b in np.concatenate([F[0][:, [0, 1]], F[0][:, [1, 2]], F[0][:, [2, 0]]])}
    n = len(V[0])
    for loop in loops:
        a, b = loop, np.roll(loop, -1)
        if (int(a[0]), int(b[0])) in edges:  # the loop runs along its triangles' edges: the cap runs against them
            a, b = b, a
        V.append(V[0][loop].mean(0, keepdims=True))
        F.append(np.stack([a, b, np.full(len(loop), n)], axis=1))
        n += 1
    return np.concatenate(V), np.concatenate(F)


def mouth_loop(V: np.ndarray, F: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """The boundary loop of the mouth: of the face's loops, the one whose vertices move most (mean of ``motion``
    (V,), e.g. the displacement under the jaw opening) relative to the face's mean motion."""
    loops = boundary_loops(F)
    if not loops:
        raise ValueError("the face has no boundary loop (a closed mouth): give the lip mask")
    score = [float(motion[lp].mean()) for lp in loops]
    k = int(np.argmax(score))
    if score[k] < 2.0 * float(motion.mean()):
        raise ValueError("no boundary loop of the face moves with the jaw (a closed mouth?): give the lip mask")
    return loops[k]


def lip_mask_from_loop(V: np.ndarray, F: np.ndarray, loop: np.ndarray, band_mm: float,
                       candidates: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """(V,) bool: the vertices within ``band_mm`` (rest positions, through the surface's own edges) of the mouth
    loop, among ``candidates`` (V,) bool when given."""
    d = surface_distance(V, F, loop, band_mm)
    mask = np.isfinite(d)
    return mask & candidates if candidates is not None else mask


def surface_distance(V: np.ndarray, F: np.ndarray, sources: np.ndarray, limit: float = np.inf) -> np.ndarray:
    """(V,) distance [mm] along the surface's edges from the nearest of the vertices ``sources``; inf beyond
    ``limit``."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()
    return dijkstra(G, directed=False, indices=np.unique(sources), min_only=True, limit=limit)


def split_lips(V: np.ndarray, F: np.ndarray, loop: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(upper, lower) (V,) bool: the lip mask's vertices split by the mouth loop's two halves between its corners
    (its vertices of least and greatest x), each vertex to the half nearer along the surface; the half of greater
    mean y is the upper lip."""
    loop = np.asarray(loop)
    a, b = sorted((int(np.argmin(V[loop, 0])), int(np.argmax(V[loop, 0]))))
    halves = [loop[a : b + 1], np.concatenate([loop[b:], loop[: a + 1]])]
    if V[halves[0], 1].mean() < V[halves[1], 1].mean():
        halves = halves[::-1]
    d_up, d_low = (surface_distance(V, F, h) for h in halves)
    upper = mask & (d_up <= d_low)
    return upper, mask & ~upper


def lip_mask_intersects(V: np.ndarray, F: np.ndarray, mask: np.ndarray) -> bool:
    """Whether the triangles with every corner in ``mask`` intersect each other at rest (ipctk)."""
    from .contact import surface_intersections

    tri = F[mask[F].all(axis=1)]
    return len(tri) > 0 and bool(surface_intersections(V[None], tri)["intersecting"][0])


def safe_lip_mask(V, F, loop, band_mm: float, candidates=None, min_band_mm: float = 1.0) -> tuple[np.ndarray, float]:
    """The widest lip mask of band at most ``band_mm`` whose surface does not intersect itself at rest (the band
    is shrunk by 20% at a time); (mask, band used). InputError-free: raises ValueError when none is found."""
    band = float(band_mm)
    while band >= min_band_mm:
        mask = lip_mask_from_loop(V, F, loop, band, candidates)
        if not lip_mask_intersects(V, F, mask):
            return mask, band
        log.warning("the lip mask of band %.1f mm intersects itself at rest; trying %.1f mm", band, 0.8 * band)
        band *= 0.8
    raise ValueError(f"every lip mask from {band_mm} mm down to {min_band_mm} mm intersects itself at rest")


# ------------------------------------------------------------------------------------------- bones


def winding_inside(V: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Generalized winding numbers of Q (n,3) w.r.t. (V,F), oriented so the enclosed side is positive (as the
    voxelizer decides inside: its orientation by signed volume and its winding numbers)."""
    from .voxelize import _orientation, _winding

    V, F = np.ascontiguousarray(V, np.float64), np.ascontiguousarray(F)
    return _winding(V, F, _orientation(V, F), np.asarray(Q, np.float64))


def skin_depth(V: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth (n,), closest skin point (n,3)): distance of Q to the surface (V,F), negative outside it."""
    import igl

    d, _, C = igl.point_mesh_squared_distance(np.ascontiguousarray(Q), np.ascontiguousarray(V),
                                              np.ascontiguousarray(F))[:3]  # fmt: skip
    inside = winding_inside(V, F, Q) > 0.5
    return np.where(inside, 1.0, -1.0) * np.sqrt(d), C


def smooth_warp(src: np.ndarray, dst: np.ndarray, smoothing: float = 1.0, n_centers: int = 2000, seed: int = 0):
    """A smooth space warp x -> x + u(x) with u interpolating dst - src (n,3) at (a subsample of) src:
    thin-plate-spline RBF with an affine part (scipy.interpolate.RBFInterpolator); returns the callable."""
    from scipy.interpolate import RBFInterpolator

    idx = np.arange(len(src))
    if len(idx) > n_centers:
        idx = np.sort(np.random.default_rng(seed).choice(idx, n_centers, replace=False))
    rbf = RBFInterpolator(src[idx], dst[idx] - src[idx], kernel="thin_plate_spline", smoothing=smoothing, degree=1)
    return lambda X: X + rbf(X)


def push_inside(bones: list[np.ndarray], V: np.ndarray, F: np.ndarray, margin_mm: float, iters: int = 20,
                sigma_mm: float = 15.0, tol_mm: float = 0.05) -> tuple[list[np.ndarray], dict]:  # fmt: skip
    """Move bone vertices (a list of (n_i,3)) smoothly until every one lies at least ``margin_mm`` under the skin
    (V,F): each round, the vertices shallower than the margin get the displacement that brings them to it along
    the skin's inward direction, spread over their neighbours within ``sigma_mm`` by a Gaussian partition of unity
    (so the bone bends, it does not tear), until no vertex is more than ``tol_mm`` short. Returns the bones and
    a report (rounds, vertices moved, largest move, depth statistics before and after)."""
    from scipy.spatial import cKDTree

    P = np.concatenate(bones)
    sizes = np.cumsum([0] + [len(b) for b in bones])
    depth0, _ = skin_depth(V, F, P)
    moved = np.zeros(len(P), bool)
    rounds = 0
    for rounds in range(1, iters + 1):
        depth, C = skin_depth(V, F, P)
        short = depth < margin_mm - tol_mm
        if not short.any():
            rounds -= 1
            break
        # inward direction: from the closest skin point to the vertex inside, to the vertex's opposite outside
        n = P - C
        n *= np.where(depth >= 0, 1.0, -1.0)[:, None] / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
        u = np.zeros_like(P)
        u[short] = (margin_mm - depth[short])[:, None] * n[short]
        # Gaussian-weighted wanted moves of the short vertices within 3 sigma (a sparse kernel matrix)
        K = cKDTree(P).sparse_distance_matrix(cKDTree(P[short]), 3.0 * sigma_mm, output_type="coo_matrix")
        K.data = np.exp(-(K.data**2) / (2 * sigma_mm**2))
        K = K.tocsr()
        du = (K @ u[short]) / np.maximum(np.asarray(K.sum(axis=1)), 1.0)
        du[short] = np.where(np.linalg.norm(du[short], axis=1, keepdims=True) < np.linalg.norm(u[short], axis=1,
                             keepdims=True), u[short], du[short])  # fmt: skip
        P = P + du
        moved |= np.linalg.norm(du, axis=1) > 1e-9
    depth1, _ = skin_depth(V, F, P)
    out = [P[sizes[i] : sizes[i + 1]] for i in range(len(bones))]
    P0 = np.concatenate(bones)
    rep = {"rounds": rounds, "n_moved": int(moved.sum()), "max_move_mm": float(np.linalg.norm(P - P0, axis=1).max()),
           "outside_before": int((depth0 < 0).sum()), "outside_after": int((depth1 < 0).sum()),
           "shallower_than_margin_after": int((depth1 < margin_mm - tol_mm).sum()),
           "min_depth_mm": float(depth1.min()), "margin_mm": float(margin_mm)}  # fmt: skip
    return out, rep


def tissue_thickness(V: np.ndarray, F: np.ndarray, bone: np.ndarray, region: np.ndarray | None = None) -> np.ndarray:
    """Per skin vertex (of ``region`` (V,) bool when given) the distance to the nearest bone vertex [mm]."""
    from scipy.spatial import cKDTree

    Q = V if region is None else V[region]
    return cKDTree(bone).query(Q)[0]


# ------------------------------------------------------------------------------------------- checks


def check_units(path, V: np.ndarray, what: str = "the neutral face") -> None:
    """InputError unless the mesh's extent is a head's in millimetres (80-600 mm)."""
    ext = float((V.max(0) - V.min(0)).max())
    lo, hi = HEAD_SIZE_MM
    if not lo <= ext <= hi:
        guess = "cm" if lo <= ext * 10 <= hi else "m" if lo <= ext * 1000 <= hi else "mm"
        raise InputError(path, f"{what} spans {ext:.4g} mm after the declared units; a head spans {lo:g}-{hi:g} mm "
                               f"(are the units {guess}?)")  # fmt: skip


def check_topology(path, F: np.ndarray, F_ref: np.ndarray, n_vertices: int, n_ref: int, ref_path) -> None:
    """InputError unless a mesh has the reference's vertex count and triangles."""
    if n_vertices != n_ref:
        raise InputError(path, f"has {n_vertices} vertices, {ref_path} has {n_ref}: every mesh of a capture "
                               "shares the neutral's topology")  # fmt: skip
    if F is not None and (F.shape != F_ref.shape or not np.array_equal(F, F_ref)):
        raise InputError(path, f"its triangles differ from those of {ref_path}: every mesh of a capture shares the "
                               "neutral's topology")  # fmt: skip


def check_faces(path, V: np.ndarray, F: np.ndarray) -> dict:
    """InputError for degenerate (zero-area) triangles; the count of non-manifold edges (a warning) otherwise."""
    a = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    scale = float(np.median(a)) if len(a) else 0.0
    bad = int((a <= 1e-10 * max(scale, 1e-30)).sum())
    if bad:
        raise InputError(path, f"{bad} degenerate (zero-area) triangles")
    return {"non_manifold_edges": non_manifold_edges(F)}


BONE_TO_FACE = (0.08, 1.5)
"""Plausible ratio of a bone's spread (RMS from its centre) to the face's: beyond it the units differ."""


def check_bone_scale(path, bone: np.ndarray, face_path, face: np.ndarray, what: str) -> None:
    """InputError when a bone's size against the face's (:func:`physface.io.rms_spread`) says the two are in
    different units."""
    r = rms_spread(bone) / max(rms_spread(face), 1e-12)
    lo, hi = BONE_TO_FACE
    if not lo <= r <= hi:
        raise InputError(path, f"the {what} is {r:.3g}x the size of the face in {face_path} (RMS from the centre; "
                               f"{lo:g}-{hi:g}x expected): mixed units (mm, cm, m)?")  # fmt: skip


def check_bone_inside(path, bone: np.ndarray, head_V: np.ndarray, head_F: np.ndarray, min_fraction: float = 0.5,
                      what: str = "bone") -> float:  # fmt: skip
    """InputError when fewer than ``min_fraction`` of the bone's vertices lie inside the head; the fraction."""
    frac = float((winding_inside(head_V, head_F, bone) > 0.5).mean())
    if frac < min_fraction:
        raise InputError(path, f"only {100 * frac:.0f}% of the {what}'s vertices lie inside the head (at least "
                               f"{100 * min_fraction:.0f}% expected): wrong units, a wrong alignment or another "
                               "identity's bone?")  # fmt: skip
    return frac


# ------------------------------------------------------------------------------------------- the capture


@dataclass
class Capture:
    """One identity's capture in memory (mm), ready to write in the capture format."""

    face: tuple  # (V (V,3), F (F,3))
    skull: tuple
    mandible: tuple
    template: dict  # face_vertices, skull_vertices, mandible_vertices, jaw_origin, jaw_axis
    expression_names: list[str]
    expressions_face: np.ndarray  # (K,V,3)
    expressions_mandible: np.ndarray  # (K,4,4)
    lip_mask: np.ndarray  # (V,) bool
    jaw_frame: np.ndarray  # (4,4)
    fps: float
    splits: dict  # "train"/"test" -> (face (T,V,3), mandible (T,4,4), sequence (T,))
    report: dict = field(default_factory=dict)

    def check(self, where) -> None:
        """The capture format's invariants (data_layout.md), as InputError naming ``where``; the rest face's
        self-intersections (which contact leaves out) are counted into the report."""
        from .contact import rest_intersecting

        V, F = self.face
        bad = rest_intersecting(V, F)
        self.report["rest_intersecting_triangles"] = int(bad.sum())
        if bad.any():
            log.warning("%s: %d of %d triangles of the neutral face intersect it at rest (e.g. near %s mm); contact "
                        "and the intersection counts leave them out", where, int(bad.sum()), len(F),
                        np.round(V[F[bad][0]].mean(0), 1).tolist())  # fmt: skip
        K = len(self.expression_names)
        if len(set(self.expression_names)) != K or K == 0:
            raise InputError(where, f"expression names must be unique and non-empty, got {self.expression_names}")
        if self.expressions_face.shape != (K, len(V), 3) or self.expressions_mandible.shape != (K, 4, 4):
            raise InputError(where, f"expressions must be ({K},{len(V)},3) and ({K},4,4), got "
                                    f"{self.expressions_face.shape} and {self.expressions_mandible.shape}")  # fmt: skip
        if self.lip_mask.shape != (len(V),) or not self.lip_mask.any():
            raise InputError(where, "the lip mask is empty")
        for split, (face, mand, seq) in self.splits.items():
            if len(face) == 0 or face.shape[1:] != (len(V), 3) or mand.shape != (len(face), 4, 4):
                raise InputError(where, f"{split}: expected frames (T,{len(V)},3) with (T,4,4) mandible transforms, "
                                        f"got {face.shape} and {mand.shape}")  # fmt: skip
            if not (np.isfinite(face).all() and np.isfinite(mand).all()):
                raise InputError(where, f"{split}: NaN or infinite values")
            det = np.linalg.det(mand[:, :3, :3])
            if np.abs(det - 1).max() > 1e-6:
                raise InputError(where, f"{split}: mandible transforms are not rigid (det {det.min():.4g})")
            if seq.shape != (len(face),):
                raise InputError(where, f"{split}: sequence must be ({len(face)},), got {seq.shape}")

    def files(self) -> dict[str, dict]:
        """The capture format's files (name -> arrays)."""
        V, F = self.face
        out = {"face.npz": {"vertices": V, "faces": F},
               "skull.npz": {"vertices": self.skull[0], "faces": self.skull[1]},
               "mandible.npz": {"vertices": self.mandible[0], "faces": self.mandible[1]},
               "template.npz": dict(self.template),
               "meta.npz": {"lip_mask": self.lip_mask, "jaw_origin": self.jaw_frame[:3, 3].copy(),
                            "jaw_axis": self.jaw_frame[:3, 0].copy(), "jaw_frame": self.jaw_frame,
                            "expression_names": np.array(self.expression_names, dtype="<U64"),
                            "fps": np.float64(self.fps)},
               "expressions.npz": {"face": self.expressions_face, "mandible": self.expressions_mandible}}  # fmt: skip
        for split, (face, mand, seq) in self.splits.items():
            out[f"{split}.npz"] = {"face": face, "mandible": mand, "sequence": np.asarray(seq, np.int64)}
        return out

    def write(self, folder) -> list[Path]:
        """Every file of the capture folder, renamed into place together (a failure leaves none)."""
        import json
        from contextlib import ExitStack

        from .io import atomic_path, save_npz
        from .synth.generate import _write_png, render_contact_sheet

        folder = Path(folder)
        written = []
        with ExitStack() as stack:
            for name, arrays in self.files().items():
                tmp = stack.enter_context(atomic_path(folder / name, suffix=".npz"))
                save_npz(tmp, arrays)
                written.append(folder / name)
            V, F = self.face
            sheet = render_contact_sheet(V, F, self.expressions_face, self.expression_names,
                                         title=self.report.get("identity", ""))  # fmt: skip
            tmp = stack.enter_context(atomic_path(folder / "contact_sheet.png", suffix=".png"))
            _write_png(tmp, sheet)
            written.append(folder / "contact_sheet.png")
            tmp = stack.enter_context(atomic_path(folder / "import_report.json", suffix=".json"))
            Path(tmp).write_text(json.dumps(self.report, indent=1, default=_jsonable))
            written.append(folder / "import_report.json")
        return written


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x))


# ------------------------------------------------------------------------------------------- a capture folder

FOLDER_KEYS = {"units", "neutral", "tissue_vertices", "expressions", "expression_names", "skull", "mandible",
               "mandible_track_vertices", "lip_mask", "lip_band_mm", "fps", "sequences", "template", "jaw_origin",
               "jaw_axis", "forward"}  # fmt: skip
"""The keys of a capture folder's capture.yaml (data_layout.md, "A capture folder")."""


def _indices(folder: Path, spec, n: int, key: str, where) -> np.ndarray:
    """Vertex indices from a [start, stop) pair, a list, or a text file of integers (relative to the folder)."""
    if isinstance(spec, str):
        p = folder / spec
        if not p.is_file():
            raise InputError(where, f"{key}: {p} not found")
        try:
            idx = np.loadtxt(p, dtype=np.int64, ndmin=1)
        except ValueError as exc:
            raise InputError(p, f"{key}: not a list of integers ({exc})") from exc
    elif isinstance(spec, (list, tuple)) and len(spec) == 2 and all(isinstance(x, int) for x in spec):
        idx = np.arange(int(spec[0]), int(spec[1]))
    else:
        idx = np.asarray(spec, np.int64).ravel()
    if len(idx) == 0 or idx.min() < 0 or idx.max() >= n:
        raise InputError(where, f"{key}: indices must lie in [0, {n}), got {len(idx)} in "
                                f"[{idx.min() if len(idx) else '-'}, {idx.max() if len(idx) else '-'}]")  # fmt: skip
    return idx


def _mesh(folder: Path, rel, scale: float, key: str, where):
    from .io import load_surface

    if not isinstance(rel, str):
        raise InputError(where, f"{key}: expected a mesh file name, got {rel!r}")
    p = folder / rel
    if not p.is_file():
        raise InputError(where, f"{key}: {p} not found")
    return p, *load_surface(p, scale=scale)


def _frames(folder: Path, rel, scale, V0, F0, neutral_path, E_delta, names, where):
    """A performance sequence: a folder of frame meshes (sorted by name), or blendweights (.npz key ``weights``
    (T,K) in the expressions' order, or a Live Link Face CSV) driving the linear rig. (T,V,3) mm, and what it was."""
    p = folder / rel
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in (".obj", ".ply", ".off", ".stl"))
        if not files:
            raise InputError(p, "holds no frame meshes (.obj, .ply, .off, .stl)")
        out = []
        from .io import load_surface

        for f in files:
            V, F = load_surface(f, scale=scale)
            check_topology(f, F, F0, len(V), len(V0), neutral_path)
            out.append(V)
        P = np.stack(out)
        check_same_scale(files[0], P[0], neutral_path, V0, "the frame")
        return P, "meshes"
    if not p.is_file():
        raise InputError(where, f"sequences: {p} not found")
    if p.suffix == ".npz":
        from .io import load_npz

        W = load_npz(p, required=("weights",))["weights"]
    elif p.name.endswith((".csv", ".csv.gz")):
        from .livelink import read_recording, to_rig

        W = to_rig(read_recording(p), names, p)[0]
    else:
        raise InputError(p, "a sequence is a folder of frame meshes, a .npz with weights or a Live Link CSV")
    W = np.asarray(W, np.float64)
    if W.ndim != 2 or W.shape[1] != len(names) or not np.isfinite(W).all():
        raise InputError(p, f"weights must be finite (T,{len(names)}) in the expressions' order, got {W.shape}")
    return V0[None] + np.einsum("tk,kvc->tvc", W, E_delta), "blendweights through the linear rig"


def read_capture_folder(folder, name: str = "", progress: bool = False) -> Capture:
    """A capture folder (its capture.yaml; data_layout.md) as a Capture: meshes checked (one topology, units,
    degenerate triangles, bones inside the head), the mandible tracked per expression and frame, the jaw hinge
    from the jaw opening, the lip mask from the mouth's boundary loop unless given."""
    import yaml

    folder = Path(folder)
    where = folder / "capture.yaml"
    if not where.is_file():
        raise InputError(where, "not found: a capture folder holds capture.yaml (data_layout.md)")
    try:
        spec = yaml.safe_load(where.read_text()) or {}
    except yaml.YAMLError as exc:
        raise InputError(where, f"not valid YAML ({exc})") from exc
    if not isinstance(spec, dict):
        raise InputError(where, "expected a mapping of keys")
    unknown = sorted(set(spec) - FOLDER_KEYS)
    if unknown:
        raise InputError(where, f"unknown keys {unknown}; known: {sorted(FOLDER_KEYS)}")
    for key in ("units", "neutral", "expressions", "skull", "mandible", "sequences", "fps"):
        if key not in spec:
            raise InputError(where, f"the key {key!r} is missing")
    if spec["units"] not in UNITS:
        raise InputError(where, f"units must be one of {sorted(UNITS)}, got {spec['units']!r}")
    scale = UNITS[spec["units"]]
    rep: dict = {"identity": name, "source": "capture", "folder": str(folder)}

    neutral_path, V_all, F_all = _mesh(folder, spec["neutral"], scale, "neutral", where)
    check_units(neutral_path, V_all)
    # expressions: a folder of <name>.<ext> or a mapping name -> file
    ex = spec["expressions"]
    if isinstance(ex, str):
        d = folder / ex
        if not d.is_dir():
            raise InputError(where, f"expressions: {d} is not a folder")
        files = {f.stem: f.name for f in sorted(d.iterdir()) if f.suffix.lower() in (".obj", ".ply", ".off", ".stl")}
        files = {k: f"{ex}/{v}" for k, v in files.items()}
    elif isinstance(ex, dict):
        files = {str(k): v for k, v in ex.items()}
    else:
        raise InputError(where, "expressions: a folder name or a mapping expression name -> mesh file")
    names = [str(n) for n in spec.get("expression_names") or files]
    missing = [n for n in names if n not in files]
    if missing or not names:
        raise InputError(where, f"expressions: no mesh for {missing or 'any expression'}")
    E_all = []
    for n in names:
        p, V, F = _mesh(folder, files[n], scale, f"expressions.{n}", where)
        check_topology(p, F, F_all, len(V), len(V_all), neutral_path)
        check_same_scale(p, V, neutral_path, V_all, "the expression")
        E_all.append(V)
    E_all = np.stack(E_all)

    tissue = _indices(folder, spec.get("tissue_vertices", [0, len(V_all)]), len(V_all), "tissue_vertices", where)
    if not np.array_equal(tissue, np.arange(tissue[0], tissue[-1] + 1)):
        raise InputError(where, "tissue_vertices must be one contiguous range")
    lo, hi = int(tissue[0]), int(tissue[-1]) + 1
    V0 = V_all[lo:hi]
    F0 = F_all[((F_all >= lo) & (F_all < hi)).all(axis=1)] - lo
    rep["face_checks"] = check_faces(neutral_path, V0, F0)

    bones = {}
    for key in ("skull", "mandible"):
        p, V, F = _mesh(folder, spec[key], scale, key, where)
        check_bone_scale(p, V, neutral_path, V0, key)
        check_faces(p, V, F)
        rep[f"{key}_inside_fraction"] = check_bone_inside(p, V, V0, F0, what=key)
        bones[key] = (V, F)

    # mandible transforms: tracked from vertices that move with it (lower teeth), else from the chin's skin
    if "mandible_track_vertices" in spec:
        track = _indices(folder, spec["mandible_track_vertices"], len(V_all), "mandible_track_vertices", where)
        what = f"{len(track)} named vertices (mandible_track_vertices)"
    else:
        from scipy.spatial import cKDTree

        dist = cKDTree(bones["mandible"][0]).query(V0)[0]
        track = lo + np.flatnonzero(dist < 6.0)
        if len(track) < 10:
            raise InputError(where, "no mandible_track_vertices given and fewer than 10 skin vertices lie within 6 mm "
                                    "of the mandible to track it from")  # fmt: skip
        what = f"{len(track)} chin vertices (skin within 6 mm of the mandible; skin slides: give the lower teeth " \
               "as mandible_track_vertices where the mesh has them)"  # fmt: skip
        log.warning("%s: the mandible is tracked from %s", where, what)
    mand_k, res_k = track_rigid(V_all[track], E_all[:, track])
    rep["expression_mandible"] = {"tracked_from": what, "residual_mm": dict(zip(names, res_k.round(4).tolist())),
                                  "residual_mm_max": float(res_k.max())}  # fmt: skip

    forward = np.asarray(spec.get("forward", [0.0, 0.0, 1.0]), np.float64)
    if "jaw_origin" in spec and "jaw_axis" in spec:
        origin, axis = np.asarray(spec["jaw_origin"], float) * scale, np.asarray(spec["jaw_axis"], float)
        axis = axis / np.linalg.norm(axis)
        rep["jaw_hinge"] = {"from": "capture.yaml"}
    else:
        try:
            h = hinge_from_expressions(names, mand_k)
        except ValueError as exc:
            raise InputError(where, str(exc)) from exc
        origin, axis = h["origin"], h["axis"]
        rep["jaw_hinge"] = {"from": f"the screw axis of {h['expression']} ({h['angle_deg']:.1f} deg)"}
    frame = jaw_frame(origin, axis, forward)

    if "lip_mask" in spec:
        lips = np.zeros(len(V0), bool)
        lips[_indices(folder, spec["lip_mask"], len(V_all), "lip_mask", where) - lo] = True
        rep["lip_mask"] = {"from": "capture.yaml", "n_vertices": int(lips.sum())}
    else:
        motion = np.linalg.norm(E_all[:, lo:hi] - V0[None], axis=-1).max(0)
        try:
            loop = mouth_loop(V0, F0, motion)
            lips, band = safe_lip_mask(V0, F0, loop, float(spec.get("lip_band_mm", 6.0)))
        except ValueError as exc:
            raise InputError(where, f"lip mask: {exc}") from exc
        rep["lip_mask"] = {"from": "the mouth's boundary loop", "band_mm": band, "n_vertices": int(lips.sum())}

    seqs = spec["sequences"]
    if not isinstance(seqs, dict) or not seqs.get("train") or not seqs.get("test"):
        raise InputError(where, "sequences: a mapping with non-empty train and test lists")
    from tqdm.auto import tqdm

    splits, n_seq = {}, 0
    bar = tqdm(total=len(seqs["train"]) + len(seqs["test"]), desc="sequences", unit="seq", disable=not progress)
    for split in ("train", "test"):
        faces, mands, seq = [], [], []
        for rel in seqs[split]:
            bar.update()
            P, kind = _frames(folder, rel, scale, V_all, F_all, neutral_path, E_all - V_all[None], names, where)
            T, res = track_rigid(V_all[track], P[:, track])
            faces.append(P[:, lo:hi])
            mands.append(T)
            seq.append(np.full(len(P), n_seq))
            rep.setdefault(f"{split}_sequences", []).append({"source": str(rel), "kind": kind, "frames": len(P),
                                                             "mandible_residual_mm_max": float(res.max())})  # fmt: skip
            n_seq += 1
        splits[split] = (np.concatenate(faces), np.concatenate(mands), np.concatenate(seq))
    bar.close()

    template = {"face_vertices": V0, "skull_vertices": bones["skull"][0],
                "mandible_vertices": bones["mandible"][0], "jaw_origin": origin, "jaw_axis": axis}  # fmt: skip
    if spec.get("template"):
        from .io import load_npz

        tp = folder / spec["template"]
        t = load_npz(tp, required=tuple(template))
        for k in ("face_vertices", "skull_vertices", "mandible_vertices"):
            if t[k].shape != template[k].shape:
                raise InputError(tp, f"{k} is {t[k].shape}, this capture's is {template[k].shape}: a template shares "
                                     "the capture's topologies")  # fmt: skip
        template = {k: t[k] for k in template}
        rep["template"] = str(tp)
    cap = Capture(face=(V0, F0), skull=bones["skull"], mandible=bones["mandible"], template=template,
                  expression_names=names, expressions_face=E_all[:, lo:hi], expressions_mandible=mand_k, lip_mask=lips,
                  jaw_frame=frame, fps=float(spec["fps"]), splits=splits, report=rep)  # fmt: skip
    cap.check(where)
    log.info("%s: %d expressions, %d train and %d test frames in %d sequences, hinge from %s, lip mask from %s",
             where, len(names), len(splits["train"][0]), len(splits["test"][0]), n_seq, rep["jaw_hinge"]["from"],
             rep["lip_mask"]["from"])  # fmt: skip
    return cap

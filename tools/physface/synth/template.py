"""The procedural canonical template of the synthetic data (method.md section 6): face, skull, mandible [mm].

Every surface is the zero level set of a signed-distance-like function (negative inside) built from smooth
unions (polynomial smooth minimum, Quilez) of ellipsoids and capsules, contoured with VTK (pyvista) on a
rectilinear grid that is fine in y only across the mouth slit (the slit is a thin slab, ``lip_gap_mm`` thick,
cut into the front of the face), then cleaned and decimated with pymeshlab (quadric edge collapse, topology
preserved) to about ``face_vertices`` face vertices.

Axes: x to the face's left, y up, z forward (out of the face); the mouth slit lies in the plane
``y = MOUTH_Y``; the jaw hinge is the x axis through the condyles at ``JAW_ORIGIN``.
The template is a deterministic function of its settings, cached per process.

Another head can be the template (:mod:`.ict_template`: an ICT-FaceKit head). What the generator places by hand
(muscle lines, identity modes) is written in this template's frame and carried onto another head through
:meth:`Template.place`, a thin-plate map through landmarks both heads have (:data:`LANDMARKS`).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("physface.synth")

MOUTH_Y = -24.0
"""y of the mouth slit's mid-plane [mm]."""
MOUTH_HALF_WIDTH = 21.0
"""half width of the mouth slit along x [mm]."""
SLIT_BACK_Z = 27.0
"""depth of the slit: it is cut into the face for z > SLIT_BACK_Z [mm], back to the teeth (the oral cavity)."""
JAW_ORIGIN = np.array([0.0, -6.0, -8.0])
"""a point on the canonical hinge axis (mid-point between the condyles) [mm]."""
JAW_AXIS = np.array([1.0, 0.0, 0.0])
"""canonical hinge axis (unit): rotation about +x by a positive angle opens the mouth."""
BACK_Z = -22.0
"""the face volume is cut by the plane z = BACK_Z (the back of the mask)."""
RING_CENTRE = np.array([0.0, MOUTH_Y, 47.0])
"""centre of the orbicularis oris ring, behind the lips [mm]."""
RING_RADII = np.array([MOUTH_HALF_WIDTH + 2.0, 9.0])
"""half axes (x, y) of the orbicularis oris ring [mm]."""
RING_DEPTH = 5.0
"""the ring's half extent along z [mm]."""
LANDMARK_NAMES = ("nose_tip", "nasion", "brow_L", "brow_R", "mouth_corner_L", "mouth_corner_R", "upper_lip",
                  "lower_lip", "chin", "condyle_L", "condyle_R")  # fmt: skip
"""Points every template names: skin points of the face (the Multi-PIE 68 landmarks 30, 27, 24, 19, 54, 48, 51,
57, 8: nose tip, nasion, brow centres, mouth corners, upper and lower lip on the midline, chin) and the condyles."""
LANDMARKS = np.array([[0.0, -3.3, 65.0], [0.0, 29.2, 56.1], [25.8, 33.8, 45.2], [-25.8, 33.8, 45.2],
                      [21.5, MOUTH_Y, 47.5], [-21.5, MOUTH_Y, 47.5], [0.0, -19.8, 55.7], [0.0, -28.0, 54.8],
                      [0.0, -56.5, 45.0], [35.0, -6.0, -8.0], [-35.0, -6.0, -8.0]])  # fmt: skip
"""(L,3) :data:`LANDMARK_NAMES` on this template [mm]: skin vertices of the default build near the design's
features (the brows where the frontalis inserts, the mouth corners at the slit's ends, the chin below its bump)
and the condyles' centres."""


@dataclass(frozen=True)
class Template:
    """Canonical meshes [mm] and the jaw frame. face/skull/mandible: (V,3) float64 vertices, (F,3) int64."""

    face_vertices: np.ndarray
    face_faces: np.ndarray
    skull_vertices: np.ndarray
    skull_faces: np.ndarray
    mandible_vertices: np.ndarray
    mandible_faces: np.ndarray
    lip_mask: np.ndarray
    """(V,) bool: collision-prone face vertices (both lips, near the slit)."""
    upper_lip: np.ndarray
    """(V,) bool: lip-mask vertices above the slit's mid-plane."""
    lower_lip: np.ndarray
    """(V,) bool: lip-mask vertices below the slit's mid-plane."""
    jaw_origin: np.ndarray
    jaw_axis: np.ndarray
    lip_gap_mm: float
    """the lips' gap at rest [mm] (0: they touch)."""
    source: str = "procedural"
    """procedural (this module) or ict (:func:`.ict_template.build_ict_template`)."""
    skin: np.ndarray | None = None
    """(V,) bool: the face vertices on the outer skin, where muscle lines are snapped (None: every vertex)."""
    landmarks: np.ndarray = field(default_factory=lambda: LANDMARKS.copy())
    """(L,3) the points :data:`LANDMARK_NAMES` on this template [mm]."""
    mouth_half_width: float = MOUTH_HALF_WIDTH
    """half the distance between the mouth corners [mm]."""
    ring_centre: np.ndarray = field(default_factory=lambda: RING_CENTRE.copy())
    """(3,) centre of the orbicularis oris ring [mm]; its x is the mouth's middle."""
    ring_radii: np.ndarray = field(default_factory=lambda: RING_RADII.copy())
    """(2,) the ring's half axes (x, y) [mm]."""
    ring_depth: float = RING_DEPTH
    """the ring's half extent along z [mm]."""

    def meshes(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {
            "face": (self.face_vertices, self.face_faces),
            "skull": (self.skull_vertices, self.skull_faces),
            "mandible": (self.mandible_vertices, self.mandible_faces),
        }

    def place(self, P: np.ndarray) -> np.ndarray:
        """Points P (n,3) or (3,) [mm] given in the procedural template's frame, on this template: unchanged on
        the procedural one, else through the thin-plate map that takes :data:`LANDMARKS` to ``landmarks``."""
        P = np.asarray(P, np.float64)
        if self.source == "procedural":
            return P
        return self._landmark_map(P.reshape(-1, 3)).reshape(P.shape)

    @functools.cached_property
    def _landmark_map(self):
        from scipy.interpolate import RBFInterpolator

        rbf = RBFInterpolator(LANDMARKS, self.landmarks - LANDMARKS, kernel="thin_plate_spline", degree=1)
        return lambda X: X + rbf(X)

    @property
    def scale(self) -> float:
        """How much larger this template is than the procedural one: the ratio of the landmarks' RMS spreads."""
        if self.source == "procedural":
            return 1.0
        from ..io import rms_spread

        return float(rms_spread(self.landmarks) / rms_spread(LANDMARKS))


# ------------------------------------------------------------------------------------------ SDF primitives


def _ellipsoid(P, c, r):
    """Approximate signed distance [mm] to an ellipsoid of centre c and radii r (first-order, exact on axes)."""
    q = (P - np.asarray(c)) / np.asarray(r)
    k = np.linalg.norm(q, axis=-1)
    return (k - 1.0) * np.min(r)


def _capsule(P, a, b, r):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip(((P - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[..., None] * ab), axis=-1) - r


def _smin(a, b, k):
    """Polynomial smooth minimum (smooth union) with blend radius k [mm]."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _smax(a, b, k):
    return -_smin(-a, -b, k)


def face_sdf(P: np.ndarray, lip_gap: float) -> np.ndarray:
    """Skin: head ellipsoid + nose + cheeks + chin + lips, cut at the back, minus the mouth slit."""
    d = _ellipsoid(P, (0, 8, 0), (54, 74, 56))
    d = _smin(d, _ellipsoid(P, (0, -28, 4), (48, 30, 46)), 10.0)  # jaw line
    d = _smin(d, _ellipsoid(P, (0, 12, 52), (8, 17, 12)), 5.0)  # nose
    d = _smin(d, _ellipsoid(P, (0, -3, 58), (7, 5, 7)), 3.0)  # nose tip
    for s in (-1, 1):
        d = _smin(d, _ellipsoid(P, (s * 30, 8, 38), (16, 12, 12)), 6.0)  # cheekbones
    d = _smin(d, _ellipsoid(P, (0, -48, 40), (16, 10, 12)), 6.0)  # chin
    d = _smin(d, _ellipsoid(P, (0, MOUTH_Y + 4.5, 48.5), (20, 6.0, 6.5)), 4.0)  # upper lip
    d = _smin(d, _ellipsoid(P, (0, MOUTH_Y - 4.5, 47.5), (18, 6.0, 6.5)), 4.0)  # lower lip
    d = _smax(d, BACK_Z - P[..., 2], 2.0)  # back plane
    # the slit: a slab |y - MOUTH_Y| < gap/2, over an ellipse in x-z (front part only), cut into the face
    ex = np.sqrt((P[..., 0] / MOUTH_HALF_WIDTH) ** 2 + np.maximum(44.0 - P[..., 2], 0) ** 2 / (44.0 - SLIT_BACK_Z) ** 2)
    slab = np.maximum(np.abs(P[..., 1] - MOUTH_Y) - lip_gap / 2, (ex - 1.0) * 8.0)
    return _smax(d, -slab, 1.5)


def skull_sdf(P: np.ndarray) -> np.ndarray:
    """Cranium + maxilla (upper jaw), cut flat at the back."""
    d = _ellipsoid(P, (0, 28, -6), (40, 44, 44))
    d = _smin(d, _ellipsoid(P, (0, -2, 18), (30, 14, 20)), 6.0)  # midface
    d = _smin(d, _ellipsoid(P, (0, -12, 22), (22, 6, 14)), 4.0)  # maxilla / upper teeth
    return _smax(d, BACK_Z + 3.0 - P[..., 2], 2.0)  # flat back, 3 mm in front of the face's back plane


def _mandible_points():
    chin = (0.0, -42.0, 32.0)
    pts = [(-35, -8, -8), (-35, -34, -5), (-27, -42, 14), (-13, -43, 28), chin,
           (13, -43, 28), (27, -42, 14), (35, -34, -5), (35, -8, -8)]  # fmt: skip
    return [np.asarray(p, float) for p in pts]


def mandible_sdf(P: np.ndarray) -> np.ndarray:
    """U-shaped jaw: capsules through the rami and body, condyles on the hinge axis, a teeth ridge in front."""
    pts = _mandible_points()
    d = None
    for a, b in zip(pts[:-1], pts[1:]):
        c = _capsule(P, a, b, 5.5)
        d = c if d is None else _smin(d, c, 3.0)
    for s in (-1, 1):
        d = _smin(d, _ellipsoid(P, (s * 35, -6, -8), (6, 5, 6)), 2.0)  # condyles
    d = _smin(d, _ellipsoid(P, (0, -33, 24), (20, 5, 12)), 4.0)  # lower teeth ridge
    return d


# ------------------------------------------------------------------------------------------ contouring


def _contour(sdf, lo, hi, step, fine=None):
    """Zero level set of ``sdf`` on a rectilinear grid; ``fine=(y0, y1, dy)`` refines y in a band."""
    import pyvista as pv

    xs = np.arange(lo[0], hi[0] + step, step)
    zs = np.arange(lo[2], hi[2] + step, step)
    if fine is None:
        ys = np.arange(lo[1], hi[1] + step, step)
    else:
        y0, y1, dy = fine
        ys = np.unique(np.round(np.concatenate([np.arange(lo[1], y0, step), np.arange(y0, y1, dy),
                                                np.arange(y1, hi[1] + step, step)]), 9))  # fmt: skip
    grid = pv.RectilinearGrid(xs, ys, zs)
    grid.point_data["d"] = sdf(np.asarray(grid.points))
    surf = grid.contour([0.0], scalars="d").triangulate().clean()
    return np.asarray(surf.points, np.float64), np.asarray(surf.faces.reshape(-1, 4)[:, 1:], np.int64)


def _remesh(V, F, target_vertices: int, smooth: int = 0):
    """Clean, optionally smooth, and decimate to about ``target_vertices`` (topology kept); outward triangles."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_unreferenced_vertices()
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(2 * target_vertices), preservetopology=True,
                                                preserveboundary=True, preservenormal=True, qualitythr=0.5,
                                                optimalplacement=True, planarquadric=True)  # fmt: skip
    for _ in range(smooth):
        ms.apply_coord_taubin_smoothing(stepsmoothnum=4)
    m = ms.current_mesh()
    V2 = np.ascontiguousarray(m.vertex_matrix(), np.float64)
    F2 = np.ascontiguousarray(m.face_matrix(), np.int64)
    # orient outward (positive signed volume)
    a, b, c = V2[F2[:, 0]], V2[F2[:, 1]], V2[F2[:, 2]]
    if np.einsum("ij,ij->", a, np.cross(b, c)) < 0:
        F2 = F2[:, ::-1].copy()
    return V2, F2


def lip_masks(V: np.ndarray, gap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lip_mask, upper, lower) of face vertices near the slit: the collision-prone lips."""
    near = (np.abs(V[:, 1] - MOUTH_Y) < 7.0) & (np.abs(V[:, 0]) < MOUTH_HALF_WIDTH + 3.0) & (V[:, 2] > 36.0)
    upper = near & (V[:, 1] > MOUTH_Y)
    lower = near & (V[:, 1] < MOUTH_Y)
    return near, upper, lower


@functools.lru_cache(maxsize=8)
def build_template(face_vertices: int = 3000, bone_vertices: int = 800, lip_gap_mm: float = 0.7,
                   grid_mm: float = 1.5) -> Template:  # fmt: skip
    """The canonical template: deterministic in its arguments, cached per process.

    face_vertices : about this many face vertices after decimation; bone_vertices : per bone;
    lip_gap_mm : thickness of the mouth slit at rest [mm] (under one lattice cell); grid_mm : contour grid step.
    """
    if not lip_gap_mm > 0:
        raise ValueError(f"lip_gap_mm must be > 0, got {lip_gap_mm}")
    dy = min(lip_gap_mm / 6.0, 0.15)
    fine = (MOUTH_Y - 1.2, MOUTH_Y + 1.2, dy)
    Vf, Ff = _contour(lambda P: face_sdf(P, lip_gap_mm), (-60, -70, BACK_Z - 3), (60, 86, 68), grid_mm, fine)
    Vf, Ff = _remesh(Vf, Ff, face_vertices)
    Vs, Fs = _contour(skull_sdf, (-45, -24, -56), (45, 72, 40), 2.0 * grid_mm)
    Vs, Fs = _remesh(Vs, Fs, bone_vertices)
    Vm, Fm = _contour(mandible_sdf, (-50, -54, -18), (50, 2, 40), grid_mm)
    Vm, Fm = _remesh(Vm, Fm, bone_vertices)
    lip, up, low = lip_masks(Vf, lip_gap_mm)
    log.info("template: face %d vertices (%d lip), skull %d, mandible %d", len(Vf), lip.sum(), len(Vs), len(Vm))
    for a in (Vf, Ff, Vs, Fs, Vm, Fm, lip, up, low):
        a.setflags(write=False)
    return Template(Vf, Ff, Vs, Fs, Vm, Fm, lip, up, low, JAW_ORIGIN.copy(), JAW_AXIS.copy(), float(lip_gap_mm))

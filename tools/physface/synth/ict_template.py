"""An ICT-FaceKit head as the synthetic generator's template (``synth.template: {source: ict, ...}``).

The head is the one ``physface import-ict`` makes (:func:`physface.ict.ict_head`): an identity of the FaceKit's
morphable model (its tissue region: face, head and neck, mouth and eye sockets, 14,062 vertices in the FaceKit's
topology), ArtiSynth's skull and mandible fitted into the generic head and warped onto it, the jaw hinge from the
jawOpen expression's lower-teeth motion, and the lip mask from the mouth's boundary loop. The upper and lower lips
are the lip mask split by the loop's two halves between the mouth corners (each vertex to the nearer half along
the surface). The rest pose opens the jaw a little (``rest_jaw_open`` of the FaceKit's jawOpen, the mandible
moved with the lower teeth): the FaceKit's closed lips touch, and the truth lattice glues touching lips (the upper
lip then follows the jaw). The bones are kept under the outer skin with its mouth and eyes capped
(:func:`physface.ict.outer_skin`), so the mandible's front stays behind the lips. The landmarks
(:data:`.template.LANDMARK_NAMES`) are the FaceKit's Multi-PIE 68 vertices (its UPSTREAM_README.md) and the fitted
condyles: through them the procedural template's muscle lines and identity modes are carried onto this head
(:meth:`.template.Template.place`), and the orbicularis oris ring is the procedural one's carried over (its centre
through the map, its half axes scaled by the map's stretch there).

Only ``jawOpen`` of the FaceKit's expressions is read. The template is a deterministic function of its files and
coefficients, cached per process.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import replace

import numpy as np

from .template import RING_CENTRE, RING_DEPTH, RING_RADII, Template

log = logging.getLogger("physface.synth")

MULTI_PIE_68 = (1225, 1888, 1052, 367, 1719, 1722, 2199, 1447, 966, 3661, 4390, 3927, 3924, 2608, 3272, 4088, 3443, 268,
                493, 1914, 2044, 1401, 3615, 4240, 4114, 2734, 2509, 978, 4527, 4942, 4857, 1140, 2075, 1147, 4269,
                3360, 1507, 1542, 1537, 1528, 1518, 1511, 3742, 3751, 3756, 3721, 3725, 3732, 5708, 5695, 2081, 0,
                4275, 6200, 6213, 6346, 6461, 5518, 5957, 5841, 5702, 5711, 5533, 6216, 6207, 6470, 5517,
                5966)  # fmt: skip
"""The FaceKit's vertices of the Multi-PIE 68 facial landmarks, in their order (UPSTREAM_README.md)."""
SKIN_LANDMARKS = (30, 27, 24, 19, 54, 48, 51, 57, 8)
"""The Multi-PIE landmarks of LANDMARK_NAMES before the condyles (nose tip, nasion, left and right brow centre,
left and right mouth corner, upper and lower lip on the midline, chin); left is +x."""


@functools.lru_cache(maxsize=2)
def build_ict_template(facekit: str, bones: str, coefficients: str | tuple = (), rest_jaw_open: float = 0.15,
                       ) -> Template:  # fmt: skip
    """The template of one FaceKit identity: ``facekit`` the FaceXModel folder, ``bones`` the ArtiSynth jaw bones
    folder, ``coefficients`` a JSON file of identity_coefficients or a tuple of numbers (empty: the generic head),
    ``rest_jaw_open`` the weight of the FaceKit's jawOpen in the rest pose (the face and the mandible, moved by the
    lower teeth's rigid motion): parted lips, which the truth lattice keeps apart.

    Raises physface.io.InputError for missing or malformed files.
    """
    from scipy.spatial import cKDTree

    from .. import capture_import as ci
    from ..ict import LOWER_TEETH, OUTER, TISSUE, ICTConfig, facekit_identity, ict_head

    if not 0.0 <= rest_jaw_open < 1.0:
        raise ValueError(f"rest_jaw_open must lie in [0, 1), got {rest_jaw_open}")
    cfg = ICTConfig(expressions=("jawOpen",))
    coeffs = coefficients if isinstance(coefficients, str) else list(coefficients)
    kit, c, Vid = facekit_identity(facekit, coeffs, names=["jawOpen"])
    head = ict_head(kit, bones, Vid, kit.expression_names, kit.expressions, cfg, closed=True)
    rest = Vid + rest_jaw_open * kit.expressions[0]
    jaw = ci.kabsch(Vid[slice(*LOWER_TEETH)], rest[slice(*LOWER_TEETH)])
    V, F = rest[TISSUE[0] : TISSUE[1]], head.face[1]
    upper, lower = ci.split_lips(V, F, head.mouth_loop, head.lip_mask)
    skin = np.zeros(len(V), bool)
    skin[: OUTER[1]] = True
    landmarks = np.concatenate([rest[[MULTI_PIE_68[k] for k in SKIN_LANDMARKS]], head.condyles])
    mandible = head.mandible[0] @ jaw[:3, :3].T + jaw[:3, 3]
    frozen = [np.ascontiguousarray(a) for a in (V, F, *head.skull, mandible, head.mandible[1], head.lip_mask, upper,
                                                lower)]  # fmt: skip
    for a in frozen:
        a.setflags(write=False)
    corners = landmarks[4:6]
    gap = float(cKDTree(V[upper]).query(V[lower])[0].min())
    tpl = Template(*frozen, np.asarray(head.hinge["origin"], np.float64), np.asarray(head.hinge["axis"], np.float64),
                   gap, source="ict", skin=skin, landmarks=landmarks,
                   mouth_half_width=float(np.linalg.norm(corners[0] - corners[1]) / 2))  # fmt: skip
    # the ring: the procedural one's centre carried over, its half axes stretched as the map stretches there
    J = _jacobian(tpl.place, RING_CENTRE)
    stretch = np.linalg.norm(J, axis=0)
    tpl = replace(tpl, ring_centre=tpl.place(RING_CENTRE), ring_radii=RING_RADII * stretch[:2],
                  ring_depth=float(RING_DEPTH * stretch[2]))  # fmt: skip
    r = head.report
    log.info("ICT template: face %d vertices (%d lip: %d upper, %d lower; band %.2f mm; jawOpen %.2f at rest, lips "
             "%.2f mm apart), skull %d, mandible %d; bone vertices outside the head %d; hinge from %s (%.1f deg); "
             "coefficients %s", len(V), head.lip_mask.sum(), upper.sum(), lower.sum(), r["lip_mask"]["band_mm"],
             rest_jaw_open, gap, len(head.skull[0]), len(mandible), r["bones"]["identity_fit"]["outside_after"],
             r["jaw_hinge"]["expression"], r["jaw_hinge"]["angle_deg"], np.round(c, 3).tolist())  # fmt: skip
    return tpl


def _jacobian(f, x: np.ndarray, h: float = 1e-3) -> np.ndarray:
    """(3,3) central-difference Jacobian of the map f (n,3) -> (n,3) at the point x (3,) [mm]."""
    E = h * np.eye(3)
    return ((f(x + E) - f(x - E)) / (2 * h)).T

"""The synthetic generator on an ICT-FaceKit head (synth.template source ict): bones inside the head, muscle lines
under its skin, both lips, the hinge through the condyles, identity maps that do not fold, and a jaw opening
that parts the lips in the truth lattice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from physface import capture_import as ci
from physface.ict import FACE_AREA, OUTER
from physface.synth import SynthConfig, identity_physics, sample_style
from physface.synth import physics as ph
from physface.synth.identity import min_jacobian_det, psi, sample_identity
from physface.synth.template import LANDMARK_NAMES, LANDMARKS
from scipy.spatial import cKDTree

torch.set_num_threads(min(2, torch.get_num_threads()))

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FACEKIT = DATA / "ict_facekit" / "FaceXModel"
BONES = DATA / "artisynth_jaw_bones"
COEFFS = DATA / "ict_facekit" / "sample_identity_coeffs.json"
pytestmark = pytest.mark.skipif(not (FACEKIT.is_dir() and BONES.is_dir() and COEFFS.is_file()),
                                reason=f"shared ICT-FaceKit / ArtiSynth bones data absent under {DATA}")  # fmt: skip

CFG = {"template": {"source": "ict", "facekit": str(FACEKIT), "bones": str(BONES), "coefficients": str(COEFFS)},
       "identities": {"train": ["id0"], "heldout": []}, "transfer_pairs": [], "retarget_pairs": [],
       "sim_spacing_mm": 12.0, "muscle_radius_mm": 12.0}  # fmt: skip


@pytest.fixture(scope="module")
def cfg():
    return SynthConfig.from_dict(CFG)


@pytest.fixture(scope="module")
def tpl(cfg):
    return cfg.build_template()


def _capped_skin(tpl):
    """The outer skin with its mouth and eyes capped (as the bone fit sees it), and which of its vertices are the
    mouth cap's centre."""
    F = tpl.face_faces[(tpl.face_faces < OUTER[1]).all(axis=1)]
    loops = [lp for lp in ci.boundary_loops(F) if lp.max() < FACE_AREA[1]]
    V, Fc = ci.cap_holes(tpl.face_vertices[: OUTER[1]], F, loops)
    mouth = OUTER[1] + int(np.argmax([np.isin(lp, np.flatnonzero(tpl.lip_mask)).mean() for lp in loops]))
    return V, Fc, mouth


def test_the_ict_template_holds_its_bones_lips_and_hinge(tpl):
    V = tpl.face_vertices
    assert tpl.source == "ict" and V.shape == (14062, 3) and len(tpl.skull_vertices) > 1000
    # bones: the skull wholly under the skin, the mandible too but where its teeth show between the parted lips
    Vc, Fc, mouth = _capped_skin(tpl)
    depth, _ = ci.skin_depth(Vc, Fc, tpl.skull_vertices)
    assert depth.min() > 0.5, depth.min()
    depth, C = ci.skin_depth(Vc, Fc, tpl.mandible_vertices)
    out = depth < 0
    on_cap = np.linalg.norm(C[out] - Vc[mouth], axis=1) < 1.2 * tpl.mouth_half_width
    assert on_cap.all() and out.mean() < 0.1 and depth.min() > -6.0, (out.sum(), depth.min())
    # the mandible's front lies behind the lips (a lattice must not tie the upper lip to it): on the midline, 8 mm
    # or more behind the upper lip's skin, 2 mm or more behind the lower lip's (11.5 and 3.5 measured)
    up_z, low_z = (tpl.landmarks[LANDMARK_NAMES.index(n), 2] for n in ("upper_lip", "lower_lip"))
    front = tpl.mandible_vertices[np.abs(tpl.mandible_vertices[:, 0]) < 5, 2].max()
    assert front < up_z - 8.0 and front < low_z - 2.0, (front, up_z, low_z)
    # lips: both, apart, on their sides of the mouth, each across the midline
    up, low = tpl.upper_lip, tpl.lower_lip
    assert up.sum() > 100 and low.sum() > 100 and not (up & low).any() and np.array_equal(up | low, tpl.lip_mask)
    assert V[up, 1].mean() > tpl.ring_centre[1] > V[low, 1].mean()
    for m in (up, low):
        assert V[m, 0].min() < -15 and V[m, 0].max() > 15
    assert 0 < tpl.lip_gap_mm < 3.0
    # the hinge: along x, through both condyles' region
    a, o = tpl.jaw_axis, tpl.jaw_origin
    assert abs(a[0]) > 0.99
    for name in ("condyle_L", "condyle_R"):
        c = tpl.landmarks[LANDMARK_NAMES.index(name)]
        assert np.linalg.norm((c - o) - ((c - o) @ a) * a) < 10.0, name
    # the landmark map takes the procedural landmarks exactly onto this head's
    np.testing.assert_allclose(tpl.place(LANDMARKS), tpl.landmarks, atol=1e-6)
    assert 1.3 < tpl.scale < 1.9


def test_muscles_lie_under_the_ict_skin_where_they_belong(cfg, tpl):
    import igl

    mus = ph.build_muscles(tpl, cfg.muscle_depth_mm, cfg.muscle_radius_mm)
    lines = ~mus.is_ring
    P = np.concatenate([mus.origin[lines], mus.insertion[lines]])
    V, F = tpl.face_vertices, tpl.face_faces
    Fo = F[(F < OUTER[1]).all(axis=1)]
    d = np.sqrt(igl.point_mesh_squared_distance(P, V, Fo)[0])
    assert (d > 0.5).all() and (d < cfg.muscle_depth_mm + 0.5).all(), d  # snapped to the skin, moved in by the depth
    assert (ci.winding_inside(V, F, P) > 0.5).all()  # in the tissue, not in the mouth or an eye socket
    lm = dict(zip(LANDMARK_NAMES, tpl.landmarks))
    ins = dict(zip(np.array(mus.names)[lines], mus.insertion[lines]))
    org = dict(zip(np.array(mus.names)[lines], mus.origin[lines]))
    for side in "LR":  # smiles pull the mouth corners; the brows' muscles end at the brows
        assert np.linalg.norm(ins[f"zygomaticus_{side}"] - lm[f"mouth_corner_{side}"]) < 12.0
        assert np.linalg.norm(ins[f"frontalis_{side}"] - lm[f"brow_{side}"]) < 25.0
        assert np.sign(org[f"zygomaticus_{side}"][0]) == (1 if side == "L" else -1)
    assert org["mentalis"][1] < lm["lower_lip"][1] < lm["upper_lip"][1] < org["levator_L"][1]
    assert np.linalg.norm(mus.ring_centre[:2] - (lm["mouth_corner_L"][:2] + lm["mouth_corner_R"][:2]) / 2) < 8.0


def test_identities_deform_the_ict_head_without_folding(cfg, tpl):
    p = sample_identity(cfg.seed, "id0", template=tpl)
    X = np.concatenate([tpl.face_vertices, tpl.skull_vertices, tpl.mandible_vertices])
    assert min_jacobian_det(p, X) > 0.5
    move = np.linalg.norm(psi(p, tpl.face_vertices) - tpl.face_vertices, axis=1)
    assert 1.0 < move.mean() < 20.0
    # the semantic modes sit on this head: the chin mode near the chin landmark
    chin = tpl.landmarks[LANDMARK_NAMES.index("chin")]
    assert np.linalg.norm(p.rbf_centers - chin, axis=1).min() < 25.0


def test_the_jaw_opens_the_lips_on_the_ict_head(cfg, tpl):
    phys = identity_physics(cfg, "id0")
    st = sample_style(cfg, "id0")
    a, g, pr = st(np.eye(cfg.n_expressions)[[0, 1]])  # jawOpen, mouthSmile_L
    face, info = phys.solve(a, ph.jaw_transforms(phys.frame, g, pr))
    assert np.degrees(g[0]) > 10 and (info["iterations"] < cfg.max_iter).all()
    rest = phys.meshes["face"][0]
    move = np.linalg.norm(face - rest[None], axis=-1)
    mid = (np.abs(tpl.face_vertices[:, 0] - tpl.ring_centre[0]) < 8) & (np.arange(len(rest)) < FACE_AREA[1])
    up, low = move[0][tpl.upper_lip & mid].mean(), move[0][tpl.lower_lip & mid].mean()
    assert low > 15.0 and up < 0.4 * low, (up, low)
    # no torn vertex: each moves with its neighbours (a vertex in the wrong piece of the lattice jumps)
    E = np.concatenate([tpl.face_faces[:, [0, 1]], tpl.face_faces[:, [1, 2]]])
    jump = np.linalg.norm(face[0][E[:, 0]] - face[0][E[:, 1]], axis=1) - np.linalg.norm(rest[E[:, 0]] - rest[E[:, 1]],
                                                                                          axis=1)  # fmt: skip
    assert jump[(E < OUTER[1]).all(axis=1)].max() < 10.0
    # the smile moves the left mouth corner more than the right one
    corner = cKDTree(tpl.face_vertices).query(tpl.landmarks[[LANDMARK_NAMES.index("mouth_corner_L"),
                                                LANDMARK_NAMES.index("mouth_corner_R")]])[1]  # fmt: skip
    assert move[1][corner[0]] > 1.0 and move[1][corner[0]] > move[1][corner[1]]

"""Captures from a user's meshes and from ICT-FaceKit: rigid tracking and the hinge in closed form, the lip mask of
a mouth loop, bones pushed under the skin, a capture folder end to end, its bad inputs, one FaceKit identity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from physface import capture_import as ci
from physface.cli import main
from physface.io import InputError, load_npz, save_npz
from scipy.spatial.transform import Rotation

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
ICT = DATA / "ict_facekit" / "FaceXModel"
BONES = DATA / "artisynth_jaw_bones"
LIVELINK = DATA / "neurosync_livelink_arkit"


def _rigid(rotvec, point, slide=0.0):
    """Rotation about the axis of ``rotvec`` through ``point``, plus a slide along it: (4,4)."""
    R = Rotation.from_rotvec(rotvec).as_matrix()
    a = np.asarray(rotvec) / max(np.linalg.norm(rotvec), 1e-300)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, point - R @ point + slide * a
    return T


def test_rigid_tracking_and_the_screw_axis_are_exact():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 3)) * 20
    T = _rigid([0.3, 0.05, -0.02], np.array([3.0, -20.0, 15.0]), slide=0.7)
    frames = np.stack([P @ T[:3, :3].T + T[:3, 3], P])
    est, res = ci.track_rigid(P, frames)
    np.testing.assert_allclose(est[0], T, atol=1e-10)
    np.testing.assert_allclose(est[1], np.eye(4), atol=1e-10)
    assert res.max() < 1e-10
    point, axis, angle = ci.screw_axis(T)
    a = np.array([0.3, 0.05, -0.02])
    np.testing.assert_allclose(axis, a / np.linalg.norm(a), atol=1e-10)
    assert angle == pytest.approx(np.linalg.norm(a), abs=1e-12)
    # the point lies on the true axis (distance of the true point to the line is 0)
    d = np.array([3.0, -20.0, 15.0]) - point
    assert np.linalg.norm(d - (d @ axis) * axis) < 1e-9
    with pytest.raises(ValueError, match="does not rotate"):
        ci.screw_axis(np.eye(4))


def _annulus(r_in=10.0, r_out=40.0, n_r=16, n_t=48):
    """A flat ring in z = 0 (a mouth hole of radius r_in): vertices on rings, triangles between them."""
    r = np.linspace(r_in, r_out, n_r)
    t = np.linspace(0, 2 * np.pi, n_t, endpoint=False)
    V = np.stack([np.outer(r, np.cos(t)).ravel(), np.outer(r, np.sin(t)).ravel(), np.zeros(n_r * n_t)], 1)
    F = []
    for i in range(n_r - 1):
        for j in range(n_t):
            a, b, c, d = i * n_t + j, i * n_t + (j + 1) % n_t, (i + 1) * n_t + j, (i + 1) * n_t + (j + 1) % n_t
            F += [[a, b, c], [b, d, c]]
    return V, np.array(F), r


def test_the_lip_mask_grows_from_the_mouth_loop():
    V, F, r = _annulus()
    radius = np.linalg.norm(V[:, :2], axis=1)
    motion = np.where(radius < 15, 5.0, 0.1)  # the mouth's rim moves with the jaw
    loop = ci.mouth_loop(V, F, motion)
    np.testing.assert_allclose(np.linalg.norm(V[loop, :2], axis=1), 10.0)
    mask = ci.lip_mask_from_loop(V, F, loop, band_mm=8.5)
    # along the surface: the radial edges reach the rings within 8.5 mm of the loop exactly
    np.testing.assert_array_equal(mask, radius <= 10.0 + 8.5 + 1e-9)
    m2, band = ci.safe_lip_mask(V, F, loop, 8.5)
    np.testing.assert_array_equal(m2, mask)
    assert band == 8.5
    with pytest.raises(ValueError, match="moves with the jaw"):
        ci.mouth_loop(V, F, np.ones(len(V)))


def test_bones_are_pushed_under_the_skin_smoothly():
    import trimesh

    head = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    Vh, Fh = np.asarray(head.vertices), np.asarray(head.faces)
    bone = np.asarray(trimesh.creation.icosphere(subdivisions=2, radius=30.0).vertices) + [0.0, 0.0, 72.0]
    depth0, _ = ci.skin_depth(Vh, Fh, bone)
    assert (depth0 < 0).sum() > 0  # the bone pokes out of the head
    (moved,), rep = ci.push_inside([bone], Vh, Fh, margin_mm=3.0)
    depth, _ = ci.skin_depth(Vh, Fh, moved)
    assert rep["outside_after"] == 0 and rep["outside_before"] == int((depth0 < 0).sum())
    assert depth.min() >= 3.0 - 0.3, rep  # the faceted sphere's depth is measured to its triangles
    # the move is local (vertices beyond 3 sigma = 45 mm of every short one stay) and no larger than needed
    from scipy.spatial import cKDTree

    far = cKDTree(bone[depth0 < 3.0]).query(bone)[0] > 45.0
    move = np.linalg.norm(moved - bone, axis=1)
    assert far.sum() > 0 and move[far].max() == 0.0
    assert move.max() <= 3.0 - depth0.min() + 0.5, rep


# ------------------------------------------------------------------------------------------- a capture folder


def _write_obj(path, V, F):
    import igl

    path.parent.mkdir(parents=True, exist_ok=True)
    igl.write_triangle_mesh(str(path), np.asarray(V, np.float64), np.asarray(F, np.int64))


HINGE = np.array([0.0, -20.0, 10.0])


def _capture_folder(tmp_path, units="mm", scale=1.0):
    """A sphere head (r 100 mm) whose lower part (y < -40) turns about a hinge in jawOpen; skull and mandible
    spheres inside; two training sequences of frame meshes, a test sequence of blendweights."""
    import trimesh

    head = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    V, F = np.asarray(head.vertices), np.asarray(head.faces)
    lower = np.flatnonzero(V[:, 1] < -40.0)
    top = np.flatnonzero(V[:, 1] > 60.0)

    def jaw_open(s):
        T = _rigid([0.2 * s, 0.0, 0.0], HINGE)
        E = V.copy()
        E[lower] = V[lower] @ T[:3, :3].T + T[:3, 3]
        return E, T

    E_open, T_open = jaw_open(1.0)
    E_brow = V.copy()
    E_brow[top] += [0.0, 3.0, 0.0]
    f = tmp_path / "cap"
    _write_obj(f / "neutral.obj", V / scale, F)
    _write_obj(f / "expr" / "jawOpen.obj", E_open / scale, F)
    _write_obj(f / "expr" / "browUp.obj", E_brow / scale, F)
    sk = trimesh.creation.icosphere(subdivisions=2, radius=40.0)
    _write_obj(f / "skull.obj", (np.asarray(sk.vertices) + [0, 30, 0]) / scale, sk.faces)
    md = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    _write_obj(f / "mandible.obj", (np.asarray(md.vertices) + [0, -60, 20]) / scale, md.faces)
    for seq, amounts in (("s1", (0.0, 0.5)), ("s2", (1.0, 0.25, 0.75))):
        for n, s in enumerate(amounts):
            _write_obj(f / "perf" / seq / f"f{n:03d}.obj", jaw_open(s)[0] / scale, F)
    save_npz(f / "perf" / "test.npz", {"weights": np.array([[0.5, 0.0], [0.0, 1.0], [1.0, 1.0]])})
    np.savetxt(f / "lips.txt", np.flatnonzero(np.abs(V[:, 1] + 40.0) < 12.0), fmt="%d")
    spec = {"units": units, "neutral": "neutral.obj", "expressions": "expr", "expression_names": ["jawOpen", "browUp"],
            "skull": "skull.obj", "mandible": "mandible.obj", "mandible_track_vertices": lower.tolist(),
            "lip_mask": "lips.txt", "fps": 30,
            "sequences": {"train": ["perf/s1", "perf/s2"], "test": ["perf/test.npz"]}}  # fmt: skip
    (f / "capture.yaml").write_text(json.dumps(spec))
    return f, V, F, lower, T_open, E_open, E_brow


def test_a_capture_folder_becomes_a_capture(tmp_path):
    f, V, F, lower, T_open, E_open, E_brow = _capture_folder(tmp_path, units="cm", scale=10.0)
    out = tmp_path / "results" / "x" / "capture"
    res = CliRunner().invoke(main, ["import-capture", "--folder", str(f), "--name", "x", "--out-capture", str(out),
                                    "--no-progress"])  # fmt: skip
    assert res.exit_code == 0, res.output
    face = load_npz(out / "face.npz")
    np.testing.assert_allclose(face["vertices"], V, atol=1e-4)  # OBJ text precision, cm -> mm
    ex = load_npz(out / "expressions.npz")
    np.testing.assert_allclose(ex["mandible"][0], T_open, atol=1e-5)
    np.testing.assert_allclose(ex["mandible"][1], np.eye(4), atol=1e-6)
    meta = load_npz(out / "meta.npz")
    assert list(meta["expression_names"]) == ["jawOpen", "browUp"] and float(meta["fps"]) == 30.0
    np.testing.assert_allclose(meta["jaw_axis"], [1.0, 0.0, 0.0], atol=1e-6)
    d = meta["jaw_origin"] - HINGE
    assert abs(d[1]) < 1e-4 and abs(d[2]) < 1e-4  # on the hinge line
    np.testing.assert_allclose(meta["jaw_frame"][:3, 2], [0.0, 0.0, 1.0], atol=1e-6)  # z forward
    train, test = load_npz(out / "train.npz"), load_npz(out / "test.npz")
    np.testing.assert_array_equal(train["sequence"], [0, 0, 1, 1, 1])
    angles = [np.linalg.norm(Rotation.from_matrix(T[:3, :3]).as_rotvec()) for T in train["mandible"]]
    np.testing.assert_allclose(angles, [0.0, 0.1, 0.2, 0.05, 0.15], atol=1e-6)
    # blendweights drive the linear rig: 1.0 jawOpen + 1.0 browUp = both deltas
    np.testing.assert_allclose(test["face"][2], E_open + E_brow - V, atol=1e-4)
    np.testing.assert_array_equal(test["sequence"], [2, 2, 2])
    rep = json.loads((out / "import_report.json").read_text())
    assert rep["expression_mandible"]["residual_mm_max"] < 1e-4
    assert "mandible_track_vertices" in rep["expression_mandible"]["tracked_from"]
    assert rep["lip_mask"]["from"] == "capture.yaml" and meta["lip_mask"].sum() == rep["lip_mask"]["n_vertices"]


def _edit(f, **changes):
    spec = json.loads((f / "capture.yaml").read_text())
    spec.update(changes)
    (f / "capture.yaml").write_text(json.dumps(spec))


@pytest.mark.parametrize("case", ["topology", "mixed_units", "units", "missing_key", "missing_expression",
                                  "bone_outside", "unknown_key", "weights_shape"])  # fmt: skip
def test_bad_capture_folders_fail_with_one_sentence_and_write_nothing(tmp_path, case):
    import trimesh

    f, V, F, *_ = _capture_folder(tmp_path)
    if case == "topology":
        s = trimesh.creation.icosphere(subdivisions=2, radius=100.0)
        _write_obj(f / "expr" / "browUp.obj", s.vertices, s.faces)
        name = "browUp.obj"
    elif case == "mixed_units":
        _write_obj(f / "expr" / "browUp.obj", V / 10.0, F)
        name = "browUp.obj"
    elif case == "units":
        _edit(f, units="m")
        name = "neutral.obj"
    elif case == "missing_key":
        spec = json.loads((f / "capture.yaml").read_text())
        del spec["skull"]
        (f / "capture.yaml").write_text(json.dumps(spec))
        name = "capture.yaml"
    elif case == "missing_expression":
        _edit(f, expression_names=["jawOpen", "smile"])
        name = "capture.yaml"
    elif case == "bone_outside":
        s = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
        _write_obj(f / "mandible.obj", np.asarray(s.vertices) + [0, 0, 300.0], s.faces)
        name = "mandible.obj"
    elif case == "unknown_key":
        _edit(f, lipmask="lips.txt")
        name = "capture.yaml"
    else:
        save_npz(f / "perf" / "test.npz", {"weights": np.ones((3, 5))})
        name = "test.npz"
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["import-capture", "--folder", str(f), "--out-capture", str(out), "--no-progress"])
    assert res.exit_code == 1, res.output
    assert name in res.output, res.output
    assert not out.exists() or not any(out.iterdir())


def test_read_capture_folder_without_capture_yaml(tmp_path):
    with pytest.raises(InputError, match="capture.yaml"):
        ci.read_capture_folder(tmp_path)


# ------------------------------------------------------------------------------------------- ICT-FaceKit


@pytest.mark.skipif(not (ICT.is_dir() and BONES.is_dir() and LIVELINK.is_dir()),
                    reason=f"shared ICT-FaceKit / ArtiSynth bones / Live Link data absent under {DATA}")  # fmt: skip
def test_an_ict_identity_with_fitted_bones(tmp_path):
    from physface.ict import ICTConfig, build_ict_capture

    recs = sorted(LIVELINK.glob("*.csv.gz"))[:2]
    cap = build_ict_capture(ICT, BONES, [1.0, -1.0, 0.5], recs, ICTConfig(max_frames_per_recording=8), name="ict")
    r = cap.report
    print(json.dumps({k: r[k] for k in ("bones", "jaw_hinge", "lip_mask")}, indent=1))
    assert len(cap.expression_names) == 53 and cap.expressions_face.shape[1:] == (14062, 3)
    # the lower teeth move rigidly: the FaceKit's mandible per expression to well under 0.5 mm
    assert r["expression_mandible"]["residual_mm_max"] < 0.5
    assert r["jaw_hinge"]["expression"] == "jawOpen" and 20 < r["jaw_hinge"]["angle_deg"] < 30
    # bones: none outside the head; the face's tissue over them as on the generic head, within 1 mm
    assert r["bones"]["identity_fit"]["outside_after"] == 0 and r["bones"]["generic_fit"]["outside_after"] == 0
    th = r["bones"]["face_tissue_median_mm"]
    assert abs(th["identity"] - th["generic"]) < 1.0, th
    assert not ci.lip_mask_intersects(cap.face[0], cap.face[1], cap.lip_mask) and cap.lip_mask.sum() > 100
    assert len(cap.splits["train"][0]) == 8 and len(cap.splits["test"][0]) == 8
    # the recordings come back exactly: projecting the imported frames onto the imported expressions
    from physface.blendshapes import ProjectConfig, project_frames
    from physface.ict import recording_weights

    W = recording_weights(recs[:1], cap.expression_names, 10.0, 8)[0]
    face, _, seq = cap.splits["train"]
    p = project_frames(cap.face[0], cap.expressions_face, face, seq, ProjectConfig())
    assert np.abs(p.weights - W).max() < 1e-9


def test_quiet_and_verbose(tmp_path):
    """Default: the one-line summary, no INFO lines; -q: nothing on success; -v: the stages' INFO lines."""
    f, *_ = _capture_folder(tmp_path)
    runs = {}
    for flag in ("", "-q", "-v"):
        out = tmp_path / f"out{flag}"
        args = ["import-capture", "--folder", str(f), "--out-capture", str(out), "--no-progress"]
        args += [flag] if flag else []
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 0, res.output
        runs[flag] = res.output
    assert "2 expressions" in runs[""] and "INFO" not in runs[""]
    assert runs["-q"] == ""
    assert "INFO" in runs["-v"] and "2 expressions" in runs["-v"]


def test_an_ict_basis_of_chosen_and_summed_expressions():
    from physface.ict import FaceKit, capture_basis

    rng = np.random.default_rng(1)
    E = rng.normal(size=(3, 5, 3))
    kit = FaceKit(np.zeros((5, 3)), np.zeros((0, 3), int), np.zeros((0, 5, 3)), ["jawOpen", "press_L", "press_R"], E)
    names, D = capture_basis(kit, ["press=press_L+press_R", "jawOpen"])
    assert names == ["press", "jawOpen"]
    np.testing.assert_allclose(D, [E[1] + E[2], E[0]])
    assert capture_basis(kit, None)[0] == kit.expression_names
    with pytest.raises(InputError, match="press_M"):
        capture_basis(kit, ["press=press_L+press_M"])

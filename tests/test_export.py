"""Exports: OBJ sequence and OpenEXR vertex-animation texture round-trip; the PNG strip renders."""

from __future__ import annotations

import json

import numpy as np
from conftest import box_surface
from physface.export import read_vertex_animation, render_strip, write_obj_sequence, write_vertex_animation
from physface.io import load_surface


def _animation(T=4):
    V, F = box_surface((10.0, 8.0, 6.0))
    t = np.linspace(0, 1, T)[:, None, None]
    return V, F, V[None] + t * np.array([0.5, -1.0, 2.0]) * V[None] / 10.0


def test_vertex_animation_texture_round_trips_the_offsets(tmp_path):
    V, F, frames = _animation()
    meta = write_vertex_animation(tmp_path / "anim.exr", frames, V, fps=60)
    off = read_vertex_animation(tmp_path / "anim.exr")
    assert off.shape == (4, len(V), 3) and off.dtype == np.float32
    np.testing.assert_allclose(off, frames - V[None], atol=1e-6)
    side = json.loads((tmp_path / "anim.exr.json").read_text())
    assert side == meta and side["frames"] == 4 and side["units"] == "mm" and side["fps"] == 60


def test_obj_sequence_and_png_strip(tmp_path):
    V, F, frames = _animation()
    paths = write_obj_sequence(tmp_path / "obj", frames, F)
    assert len(paths) == 4
    Vr, Fr = load_surface(paths[2])
    np.testing.assert_allclose(Vr, frames[2], atol=1e-5)
    np.testing.assert_array_equal(Fr, F)
    render_strip(tmp_path / "strip.png", frames, F, count=3, size=96)
    png = (tmp_path / "strip.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000


def test_usd_point_cache_round_trips_the_face_and_the_mandible_motion(tmp_path):
    """Read back with pxr alone: the points per time code, mm units, Y up, the frame rate, the topology, and the
    mandible's world points (USD's row-vector transform applied to the rest bone) equal to jaw @ rest."""
    import pytest
    from physface.export import read_usd_points, write_usd
    from pxr import Usd, UsdGeom

    V, F, frames = _animation(T=5)
    a = np.linspace(0.0, 0.3, 5)  # the jaw opens about x through a hinge at (0, 2, -3), and slides forward
    jaw = np.tile(np.eye(4), (5, 1, 1))
    jaw[:, 1, 1], jaw[:, 1, 2], jaw[:, 2, 1], jaw[:, 2, 2] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    hinge = np.array([0.0, 2.0, -3.0])
    jaw[:, :3, 3] = hinge - np.einsum("tij,j->ti", jaw[:, :3, :3], hinge) + np.array([0.0, 0.0, 1.0]) * a[:, None]
    bone_v, bone_f = box_surface((4.0, 2.0, 3.0), corner=(-2.0, -4.0, -1.0))
    write_usd(tmp_path / "anim.usdc", frames, F, fps=24.0, jaw=jaw, mandible=(bone_v, bone_f))
    stage = Usd.Stage.Open(str(tmp_path / "anim.usdc"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.001) and UsdGeom.GetStageUpAxis(stage) == "Y"
    assert stage.GetTimeCodesPerSecond() == 24.0 and (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 4)
    face = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Face"))
    assert list(face.GetFaceVertexCountsAttr().Get()) == [3] * len(F)
    assert np.array_equal(np.asarray(face.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), F)
    for t in range(5):
        np.testing.assert_allclose(np.asarray(face.GetPointsAttr().Get(Usd.TimeCode(t))), frames[t], atol=1e-5)
    bone = stage.GetPrimAtPath("/Root/Mandible/Bone")
    rest = np.asarray(UsdGeom.Mesh(bone).GetPointsAttr().Get(), np.float64)
    np.testing.assert_allclose(rest, bone_v, atol=1e-5)
    for t in (0, 2, 4):
        M = np.asarray(UsdGeom.Xformable(bone).ComputeLocalToWorldTransform(Usd.TimeCode(t)))
        world = np.c_[rest, np.ones(len(rest))] @ M  # USD: row vectors
        np.testing.assert_allclose(world[:, :3], bone_v @ jaw[t, :3, :3].T + jaw[t, :3, 3], atol=1e-4)
    back, jaw_back, fps = read_usd_points(tmp_path / "anim.usdc")
    np.testing.assert_allclose(back, frames, atol=1e-5)
    np.testing.assert_allclose(jaw_back, jaw, atol=1e-9)
    assert fps == 24.0 and not list(tmp_path.glob(".anim*"))  # no temporary left


def test_render_video_writes_an_mp4_of_every_frame_and_refuses_mismatched_input(tmp_path):
    """capture | linear rig | model | model + IPC and a lip close-up row: the MP4 decodes to T frames of 4 x 2
    panels, moving frames differ, the rig panel is the expressions blended by the weights; a reference of another
    vertex count is an error naming its file, and nothing is written."""
    import imageio.v3 as iio
    from click.testing import CliRunner
    from physface.blendshapes import linear_rig
    from physface.cli import main
    from physface.io import save_npz

    V, F, frames = _animation(T=6)
    E = np.stack([V + [1.0, 0.0, 0.0], V * 1.1])
    w = np.linspace(0, 1, 12).reshape(6, 2)
    rig = linear_rig(V, E, w)
    np.testing.assert_allclose(rig[3], V + w[3, 0] * (E[0] - V) + w[3, 1] * (E[1] - V))
    save_npz(tmp_path / "anim.npz", {"face": frames, "faces": F, "neutral": V})
    save_npz(tmp_path / "anim_noipc.npz", {"face": frames + 0.1, "faces": F, "neutral": V})
    save_npz(tmp_path / "test.npz", {"face": np.concatenate([frames, frames]) + 0.2})
    save_npz(tmp_path / "expr.npz", {"face": E})
    save_npz(tmp_path / "w.npz", {"test_weights": w})
    save_npz(tmp_path / "meta.npz", {"lip_mask": V[:, 1] < 1.0})
    args = ["render-video", "--anim", str(tmp_path / "anim.npz"), "--reference", str(tmp_path / "test.npz"),
            "--expressions", str(tmp_path / "expr.npz"), "--weights", str(tmp_path / "w.npz"),
            "--meta", str(tmp_path / "meta.npz"), "--fps", "6", "--panel-px", "96"]  # fmt: skip
    r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "v.mp4")])
    assert r.exit_code == 0, r.output
    video = iio.imread(tmp_path / "v.mp4")
    assert video.shape == (6, 2 * 96, 4 * 96, 3)
    assert np.abs(video[0].astype(int) - video[-1].astype(int)).mean() > 0.5  # the face moves
    info = json.loads((tmp_path / "v.mp4.json").read_text())
    assert info["panels"] == ["capture", "linear rig", "model", "model + IPC"] and info["frames"] == 6
    save_npz(tmp_path / "bad.npz", {"face": np.zeros((6, len(V) + 1, 3))})
    r = CliRunner().invoke(main, ["render-video", "--anim", str(tmp_path / "anim.npz"), "--reference",
                                  str(tmp_path / "bad.npz"), "--out", str(tmp_path / "bad.mp4")])  # fmt: skip
    assert r.exit_code == 1 and "bad.npz" in r.output and not (tmp_path / "bad.mp4").exists()

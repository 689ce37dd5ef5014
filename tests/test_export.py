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

"""Effect numbers on hand-built motions with known answers: lip sliding, paralysis ratios, chin-to-bone distance."""

from __future__ import annotations

import numpy as np
from conftest import box_surface
from physface.effects import lip_sliding, osteotomy_effect, paralysis_effect


def _lips(gap=0.5, n=6):
    """Two parallel square grids (lower at z=0, upper at z=gap) as one triangle surface."""
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2).astype(float)
    tri = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            tri += [[a, b, c], [a, c, d]]
    tri = np.array(tri)
    lower = np.c_[g, np.zeros(len(g))]
    upper = np.c_[g, np.full(len(g), gap)]
    V = np.concatenate([lower, upper])
    F = np.concatenate([tri, tri[:, ::-1] + len(g)])
    lo = np.arange(len(V)) < len(g)
    return V, F, ~lo, lo


def test_lip_sliding_measures_tangential_motion_only():
    V, F, up, lo = _lips()
    T = 4
    slide = np.stack([V + np.where(up[:, None], [0.3 * t, 0.0, 0.0], 0.0) for t in range(T)])
    press = np.stack([V + np.where(up[:, None], [0.0, 0.0, -0.1 * t], 0.0) for t in range(T)])
    together = np.stack([V + [0.3 * t, 0.2 * t, 0.0] for t in range(T)])
    s = lip_sliding(slide, F, up, lo, contact_mm=1.0)
    assert abs(s["sliding_mm_per_frame"] - 0.3) < 1e-9 and s["contact_vertex_frames"] > 0
    assert lip_sliding(press, F, up, lo, contact_mm=1.0)["sliding_mm_per_frame"] < 1e-9
    assert lip_sliding(together, F, up, lo, contact_mm=1.0)["sliding_mm_per_frame"] < 1e-9
    assert lip_sliding(slide, F, up, lo, contact_mm=0.4)["contact_vertex_frames"] == 0


def test_paralysis_ratios():
    neutral = np.zeros((4, 3))
    ref = np.ones((2, 4, 3))
    para = ref.copy()
    para[:, :2] *= 0.25
    mask = np.array([True, True, False, False])
    e = paralysis_effect(para, ref, neutral, mask)
    assert abs(e["paralysed_ratio"] - 0.25) < 1e-12 and abs(e["healthy_ratio"] - 1.0) < 1e-12


def test_chin_following_the_scaled_bone_keeps_its_distance():
    V, F = box_surface((20.0, 20.0, 10.0), corner=(-10.0, -10.0, -10.0))  # top face at z = 0
    x, y = np.meshgrid(np.linspace(-4, 4, 5), np.linspace(-4, 4, 5))
    chin = np.c_[x.ravel(), y.ravel(), np.full(x.size, 3.0)]  # 3 mm above the bone
    about, scale = np.array([0.0, 0.0, -10.0]), 1.2
    jaw = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    jaw[1, :3, 3] = [0.0, 1.0, 0.0]  # the jaw moves in frame 1: both runs pose their bone with it
    ref = np.stack([chin + jaw[t, :3, 3] for t in range(2)])
    closest = chin - [0, 0, 3.0]
    follow = ref + (scale - 1) * (closest - about)  # the chin moved with the bone point under it
    e = osteotomy_effect(follow, ref, jaw, jaw, (V, F), scale, about, chin, chin_mm=5.0)
    assert e["chin_vertices"] == 25 and abs(e["distance_original_mm"] - 3.0) < 1e-9
    assert e["distance_change_mm"] < 1e-9 and abs(e["follow_ratio"] - 1.0) < 1e-9
    assert abs(e["bone_shift_mm"] - np.linalg.norm((scale - 1) * (closest - about), axis=1).mean()) < 1e-9
    stay = osteotomy_effect(ref, ref, jaw, jaw, (V, F), scale, about, chin, chin_mm=5.0)
    assert stay["follow_ratio"] == 0.0 and abs(stay["distance_change_mm"] - 2.0) < 1e-9  # top face rose 0.2*10


def test_the_summary_table_has_a_row_per_identity_and_task_with_the_whole_face_counts():
    import csv
    import io

    from physface.effects import SUMMARY_COLUMNS, summary_csv

    run = lambda n, s: {"frames": 10, "intersecting_frames": n, "seconds_per_frame": s,  # noqa: E731
                        "intersecting_regions": {"lips": 0, "skin": n, "lips_skin": 0}}  # fmt: skip
    summary = {"id0": {"capture_intersecting_frames": 2,
                       "reconstruct": {"noipc": run(3, 0.5), "ipc": {**run(0, 1.5), "min_distance_mm": 0.1,
                                                                     "unconverged_frames": 0}},
                       "press": {"noipc": run(7, 0.4), "ipc": run(0, 2.0)}}}  # fmt: skip
    rows = list(csv.DictReader(io.StringIO(summary_csv(summary))))
    assert [(r["identity"], r["task"]) for r in rows] == [("id0", "reconstruct"), ("id0", "press")]
    assert list(rows[0]) == list(SUMMARY_COLUMNS)
    assert rows[0]["capture_intersecting_frames"] == "2" and rows[1]["capture_intersecting_frames"] == ""
    assert rows[1]["noipc_intersecting_frames"] == "7" and rows[1]["noipc_skin"] == "7" and rows[1]["ipc_skin"] == "0"
    assert float(rows[0]["ipc_seconds_per_frame"]) == 1.5 and rows[0]["ipc_min_distance_mm"] == "0.1"

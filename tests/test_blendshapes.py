"""Blendshape projection: known weights recovered, lsq_linear agreement, smoothness, rig error, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from physface.blendshapes import ProjectConfig, blendshape_basis, project_frames, sequence_pairs, solve_box_qp
from physface.cli import main
from physface.io import load_npz, save_npz
from scipy.optimize import lsq_linear


def make_capture(V=40, K=6, T=120, n_seq=3, noise=0.0, seed=0):
    """Neutral (V,3), expressions (K,V,3), frames (T,V,3) = neutral + deltas @ w_true (+ noise), w_true, sequence."""
    rng = np.random.default_rng(seed)
    neutral = rng.normal(size=(V, 3)) * 10.0
    expr = neutral + rng.normal(size=(K, V, 3)) * 2.0
    # smooth curves per sequence, clipped so that many weights sit exactly at 0 or 1
    t = np.linspace(0, 1, T)[:, None]
    w = (0.5 + 0.8 * np.sin(2 * np.pi * (t * rng.uniform(1, 3, K) + rng.uniform(0, 1, K)))).clip(0, 1)
    frames = neutral + np.einsum("tk,kvc->tvc", w, expr - neutral) + noise * rng.normal(size=(T, V, 3))
    sequence = np.repeat(np.arange(n_seq), -(-T // n_seq))[:T]
    return neutral, expr, frames, w, sequence


def reference_weights(neutral, expr, frames, smoothness=0.0, sequence=None):
    """Per-frame scipy lsq_linear (bounds [0,1]); with smoothness, one stacked problem over all frames."""
    V = neutral.shape[0]
    D = blendshape_basis(neutral, expr) / np.sqrt(V)
    Y = (frames - neutral).reshape(len(frames), -1) / np.sqrt(V)
    if smoothness == 0:
        return np.array([lsq_linear(D, y, bounds=(0, 1), method="bvls", tol=1e-15).x for y in Y])
    T, K = len(frames), D.shape[1]
    A = np.kron(np.eye(T), D)
    rows = []
    for p in sequence_pairs(sequence):
        r = np.zeros((K, T * K))
        r[:, p * K : (p + 1) * K] = -np.eye(K)
        r[:, (p + 1) * K : (p + 2) * K] = np.eye(K)
        rows.append(np.sqrt(smoothness) * r)
    A = np.vstack([A] + rows)
    b = np.concatenate([Y.ravel(), np.zeros(len(rows) * K)])
    return lsq_linear(A, b, bounds=(0, 1), method="bvls", tol=1e-15).x.reshape(T, K)


def test_noise_free_frames_give_the_true_weights():
    neutral, expr, frames, w, seq = make_capture()
    assert ((w == 0) | (w == 1)).mean() > 0.2  # the bounds are active
    proj = project_frames(neutral, expr, frames, seq, ProjectConfig())
    print(f"noise-free: {proj.iterations} iterations, max weight error {np.abs(proj.weights - w).max():.2e}")
    assert np.abs(proj.weights - w).max() < 1e-8
    assert proj.residual_mm.max() < 1e-8
    assert proj.weights.min() >= 0 and proj.weights.max() <= 1


def test_noisy_frames_match_lsq_linear_and_rig_error_is_the_residual_mean():
    neutral, expr, frames, w, seq = make_capture(noise=0.5)
    proj = project_frames(neutral, expr, frames, seq, ProjectConfig())
    ref = reference_weights(neutral, expr, frames)
    err = np.abs(proj.weights - ref).max()
    print(f"noisy: {proj.iterations} iterations, |w - lsq_linear| {err:.2e}, rig error {proj.rig_error_mm:.4f} mm")
    assert err < 1e-6
    # the residual is the mean per-vertex distance to the reconstruction, and the rig error its mean
    recon = neutral + np.einsum("tk,kvc->tvc", proj.weights, expr - neutral)
    assert np.allclose(proj.residual_mm, np.linalg.norm(frames - recon, axis=2).mean(axis=1), atol=1e-12)
    assert proj.rig_error_mm == pytest.approx(proj.residual_mm.mean(), abs=1e-14)
    # noise of sigma 0.5 mm per coordinate: the mean distance is about sigma * sqrt(8/pi) ~ 0.8 mm, a bit less
    # since K degrees of freedom absorb some of it
    assert 0.6 < proj.rig_error_mm < 0.8


def test_smoothness_matches_the_stacked_reference_and_smooths():
    # heavy noise (3 mm per coordinate) on slowly varying curves: the plain fit is rough, smoothing helps
    neutral, expr, frames, w, seq = make_capture(V=20, K=4, T=80, n_seq=2, noise=3.0, seed=1)
    plain = project_frames(neutral, expr, frames, seq, ProjectConfig())
    smooth = project_frames(neutral, expr, frames, seq, ProjectConfig(smoothness=10.0))
    ref = reference_weights(neutral, expr, frames, smoothness=10.0, sequence=seq)
    assert np.abs(smooth.weights - ref).max() < 1e-6

    def roughness(W):
        p = sequence_pairs(seq)
        return float(np.square(W[p + 1] - W[p]).sum())

    r0, r1 = roughness(plain.weights), roughness(smooth.weights)
    print(f"roughness sum ||w_t+1 - w_t||^2: {r0:.4f} -> {r1:.4f}; rig error {plain.rig_error_mm:.4f} -> "
          f"{smooth.rig_error_mm:.4f} mm")  # fmt: skip
    assert r1 < 0.5 * r0  # measured: 14.06 -> 3.50 (the true curves: 2.62)
    e0, e1 = np.abs(plain.weights - w).mean(), np.abs(smooth.weights - w).mean()
    print(f"mean |w - w_true|: {e0:.4f} -> {e1:.4f}")
    assert e1 < 0.8 * e0  # measured: 0.106 -> 0.073
    assert smooth.rig_error_mm >= plain.rig_error_mm - 1e-12  # the plain fit is the best per frame


def test_smoothness_does_not_cross_sequences():
    # two sequences, constant targets 0 and 1: with no link between them both are fitted exactly
    G = np.eye(1)
    B = np.array([[0.0], [0.0], [1.0], [1.0]])
    seq = np.array([5, 5, 7, 7])
    W, _, _ = solve_box_qp(G, B, sequence_pairs(seq), smoothness=10.0, tol=1e-13)
    assert np.allclose(W.ravel(), [0, 0, 1, 1], atol=1e-10)
    # one sequence: the jump is smoothed
    W, _, _ = solve_box_qp(G, B, sequence_pairs(np.zeros(4)), smoothness=10.0, tol=1e-13)
    assert 0.3 < W[1, 0] < 0.5 and 0.5 < W[2, 0] < 0.7


def test_many_frames_are_solved_together_quickly():
    neutral, expr, frames, w, seq = make_capture(V=30, K=20, T=3000, n_seq=6, noise=0.2, seed=2)
    proj = project_frames(neutral, expr, frames, seq, ProjectConfig(smoothness=0.1))
    print(f"T=3000 K=20: {proj.iterations} iterations, {proj.seconds:.3f} s")
    assert proj.seconds < 10


# ----------------------------------------------------------------------------------------------------
# the CLI


def write_capture(tmp_path, neutral, expr, frames, seq, names=None):
    cap = tmp_path / "capture"
    save_npz(cap / "face.npz", {"vertices": neutral, "faces": np.array([[0, 1, 2]])})
    save_npz(cap / "expressions.npz", {"face": expr, "mandible": np.tile(np.eye(4), (len(expr), 1, 1))})
    half = len(frames) // 2
    for split, sl in (("train", slice(0, half)), ("test", slice(half, None))):
        save_npz(cap / f"{split}.npz", {"face": frames[sl], "sequence": seq[sl],
                                        "mandible": np.tile(np.eye(4), (len(frames[sl]), 1, 1))})  # fmt: skip
    k = len(expr)
    save_npz(cap / "meta.npz", {"expression_names": np.array(names or [f"e{i}" for i in range(k)])})
    return cap


def cli_args(cap, out, *extra):
    return ["project-blendshapes", "--face", str(cap / "face.npz"), "--expressions", str(cap / "expressions.npz"),
            "--train", str(cap / "train.npz"), "--test", str(cap / "test.npz"), "--meta", str(cap / "meta.npz"),
            "--out-weights", str(out), "--no-progress", *extra]  # fmt: skip


def test_cli_writes_the_weights(tmp_path):
    neutral, expr, frames, w, seq = make_capture(noise=0.1)
    cap = write_capture(tmp_path, neutral, expr, frames, seq)
    out = tmp_path / "project_blendshapes" / "weights.npz"
    rep = tmp_path / "project_blendshapes" / "report.json"
    res = CliRunner().invoke(main, cli_args(cap, out, "--out-report", str(rep), "--config", '{"smoothness": 0.01}'))
    assert res.exit_code == 0, res.output
    d = load_npz(out)
    half = len(frames) // 2
    assert d["train_weights"].shape == (half, 6) and d["test_weights"].shape == (len(frames) - half, 6)
    assert np.array_equal(d["test_sequence"], seq[half:])
    assert d["train_rig_error_mm"] == pytest.approx(d["train_residual_mm"].mean())
    assert list(d["expression_names"]) == [f"e{i}" for i in range(6)]
    report = json.loads(rep.read_text())
    assert report["splits"]["test"]["rig_error_mm"] == pytest.approx(float(d["test_rig_error_mm"]))
    assert report["config"]["smoothness"] == 0.01


def test_cli_without_test_projects_the_train_split_alone_to_the_same_weights(tmp_path):
    """The workflow's train_weights.npz (no --test) holds the train split of weights.npz, bit for bit."""
    neutral, expr, frames, w, seq = make_capture(noise=0.1)
    cap = write_capture(tmp_path, neutral, expr, frames, seq)
    both, alone = tmp_path / "weights.npz", tmp_path / "train_weights.npz"
    smooth = ("--config", '{"smoothness": 0.01}')
    assert CliRunner().invoke(main, cli_args(cap, both, *smooth)).exit_code == 0
    args = [a for a in cli_args(cap, alone, *smooth) if a != "--test" and a != str(cap / "test.npz")]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    d, ref = load_npz(alone), load_npz(both)
    assert set(d) == {k for k in ref if not k.startswith("test_")} and "train_weights" in d
    for k in d:
        assert np.array_equal(d[k], ref[k]), k
    assert "rig error train" in res.output and ", test" not in res.output


@pytest.mark.parametrize("case", ["vertex_mismatch", "k_mismatch", "nan_frames", "empty", "bad_config"])
def test_cli_refuses_bad_input(tmp_path, case):
    neutral, expr, frames, w, seq = make_capture()
    names = None
    bad_file = None
    if case == "vertex_mismatch":
        frames = frames[:, :-1]
        bad_file = "train.npz"
    elif case == "k_mismatch":
        names = ["a", "b", "c"]
        bad_file = "meta.npz"
    elif case == "nan_frames":
        frames = frames.copy()
        frames[[3, 7], 2, 1] = np.nan
        bad_file = "train.npz"
    cap = write_capture(tmp_path, neutral, expr, frames, seq, names)
    if case == "empty":
        save_npz(cap / "test.npz", {"face": np.zeros((0, len(neutral), 3)), "sequence": np.zeros(0, np.int64)})
        bad_file = "test.npz"
    out = tmp_path / "out" / "weights.npz"
    extra = ["--config", '{"smoothnes": 1}'] if case == "bad_config" else []
    res = CliRunner().invoke(main, cli_args(cap, out, *extra))
    print(res.output)
    assert res.exit_code != 0
    assert not out.exists() and not (out.parent.exists() and any(out.parent.iterdir()))
    if bad_file:
        assert bad_file in res.output
    if case == "nan_frames":
        assert "frame(s) 3, 7" in res.output
    if case == "bad_config":
        assert "smoothnes" in res.output

"""Mapping pre-training (Eq. 2): Jacobian vs finite differences, a known smooth deformation, a rigid motion,
save/reload, determinism, bad input, and one ICT-FaceKit identity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import box_surface
from physface.cli import main
from physface.io import InputError, save_npz
from physface.mapping import (
    MappingConfig,
    MappingMLP,
    elastic_residual,
    fit_mapping,
    load_mapping,
    mapping_jacobian,
    reverse_jacobian,
)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
ICT = DATA / "ict_facekit" / "FaceXModel"
CENTER = np.array([10.0, 10.0, 10.0])

torch.set_num_threads(1)  # two threads on a busy 2-core machine are several times slower than one


def fine_box(extents, corner, levels=3):
    """A closed box surface [mm] subdivided 1-to-4 ``levels`` times (386 vertices for 3)."""
    import trimesh

    V, F = box_surface(extents, corner)
    for _ in range(levels):
        V, F = trimesh.remesh.subdivide(V, F)
    return np.asarray(V, np.float64), np.asarray(F, np.int64)


def rotation_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def smooth_deformation(X):
    """An affine map (stretch up to 8 %, shear) plus a bend of up to 1 mm on the 20 mm box [mm -> mm]."""
    A = np.array([[1.08, 0.05, 0.0], [0.0, 0.95, 0.03], [0.02, 0.0, 1.02]])
    Y = (X - CENTER) @ A.T + CENTER + np.array([1.0, 2.0, 3.0])
    Y[:, 2] += 0.01 * (X[:, 0] - CENTER[0]) ** 2
    return Y


def rigid_motion(X):
    return (X - CENTER) @ rotation_z(0.3).T + CENTER + np.array([1.0, 2.0, 3.0])


FACE = fine_box((20.0, 20.0, 20.0), (0.0, 0.0, 0.0))  # the "face": a 20 mm box
BONE = fine_box((8.0, 8.0, 8.0), (6.0, 6.0, 6.0))  # the "skull": an inner 8 mm box
CFG = MappingConfig(steps=300, n_samples=512, eval_samples=4000, log_every=100)


def train(deform, config=CFG, seed=0):
    surfaces = {"face": FACE, "skull": BONE}
    template = {"face": deform(FACE[0]), "skull": deform(BONE[0])}
    return fit_mapping(surfaces, template, config, seed=seed)


@pytest.fixture(scope="module")
def smooth_fit():
    return train(smooth_deformation)


@pytest.mark.parametrize("activation", ["silu", "tanh", "softplus"])
@pytest.mark.parametrize("depth", [0, 1, 2])
def test_jacobian_matches_finite_differences(activation, depth):
    torch.manual_seed(3)
    phi = MappingMLP(CENTER, 10.0, width=16, depth=depth, activation=activation).double()
    for p in phi.parameters():  # a non-trivial map (the zero-initialised last layers would give J = I)
        torch.nn.init.normal_(p, std=0.5)
    x = torch.as_tensor(np.random.default_rng(0).uniform(0, 20, size=(5, 3)))
    J = mapping_jacobian(phi, x)
    eps = 1e-6
    fd = torch.stack([(phi(x + eps * e) - phi(x - eps * e)) / (2 * eps) for e in torch.eye(3, dtype=x.dtype)], dim=2)
    assert (J - torch.eye(3, dtype=x.dtype)).abs().max() > 0.1
    assert torch.allclose(J, fd, atol=1e-8), (J - fd).abs().max()
    assert not J.requires_grad
    # the forward-carried Jacobian is the reverse passes' to rounding
    assert torch.allclose(J, reverse_jacobian(phi, x), atol=1e-12, rtol=0)
    # differentiable with respect to the parameters when asked
    Jg = mapping_jacobian(phi, x, create_graph=True)
    Jg.sum().backward()
    assert phi.mlp[0].weight.grad is not None and phi.mlp[0].weight.grad.abs().sum() > 0


def test_forward_jacobian_gives_the_double_backward_gradient():
    """The elastic term's parameter gradient through the forward-carried Jacobian equals the one through the
    three reverse passes (the former double backward), parameter by parameter."""
    torch.manual_seed(4)
    phi = MappingMLP(CENTER, 10.0, width=16, depth=3).double()
    for p in phi.parameters():
        torch.nn.init.normal_(p, std=0.4)
    x = torch.as_tensor(np.random.default_rng(1).uniform(0, 20, size=(64, 3)))
    grads = []
    for jac in (mapping_jacobian, reverse_jacobian):
        phi.zero_grad()
        elastic_residual(jac(phi, x, create_graph=True)).mean().backward()
        grads.append({n: p.grad.clone() for n, p in phi.named_parameters() if p.grad is not None})
    # every parameter but the last layer's bias (a constant offset) moves the Jacobian
    assert set(grads[0]) == set(grads[1]) == {n for n, _ in phi.named_parameters()} - {"mlp.6.bias"}
    for n, g in grads[0].items():
        assert g.abs().max() > 0, n
        assert torch.allclose(g, grads[1][n], atol=1e-12, rtol=1e-9), (n, (g - grads[1][n]).abs().max())


def test_smooth_deformation_is_learned_without_folds(smooth_fit):
    phi, meta, rep = smooth_fit
    print(f"smooth deformation: face {rep['face_error_mm']}, bone {rep['bone_error_mm']}, elastic "
          f"{rep['elastic_residual_mean']:.4f}, folds {rep['fold_fraction']}, {rep['seconds']:.1f} s")  # fmt: skip
    assert rep["before_training"]["face_error_mm"]["mean"] > 3.0
    # measured (300 steps): face mean 0.009 / max 0.05 mm, bone mean 0.002 / max 0.003 mm
    assert rep["face_error_mm"]["max"] < 0.3 and rep["bone_error_mm"]["max"] < 0.3
    assert rep["face_error_mm"]["mean"] < 0.05
    assert rep["fold_fraction"] == 0.0 and rep["det_min"] > 0.5
    # the stretch is real: the elastic residual stays near that of the affine part, ||A - polar(A)||_F ~ 0.13
    assert 0.05 < rep["elastic_residual_mean"] < 0.25
    assert meta["normalization"]["scale_mm"] == pytest.approx(10.0)
    assert meta["normalization"]["center_mm"] == pytest.approx(list(CENTER))


def test_rigid_motion_gives_near_zero_elastic_residual():
    phi, meta, rep = train(rigid_motion)
    print(f"rigid: face {rep['face_error_mm']}, elastic {rep['elastic_residual_mean']:.2e} "
          f"(max {rep['elastic_residual_max']:.2e}), {rep['seconds']:.1f} s")  # fmt: skip
    # measured: face mean 0.005 / max 0.026 mm, elastic mean 1.2e-3, max 5.8e-3
    assert rep["face_error_mm"]["max"] < 0.1
    assert rep["elastic_residual_mean"] < 5e-3
    assert rep["fold_fraction"] == 0.0
    # the Jacobian is the rotation
    x = torch.as_tensor(np.random.default_rng(1).uniform(2, 18, size=(50, 3)), dtype=torch.float32)
    J = mapping_jacobian(phi, x).double().numpy()
    assert np.abs(J - rotation_z(0.3)).max() < 0.02


def test_same_seed_same_model_on_cpu():
    cfg = MappingConfig(steps=20, n_samples=128, eval_samples=500)
    a, _, ra = train(smooth_deformation, cfg, seed=7)
    b, _, rb = train(smooth_deformation, cfg, seed=7)
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    assert ra["face_error_mm"] == rb["face_error_mm"]


# ----------------------------------------------------------------------------------------------------
# the CLI


def write_identity(tmp_path, template_face=None, bone=True):
    cap = tmp_path / "capture"
    save_npz(cap / "face.npz", {"vertices": FACE[0], "faces": FACE[1]})
    save_npz(cap / "skull.npz", {"vertices": BONE[0], "faces": BONE[1]})
    tf = smooth_deformation(FACE[0]) if template_face is None else template_face
    tpl = {"face_vertices": tf, "jaw_origin": np.zeros(3), "jaw_axis": np.array([1.0, 0, 0])}
    if bone:
        tpl["skull_vertices"] = smooth_deformation(BONE[0])
    save_npz(cap / "template.npz", tpl)
    return cap


def cli_args(cap, out, *extra):
    return ["pretrain-mapping", "--face", str(cap / "face.npz"), "--skull", str(cap / "skull.npz"),
            "--template", str(cap / "template.npz"), "--out-model", str(out / "mapping.pt"),
            "--out-meta", str(out / "mapping.json"), "--out-report", str(out / "mapping_report.json"),
            "--no-progress", *extra]  # fmt: skip


def test_cli_writes_a_model_that_reloads(tmp_path):
    cap = write_identity(tmp_path)
    out = tmp_path / "pretrain_mapping"
    cfg = json.dumps({"steps": 60, "n_samples": 256, "eval_samples": 1000})
    res = CliRunner().invoke(main, cli_args(cap, out, "--config", cfg, "--seed", "3"))
    assert res.exit_code == 0, res.output
    state = torch.load(out / "mapping.pt", weights_only=True)
    assert "center" in state and "scale" in state
    phi = load_mapping(out / "mapping.pt", out / "mapping.json", device="cpu")
    meta = json.loads((out / "mapping.json").read_text())
    rep = json.loads((out / "mapping_report.json").read_text())
    assert meta["config"]["steps"] == 60 and meta["seed"] == 3 and rep["steps"] == 60
    # the reloaded model reproduces the reported correspondence error exactly
    with torch.no_grad():
        y = phi(torch.as_tensor(FACE[0], dtype=torch.float32)).double().numpy()
    err = np.linalg.norm(y - smooth_deformation(FACE[0]), axis=1)
    assert err.mean() == pytest.approx(rep["face_error_mm"]["mean"], rel=1e-12)
    assert rep["face_error_mm"]["mean"] < rep["before_training"]["face_error_mm"]["mean"] / 3


@pytest.mark.parametrize("case", ["vertex_mismatch", "nan_template", "nan_face", "missing_bone_template"])
def test_cli_refuses_bad_input(tmp_path, case):
    tf = None
    if case == "vertex_mismatch":
        tf = smooth_deformation(FACE[0])[:-3]
    elif case == "nan_template":
        tf = smooth_deformation(FACE[0])
        tf[5, 1] = np.nan
    cap = write_identity(tmp_path, template_face=tf, bone=case != "missing_bone_template")
    if case == "nan_face":
        V = FACE[0].copy()
        V[2, 0] = np.nan
        save_npz(cap / "face.npz", {"vertices": V, "faces": FACE[1]})
    out = tmp_path / "pretrain_mapping"
    res = CliRunner().invoke(main, cli_args(cap, out, "--config", '{"steps": 5}'))
    print(res.output)
    assert res.exit_code == 1
    assert not out.exists() or not any(out.iterdir())
    expected = {"vertex_mismatch": "template.npz", "nan_template": "template.npz", "nan_face": "face.npz",
                "missing_bone_template": "skull_vertices"}[case]  # fmt: skip
    assert expected in res.output
    if case == "vertex_mismatch":
        assert "383 vertices" in res.output and "386" in res.output


def test_library_refuses_mismatch():
    with pytest.raises(InputError, match="vertices"):
        fit_mapping({"face": FACE}, {"face": FACE[0][:10]}, MappingConfig(steps=1))


# ----------------------------------------------------------------------------------------------------
# real data: one ICT-FaceKit identity mapped to the generic neutral


def ict_identity(rng):
    """(face (V,F), canonical face vertices): a sampled ICT identity and the generic neutral, face region, mm."""
    from physface.io import load_surface

    neutral, F = load_surface(ICT / "generic_neutral_mesh.obj", scale=10.0)
    modes = np.stack([load_surface(ICT / f"identity{i:03d}.obj", scale=10.0)[0] - neutral for i in range(10)])
    V = neutral + np.einsum("i,ivc->vc", rng.standard_normal(10), modes)
    n_face = 14062  # face, head/neck, mouth and eye sockets: vertices [0, 14062)
    Ff = F[(F < n_face).all(axis=1)]
    return (V[:n_face], Ff), neutral[:n_face]


@pytest.mark.skipif(not ICT.is_dir(), reason=f"ICT-FaceKit data not found at {ICT} (../shared/data absent)")
def test_ict_identity_maps_to_the_generic_neutral():
    face, canonical = ict_identity(np.random.default_rng(0))
    cfg = MappingConfig(steps=80, n_samples=256, eval_samples=2000, resample_every=20)
    phi, meta, rep = fit_mapping({"face": face}, {"face": canonical}, cfg, seed=0)
    print(
        f"ICT (80 steps): face {rep['face_error_mm']} (before {rep['before_training']['face_error_mm']}), "
        f"elastic {rep['elastic_residual_mean']:.4f}, folds {rep['fold_fraction']}, {rep['seconds']:.1f} s"
    )
    assert rep["bones"] == [] and rep["bone_error_mm"] is None
    assert np.isfinite(rep["elastic_residual_mean"]) and rep["fold_fraction"] == 0.0
    # few steps: the error drops (measured 2.03 -> 1.50 mm after 40 steps, 0.86 after 200; see bench/ict_mapping.py
    # for the default 2000 steps)
    assert rep["face_error_mm"]["mean"] < 0.8 * rep["before_training"]["face_error_mm"]["mean"]

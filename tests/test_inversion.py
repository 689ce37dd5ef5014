"""Shape targeting inverted per frame: A* = S(F) of a fitted lattice, and the simulator returning to that lattice."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import box_surface
from physface.inversion import InversionConfig, fit_lattice, stretch_targets
from physface.lattice import box_lattice
from physface.sim import ShapeTargetingSim, SimConfig
from physface.simulate import BoneAttachment
from physface.voxelize import VoxelizeConfig, voxelize


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_stretch_of_an_affine_deformation_is_its_symmetric_factor(device):
    """x = R S X + t on a 2x1x1 bar: A* = S at every Gauss point, exactly; a clamp counts the points it changes."""
    mesh = box_lattice((2, 1, 1), 2.0)
    R = _rotation([1.0, 2.0, 0.5], 0.7)
    Q = _rotation([0.3, -1.0, 2.0], 0.4)
    S = Q @ np.diag([1.3, 0.8, 1.05]) @ Q.T
    x = mesh.nodes @ (R @ S).T + np.array([3.0, -1.0, 2.0])
    A, clamped = stretch_targets(mesh, torch.as_tensor(x, device=device)[None])
    assert A.shape == (1, 2, 8, 3, 3) and int(clamped.sum()) == 0
    np.testing.assert_allclose(A.cpu().numpy(), np.broadcast_to(S, A.shape), atol=1e-12)
    _, clamped = stretch_targets(mesh, torch.as_tensor(x, device=device)[None], min_stretch=0.85)
    assert int(clamped.sum()) == 16  # every Gauss point has the 0.8 stretch


def test_closed_form_stretch_equals_the_eigendecomposition_near_degenerate_and_clamped(device):
    """polar.right_stretch against sqrt(F^T F) by eigh, on random F with singular values in [0.2, 5], near
    rotations (stretches within 1e-7 of 1), with two equal stretches (where the cubic's roots are least
    conditioned), and exactly a rotation; U^2 = F^T F; the clamped points of stretch_targets by eigh."""
    from physface import polar as pol

    gen = torch.Generator().manual_seed(5)
    n = 3000

    def rot(k):
        return torch.linalg.qr(torch.randn(k, 3, 3, generator=gen, dtype=torch.float64))[0]

    s = torch.exp(torch.empty(n, 3, dtype=torch.float64).uniform_(np.log(0.2), np.log(5.0), generator=gen))
    s[:500] = 1 + 1e-7 * torch.randn(500, 3, generator=gen, dtype=torch.float64)
    s[500:1000, 1] = s[500:1000, 0]
    s[1000:1100] = 1.0
    F = rot(n) @ torch.diag_embed(s) @ rot(n)
    C = F.transpose(-1, -2) @ F
    lam, Q = torch.linalg.eigh(C)
    ref = (Q * lam.clamp_min(0).sqrt()[..., None, :]) @ Q.transpose(-1, -2)
    U, sv = pol.right_stretch(F.permute(1, 2, 0).contiguous().to(device))
    U, sv = U.permute(2, 0, 1).cpu(), sv.T.cpu()
    assert (U - ref).abs().max() < 1e-12 and (U @ U - C).abs().max() < 1e-11 * C.abs().max()
    ref_s = s.sort(-1).values
    apart = torch.ones(n, dtype=torch.bool)
    apart[500:1000] = False
    assert (sv - ref_s)[apart].abs().max() < 1e-10  # random draws: some pairs come close
    assert (sv - ref_s).abs().max() < 1e-6 * ref_s.max()  # two equal: each to sqrt(eps) x the spread, ...
    # ... their sum and product to second order in that
    assert (sv.prod(-1) / s.prod(-1) - 1).abs().max() < 1e-11 and (sv.sum(-1) - s.sum(-1)).abs().max() < 1e-11
    # a bar stretched 6x along x: every Gauss point clamped to 5 there, the other axes untouched
    mesh = box_lattice((2, 1, 1), 2.0)
    x = mesh.nodes * np.array([6.0, 1.0, 0.9])
    A, clamped = stretch_targets(mesh, torch.as_tensor(x, device=device)[None])
    assert int(clamped.sum()) == 16
    np.testing.assert_allclose(A.cpu().numpy(), np.broadcast_to(np.diag([5.0, 1.0, 0.9]), A.shape), atol=1e-12)


@pytest.fixture(scope="module")
def identity(device):
    """A box of tissue on a skull plate, deformed by a known smooth actuation (simulated on ``device``): captured
    faces and jaws."""
    face = box_surface((10.0, 8.0, 6.0))
    skull = box_surface((8.0, 6.0, 1.5), corner=(1.0, 1.0, 0.5))
    mesh, emb, _ = voxelize(face, skull, None, VoxelizeConfig(spacing_mm=2.0))
    bones = BoneAttachment.from_embedding(mesh, emb)
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-9), attachment=bones.W, device=device)
    G = mesh.gauss_points()
    T = 3
    S = np.zeros((T, *G.shape[:2], 3, 3))
    for t in range(T):
        a = 0.15 * (t + 1) / T * np.sin(G[..., 0] / 4.0 + t)
        S[t, ..., 0, 0], S[t, ..., 1, 1], S[t, ..., 2, 2] = a, -a / 2, -a / 2
        S[t, ..., 0, 2] = S[t, ..., 2, 0] = 0.05 * np.cos(G[..., 1] / 3.0 + t)
    A = torch.linalg.matrix_exp(torch.as_tensor(S)).to(device)
    x, _, _ = sim.forward(A, bones.targets(None, T).to(device))
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    faces = np.stack([W @ xt for xt in x.cpu().numpy()])
    return mesh, emb, bones, W, faces, np.broadcast_to(np.eye(4), (T, 4, 4)).copy()


def test_simulating_the_inverted_actuation_returns_to_the_fitted_lattice(identity, device):
    """Fit the lattice to simulated captures, invert (A* = S(F)), simulate A* from rest with the training
    simulator: it lands on the fitted lattice (far below the fit's own distance from the capture), and a stiffer
    face constraint brings the fit closer to the capture. The fit runs on the CPU, the simulations on ``device``."""
    mesh, emb, bones, W, faces, jaws = identity
    errs = {}
    for fw in (1.0, 100.0):
        out = fit_lattice(mesh, W, bones, faces, jaws, cfg=InversionConfig(face_weight=fw, rtol=1e-8))
        errs[fw] = out["face_error_mm"].mean()
        assert out["inverted"].sum() == 0 and out["bone_error_mm"].max() < 1e-2
    assert errs[100.0] < 0.2 * errs[1.0] and errs[100.0] < 0.02
    x_fit = torch.as_tensor(out["x"], device=device)
    A, clamped = stretch_targets(mesh, x_fit)
    assert int(clamped.sum()) == 0
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-10), attachment=bones.W, device=device)
    moved = (x_fit - sim.rest).norm(dim=-1).mean(1)
    # bones exactly where the fit put them: x_fit has zero energy, the simulator returns to it
    x, _, _ = sim.forward(A, sim.embed(sim.W, x_fit))
    assert float(((x - x_fit).norm(dim=-1).mean(1) / moved).max()) < 1e-6
    # the bones' own targets: the fit's small bone error moves the result only as much
    x, _, _ = sim.forward(A, bones.targets(None, len(faces)).to(device))
    gap = (x - x_fit).norm(dim=-1).mean(1)
    assert float((gap / moved).max()) < 3e-3, (gap, moved)


def test_bad_settings_and_shapes_are_refused(identity):
    mesh, emb, bones, W, faces, jaws = identity
    with pytest.raises(ValueError, match="face_weight"):
        InversionConfig.from_dict({"face_weight": 0})
    with pytest.raises(ValueError, match="unknown"):
        InversionConfig.from_dict({"face_wieght": 1})
    with pytest.raises(ValueError, match="jaws"):
        fit_lattice(mesh, W, bones, faces, jaws[:1])
    with pytest.raises(ValueError, match="faces"):
        fit_lattice(mesh, W, bones, faces[:, :-1], jaws)

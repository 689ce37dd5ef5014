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

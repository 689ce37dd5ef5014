"""Constraint generator: Lipschitz normalization bounds, the rest state at initialization, rigid jaw output."""

from __future__ import annotations

import pytest
import torch
from physface.networks import ConstraintGenerator, LipschitzLinear, NetworkConfig, axis_angle_to_matrix


def test_lipschitz_layer_is_the_identity_at_init_and_bounds_the_inf_norm():
    torch.manual_seed(0)
    layer = LipschitzLinear(8, 5, lipschitz=True)
    assert torch.allclose(layer.normalized_weight(), layer.weight, atol=1e-6)
    with torch.no_grad():
        layer.c.fill_(-1.0)  # bound softplus(-1) = 0.313
    x, y = torch.randn(100, 8), torch.randn(100, 8)
    lhs = (layer(x) - layer(y)).abs().amax(1)
    rhs = layer.bound() * (x - y).abs().amax(1)
    assert (lhs <= rhs + 1e-6).all()
    assert torch.allclose(layer.normalized_weight().abs().sum(1).max(), layer.bound(), atol=1e-6)


def test_generator_starts_near_rest_and_outputs_symmetric_actuation_and_rigid_jaw():
    torch.manual_seed(1)
    cfg = NetworkConfig(n_expressions=6, width=32, depth=3, code_width=16)
    gen = ConstraintGenerator(cfg, n_identities=3)
    b = torch.rand(4, 6)
    z = gen.code(b, gen.style_codes[torch.tensor([0, 1, 2, 0])])
    m = gen.modulation_code(z)
    assert m.abs().max() <= 1.0  # tanh
    A = gen.actuation_field(torch.randn(50, 3) * 40, m)
    assert A.shape == (4, 50, 3, 3)
    assert torch.allclose(A, A.transpose(-1, -2))
    assert (A - torch.eye(3)).abs().max() < 0.1
    T = gen.jaw_transform(z)
    R = T[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(4, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(4), atol=1e-5)
    loss = A.sum() + T.sum() + gen.lipschitz_loss()
    loss.backward()
    assert gen.style_codes.grad.abs().sum() > 0 and gen.actuation.layers[0].weight.grad.abs().sum() > 0


def test_yang2022_variant_has_no_tanh_and_lipschitz_switch_off_has_no_loss():
    cfg = NetworkConfig(n_expressions=4, width=16, depth=2, code_width=8, siren_everywhere=True, lipschitz=False)
    gen = ConstraintGenerator(cfg, n_identities=2)
    with torch.no_grad():
        for p in gen.modulation.parameters():
            p.mul_(50.0)
    m = gen.modulation_code(gen.code(torch.rand(3, 4), gen.style_codes[[0, 1, 0]]))
    assert m.abs().max() > 1.0
    assert float(gen.lipschitz_loss()) == 0.0


def test_axis_angle_matches_matrix_exp():
    w = torch.randn(20, 3, dtype=torch.float64)
    K = torch.zeros(20, 3, 3, dtype=torch.float64)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K = K - K.transpose(1, 2)
    assert torch.allclose(axis_angle_to_matrix(w), torch.linalg.matrix_exp(K), atol=1e-12)
    assert torch.allclose(axis_angle_to_matrix(torch.zeros(1, 3)), torch.eye(3)[None])


def test_lipschitz_output_heads_are_not_capped_at_their_scaled_down_start():
    """The actuation and jaw output layers start scaled down by 1e-2 (near A = I and the rest jaw); their bounds
    come from the standard initialization, so a short fit can reach a jaw translation of millimetres. Bounds
    taken from the scaled-down weights would cap the head's row sums near 1e-2 of that for the whole schedule
    (with Adam a bound moves by about its learning rate per step)."""
    torch.manual_seed(2)
    gen = ConstraintGenerator(NetworkConfig(n_expressions=6, width=16, depth=2, code_width=16), n_identities=2)
    for head in (gen.jaw[-1], gen.actuation.out):
        assert float(head.bound()) > 50.0 * float(head.weight.abs().sum(1).max())
    z = gen.code(torch.rand(8, 6), gen.style_codes[torch.zeros(8, dtype=torch.long)]).detach()
    target = torch.tensor([3.0, -2.0, 1.0])  # mm
    opt = torch.optim.Adam(gen.jaw.parameters(), lr=1e-3)
    for _ in range(300):
        opt.zero_grad()
        loss = (gen.jaw_transform(z)[:, :3, 3] - target).norm(dim=-1).mean()
        loss.backward()
        opt.step()
    assert float(loss) < 0.1, float(loss)


def test_feature_grid_samples_trilinearly_over_the_fitted_box_and_round_trips():
    """A grid holding a linear function of position returns it exactly at any point inside the box (trilinear
    interpolation reproduces linear fields); the box fitted to points covers them; a saved model loads back
    with its grid and box."""
    from physface.networks import ActuationNetwork

    cfg = NetworkConfig(width=8, depth=2, grid_resolution=5, grid_features=2, lipschitz=False)
    net = ActuationNetwork(cfg)
    pts = torch.tensor([[10.0, -20.0, 5.0], [60.0, 30.0, 45.0], [35.0, 0.0, 20.0]])
    net.set_grid_box(pts, margin=0.1)
    assert torch.allclose(net.grid_center, torch.tensor([35.0, 5.0, 25.0]))
    assert float(net.grid_half) == pytest.approx(0.5 * 50.0 * 1.1)
    r = torch.linspace(-1, 1, 5)
    zz, yy, xx = torch.meshgrid(r, r, r, indexing="ij")  # grid[..., d, h, w]: w runs along x
    with torch.no_grad():
        net.grid[0, 0] = 2.0 * xx - yy + 0.5 * zz + 1.0
        net.grid[0, 1] = zz
    u = (pts - net.grid_center) / net.grid_half
    g = net.grid_features(pts)
    assert torch.allclose(g[:, 0], 2.0 * u[:, 0] - u[:, 1] + 0.5 * u[:, 2] + 1.0, atol=1e-5)
    assert torch.allclose(g[:, 1], u[:, 2], atol=1e-5)
    again = ActuationNetwork(cfg)
    again.load_state_dict(net.state_dict())
    m = torch.zeros(3, cfg.depth * cfg.width)
    assert torch.equal(again(pts, m), net(pts, m))

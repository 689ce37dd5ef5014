"""Simulator: closed-form equilibria, finite-difference checks of every derivative, solver behaviour."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from conftest import skip_unless_cpu
from physface import polar as pol
from physface.actuation import smooth_random_actuation
from physface.lattice import GAUSS_POINTS, box_lattice, gauss_gradients, trilinear_weights
from physface.layer import LayerStats, simulate, sym_from6
from physface.linsolve import cholmod_available
from physface.sim import ConvergenceError, ShapeTargetingSim, SimConfig


@pytest.fixture(autouse=True)
def _float64():
    """Every test here in float64 (the simulator's precision); restored afterwards for other modules."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


TIGHT = SimConfig(rtol=1e-13, adjoint_rtol=1e-13, polar_tol=1e-15, backend="cholespy")


def random_rotations(n, gen):
    q = torch.randn(4, n, generator=gen)
    q = q / q.norm(dim=0)
    w, x, y, z = q
    return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
                       ).reshape(3, 3, n)  # fmt: skip


def bar(shape=(4, 2, 2), h=2.0):
    m = box_lattice(shape, h)
    return m, np.flatnonzero(m.nodes[:, 0] == 0.0)


def actuation(T, H, gen, amp=0.1, scale=1.0):
    """A = expm(scale * S) for a random symmetric S of size amp (the same S for a given generator state)."""
    S = amp * torch.randn(T, H, 8, 3, 3, generator=gen)
    return torch.linalg.matrix_exp(0.5 * scale * (S + S.transpose(-1, -2)))


def bone_attachment(mesh, n, gen):
    """n bone vertices embedded in the first layer of cells (x in [0, h])."""
    cells = np.flatnonzero(mesh.ijk[:, 0] == 0)
    rng = np.random.default_rng(int(torch.randint(0, 1000, (1,), generator=gen)))
    hx, u = rng.choice(cells, n), rng.random((n, 3))
    w = trilinear_weights(u)
    return sp.csr_matrix((w.ravel(), (np.repeat(np.arange(n), 8), mesh.hexes[hx].ravel())), (n, mesh.n_nodes))


# ------------------------------------------------------------------------------------------------ lattice
def test_gauss_gradients_reproduce_affine_maps():
    """F of an affine map x = G X + t is G at every Gauss point (the 8 shared D_q are exact)."""
    m = box_lattice((2, 1, 1), 1.5)
    G = np.array([[1.1, 0.2, 0.0], [0.1, 0.9, 0.3], [-0.2, 0.0, 1.2]])
    x = m.nodes @ G.T + 3.0
    D = gauss_gradients(m.spacing)
    F = np.einsum("hkc,qjk->hqcj", x[m.hexes], D)
    np.testing.assert_allclose(F, np.broadcast_to(G, F.shape), atol=1e-13)
    np.testing.assert_allclose(trilinear_weights(GAUSS_POINTS).sum(1), 1.0)


# ------------------------------------------------------------------------------------------------ polar
def test_polar_rotation_cold_and_warm(device):
    gen = torch.Generator().manual_seed(1)
    n = 500
    R_true = random_rotations(n, gen).to(device)
    S = torch.randn(3, 3, n, generator=gen).to(device) * 0.3
    S = pol.matmul(S, pol.transpose(S)) + 0.5 * torch.eye(3, device=device)[:, :, None]  # SPD
    M = pol.matmul(R_true, S)
    R, _ = pol.polar_rotation(M, tol=1e-15)
    assert (R - R_true).abs().max() < 1e-12
    R0 = pol.matmul(R_true, pol.cayley(0.05 * torch.randn(3, n, generator=gen).to(device)))
    Rw, its = pol.polar_rotation(M, R0, tol=1e-15)
    assert (Rw - R_true).abs().max() < 1e-12 and its <= 4


def test_warm_polar_items_leave_the_iteration_on_their_own(device):
    """Items warm-started at, near and far from their rotation in one batch: each meets the tolerance, the far
    ones (an unsafe first step) through the cold path, and the items started at the answer are left there."""
    gen = torch.Generator().manual_seed(3)
    n, tol = 400, 1e-10
    R_true = random_rotations(n, gen).to(device)
    S = torch.randn(3, 3, n, generator=gen).to(device) * 0.3
    S = pol.matmul(S, pol.transpose(S)) + 0.5 * torch.eye(3, device=device)[:, :, None]
    M = pol.matmul(R_true, S)
    size = torch.cat([torch.zeros(100), torch.full((100,), 1e-3), torch.full((100,), 0.2), torch.full((100,), 2.5)])
    R0 = pol.matmul(R_true, pol.cayley(size.to(device) * torch.randn(3, n, generator=gen).to(device)))
    R, its = pol.polar_rotation(M, R0, tol=tol)
    err = (R - R_true).abs().amax(dim=(0, 1))
    assert err.max() < tol and its >= 2
    assert err[:100].max() < 1e-15


def test_polar_rotation_of_inverted_matrices_is_a_proper_rotation(device):
    gen = torch.Generator().manual_seed(2)
    M = torch.randn(3, 3, 200, generator=gen).to(device)
    M[:, 0] *= -1  # many negative determinants
    R, _ = pol.polar_rotation(M, tol=1e-15)
    Rb = R.permute(2, 0, 1).cpu()
    assert torch.allclose(Rb @ Rb.transpose(1, 2), torch.eye(3).expand(200, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(Rb), torch.ones(200), atol=1e-12)
    # it maximizes tr(R^T M) over SO(3): no random rotation nearby does better
    best = (R * M).sum((0, 1))
    for _ in range(5):
        Q = pol.matmul(R, pol.cayley(0.1 * torch.randn(3, 200, generator=gen).to(device)))
        assert ((Q * M).sum((0, 1)) <= best + 1e-12).all()


def test_polar_jvp_matches_finite_differences(device):
    gen = torch.Generator().manual_seed(3)
    n = 300
    M = torch.eye(3)[:, :, None] + 0.4 * torch.randn(3, 3, n, generator=gen)
    M = torch.where(pol.det(M) > 0.05, M, M + torch.eye(3)[:, :, None]).to(device)
    dM = torch.randn(3, 3, n, generator=gen).to(device)
    R, _ = pol.polar_rotation(M, tol=1e-15)
    Minv = pol.polar_differential_operator(R, M)
    eps = 1e-6
    Rp, _ = pol.polar_rotation(M + eps * dM, tol=1e-15)
    Rm, _ = pol.polar_rotation(M - eps * dM, tol=1e-15)
    fd = (Rp - Rm) / (2 * eps)
    assert (pol.polar_jvp(R, Minv, dM) - fd).abs().max() < 1e-7


# ------------------------------------------------------------------------------------------------ forward
def test_identity_actuation_returns_rest_shape_with_bones_and_fixed_nodes(device):
    m, fixed = bar()
    gen = torch.Generator().manual_seed(4)
    W = bone_attachment(m, 12, gen)
    for kw in ({"fixed_nodes": fixed}, {"attachment": W}, {"fixed_nodes": fixed, "attachment": W}):
        sim = ShapeTargetingSim(m, TIGHT, device=device, **kw)
        A = torch.eye(3, device=device).expand(2, m.n_hexes, 8, 3, 3)
        x, info, _ = sim.forward(A)
        assert (x - sim.rest).abs().max() < 1e-10
        assert info.converged.all()


def test_uniaxial_actuation_of_a_bar_gives_the_analytic_stretch(device):
    """A = diag(a,1,1) with the x=0 face at rest: equilibrium x = (a X, Y, Z), energy 0."""
    m, fixed = bar((5, 2, 3))
    sim = ShapeTargetingSim(m, TIGHT, fixed_nodes=fixed, device=device)
    for a in (0.7, 1.3):
        A = torch.eye(3, device=device).repeat(1, m.n_hexes, 8, 1, 1)
        A[..., 0, 0] = a
        x, info, _ = sim.forward(A)
        expect = sim.rest.clone()
        expect[:, 0] *= a
        assert (x[0] - expect).abs().max() < 1e-9
        assert info.energy[0] < 1e-18


def test_rigidly_moved_bone_carries_the_unactuated_tissue_rigidly(device):
    """All nodes attached, A = I, bone targets rigidly transformed: the lattice follows the rigid motion."""
    m = box_lattice((2, 2, 2), 2.0)
    n = m.n_nodes
    W = sp.identity(n, format="csr")
    sim = ShapeTargetingSim(m, TIGHT, attachment=W, device=device)
    gen = torch.Generator().manual_seed(5)
    Rm = random_rotations(1, gen)[:, :, 0].to(device)
    t = torch.tensor([1.0, -2.0, 0.5], device=device)
    p = (sim.rest @ Rm.T + t)[None]
    x, _, _ = sim.forward(torch.eye(3, device=device).expand(1, m.n_hexes, 8, 3, 3), p)
    assert (x[0] - p[0]).abs().max() < 1e-9


def test_energy_gradient_matches_finite_differences(device):
    m, fixed = bar()
    gen = torch.Generator().manual_seed(6)
    W = bone_attachment(m, 10, gen)
    sim = ShapeTargetingSim(m, TIGHT, attachment=W, fixed_nodes=fixed, device=device)
    A, p = sim._prepare(actuation(1, m.n_hexes, gen).to(device), sim.bone_rest[None] + 0.1)
    x = sim.rest[None] + 0.05 * torch.randn(1, m.n_nodes, 3, generator=gen).to(device)
    x[:, fixed] = sim.rest[fixed]
    _, _, _, _, grad = sim.local_step(x, A, p)
    d = torch.randn(1, sim.n_free, 3, generator=gen).to(device)
    eps = 1e-6
    xp, xm = x.clone(), x.clone()
    xp[:, sim.free] += eps * d
    xm[:, sim.free] -= eps * d
    fd = (sim.local_step(xp, A, p)[2] - sim.local_step(xm, A, p)[2]) / (2 * eps)
    assert abs(float(fd) - float((grad * d).sum())) < 1e-7 * max(1.0, abs(float(fd)))


def test_hessian_operator_matches_assembled_hessian_and_finite_differences(device):
    m, fixed = bar((3, 2, 2))
    gen = torch.Generator().manual_seed(7)
    sim = ShapeTargetingSim(m, TIGHT, fixed_nodes=fixed, device=device)
    A = actuation(1, m.n_hexes, gen, 0.2).to(device)
    x, _, eq = sim.forward(A)
    sim._prepare_adjoint(eq)
    v = torch.randn(1, sim.n_free, 3, generator=gen).to(device)
    Hv = sim.hessian_apply(eq, v)
    Hs = sim.assemble_hessian(eq, 0)
    np.testing.assert_allclose(Hs @ v[0].reshape(-1).cpu().numpy(), Hv[0].reshape(-1).cpu().numpy(), atol=1e-10)
    np.testing.assert_allclose((Hs - Hs.T).toarray(), 0.0, atol=1e-10)  # symmetric
    Ac, _ = sim._prepare(A, None)
    eps = 1e-6
    xp, xm = x.clone(), x.clone()
    xp[:, sim.free] += eps * v
    xm[:, sim.free] -= eps * v
    fd = (sim.local_step(xp, Ac, None)[4] - sim.local_step(xm, Ac, None)[4]) / (2 * eps)
    assert (fd - Hv).abs().max() < 1e-6


def test_anderson_agrees_with_plain_pd_and_needs_fewer_iterations(device):
    m, fixed = bar((4, 3, 2))
    gen = torch.Generator().manual_seed(8)
    A = actuation(3, m.n_hexes, gen, 0.2).to(device)
    x_aa, info_aa, _ = ShapeTargetingSim(m, SimConfig(rtol=1e-10), fixed_nodes=fixed, device=device).forward(A)
    plain = ShapeTargetingSim(m, SimConfig(rtol=1e-10, anderson=0), fixed_nodes=fixed, device=device)
    x_pd, info_pd, _ = plain.forward(A)
    assert (x_aa - x_pd).abs().max() < 1e-6
    assert (info_aa.iterations < info_pd.iterations).all()
    assert (info_aa.residual <= 1e-10).all()


def test_warm_start_converges_faster_to_the_same_answer(device):
    """From the solution of a 5%-perturbed field: same answer, fewer plain-PD iterations, and a warm start at
    the solution itself needs no iteration at all."""
    m, fixed = bar((10, 6, 3))
    A = smooth_random_actuation(m, seed=1).to(device)
    A_pert = smooth_random_actuation(m, seed=1, scale=1.05).to(device)
    for anderson in (0, 5):
        cfg = SimConfig(rtol=1e-8, anderson=anderson, max_iter=5000)
        sim = ShapeTargetingSim(m, cfg, fixed_nodes=fixed, device=device)
        x, info, _ = sim.forward(A)
        x_pert, _, _ = sim.forward(A_pert)
        x_w, info_w, _ = sim.forward(A, x0=x_pert)
        assert (x - x_w).abs().max() < 1e-4
        if anderson == 0:
            assert info_w.iterations[0] < 0.9 * info.iterations[0]
        _, info_0, _ = sim.forward(A, x0=x)
        assert info_0.iterations[0] == 0


def test_frames_are_independent_columns(device):
    m, fixed = bar()
    gen = torch.Generator().manual_seed(10)
    A = actuation(3, m.n_hexes, gen, 0.15).to(device)
    sim = ShapeTargetingSim(m, SimConfig(rtol=1e-11), fixed_nodes=fixed, device=device)
    xb, _, _ = sim.forward(A)
    for t in range(3):
        xt, _, _ = sim.forward(A[t : t + 1])
        assert (xt[0] - xb[t]).abs().max() < 1e-8


def test_frames_leaving_the_batch_as_they_converge_are_solved_as_alone(device):
    """Frames of very different difficulty (one at rest, one warm-started at its solution, small and large
    actuations, moved bones) in one batch: each frame's solution, iteration count, energy and equilibrium
    (F, R) are those of the frame solved on its own, though the batch shrinks as they converge."""
    m, _ = bar((4, 3, 2))
    gen = torch.Generator().manual_seed(21)
    W = bone_attachment(m, 12, gen)
    sim = ShapeTargetingSim(m, SimConfig(rtol=1e-10), attachment=W, device=device)
    amps = [0.0, 0.05, 0.3, 0.15, 0.3]
    A = torch.cat([actuation(1, m.n_hexes, gen, a) for a in amps]).to(device)
    p = (sim.bone_rest.expand(5, -1, -1) + 0.2 * torch.randn(5, 12, 3, generator=gen).to(device)).clone()
    p[0] = sim.bone_rest.expand(5, -1, -1)[0]  # frame 0 at rest: A = I, bones at rest
    x3, _, _ = sim.forward(A[3:4], p[3:4])
    x0 = sim.rest.expand(5, -1, -1).clone()
    x0[3] = x3[0]  # frame 3 starts at its own solution: it leaves before the first iteration
    xb, info, eq = sim.forward(A, p, x0=x0)
    assert len(set(info.iterations.tolist())) >= 3 and info.iterations[0] == info.iterations[3] == 0
    for t in range(5):
        xt, it, et = sim.forward(A[t : t + 1], p[t : t + 1], x0=x0[t : t + 1])
        assert (xt[0] - xb[t]).abs().max() < 1e-9
        assert it.iterations[0] == info.iterations[t] and it.converged[0]
        assert abs(it.energy[0] - info.energy[t]) <= 1e-9 * max(1.0, abs(it.energy[0]))
        assert (et.F[:, :, 0] - eq.F[:, :, t]).abs().max() < 1e-9 and (et.R[:, :, 0] - eq.R[:, :, t]).abs().max() < 1e-9


def test_non_convergence_names_the_frames(device):
    m, fixed = bar()
    gen = torch.Generator().manual_seed(11)
    A = actuation(3, m.n_hexes, gen, 0.3).to(device)
    A[1] = torch.eye(3, device=device)
    sim = ShapeTargetingSim(m, SimConfig(max_iter=3, anderson=0), fixed_nodes=fixed, device=device)
    with pytest.raises(ConvergenceError) as err:
        sim.forward(A)
    assert err.value.frames == [0, 2]
    A[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ConvergenceError, match="non-finite"):
        sim.forward(A)


def test_unanchored_lattice_is_refused(device):
    m = box_lattice((2, 2, 2), 1.0)
    with pytest.raises(ValueError, match="neither fixed nodes nor bone attachments"):
        ShapeTargetingSim(m, SimConfig(), device=device)


# ------------------------------------------------------------------------------------------------ backward
def _layer_problem(seed, device, with_bones=True):
    """A simulator on ``device`` and its inputs there (drawn on the CPU from the seed's generator)."""
    m, fixed = bar((3, 2, 2))
    gen = torch.Generator().manual_seed(seed)
    W = bone_attachment(m, 10, gen) if with_bones else None
    sim = ShapeTargetingSim(m, TIGHT, attachment=W, fixed_nodes=None if with_bones else fixed, device=device)
    T = 2
    a6 = torch.zeros(T, m.n_hexes, 8, 6)
    a6[..., :3] = 1.0
    a6 = (a6 + 0.1 * torch.randn(a6.shape, generator=gen)).to(device)
    p = None
    if with_bones:
        p = sim.bone_rest.expand(T, -1, -1) + 0.1 * torch.randn(T, 10, 3, generator=gen).to(device)
    target = torch.randn(T, m.n_nodes, 3, generator=gen).to(device)
    return sim, a6, p, target, gen


def _loss(sim, a6, p, target):
    x = simulate(sim, sym_from6(a6), p)
    return (x * target).sum() + 0.01 * (x**2).sum()


def test_dL_dA_matches_finite_differences_in_6_dof(device):
    sim, a6, p, target, gen = _layer_problem(12, device, with_bones=False)
    a6.requires_grad_(True)
    _loss(sim, a6, p, target).backward()
    for _ in range(2):
        d = torch.randn(a6.shape, generator=gen).to(device)
        eps = 1e-4
        with torch.no_grad():
            fd = (_loss(sim, a6 + eps * d, p, target) - _loss(sim, a6 - eps * d, p, target)) / (2 * eps)
        an = (a6.grad * d).sum()
        assert abs(float(fd - an)) < 1e-6 * max(1.0, abs(float(fd))), (float(fd), float(an))


def test_dL_dbone_targets_and_dL_dA_with_bones_match_finite_differences(device):
    sim, a6, p, target, gen = _layer_problem(13, device)
    a6.requires_grad_(True)
    p = p.clone().requires_grad_(True)
    stats = LayerStats()
    x = simulate(sim, sym_from6(a6), p, stats=stats)
    ((x * target).sum() + 0.01 * (x**2).sum()).backward()
    assert stats.backward["fallbacks"] == 0 and stats.forward.converged.all()
    for var, grad in ((p, p.grad), (a6, a6.grad)):
        d = torch.randn(var.shape, generator=gen).to(device)
        eps = 1e-4
        with torch.no_grad():
            args_p = [(a6, p + s * eps * d) if var is p else (a6 + s * eps * d, p) for s in (1, -1)]
            fd = (_loss(sim, *args_p[0], target) - _loss(sim, *args_p[1], target)) / (2 * eps)
        assert abs(float(fd - (grad * d).sum())) < 1e-6 * max(1.0, abs(float(fd)))


def test_direct_fallback_gives_the_same_adjoint(device):
    sim, a6, p, target, gen = _layer_problem(14, device)
    x, _, eq = sim.forward(sym_from6(a6.detach()), p)
    g = torch.randn(x.shape, generator=gen).to(device)
    lam_cg, st = sim.adjoint(eq, g)
    assert st["fallbacks"] == 0
    lam_direct = sim._full_zero(torch.stack([sim._direct_adjoint(eq, t, g[t][sim.free])[0] for t in range(2)]))
    assert (lam_cg - lam_direct).abs().max() < 1e-9 * lam_direct.abs().max()
    sim_capped = ShapeTargetingSim(
        sim.mesh, SimConfig(adjoint_max_iter=1, backend="cholespy"), attachment=sim_attachment(sim), device=device
    )
    _, st2 = sim_capped.adjoint(eq, g)
    assert st2["fallbacks"] == 2
    solved = "positive definite" if cholmod_available() else "superlu"  # CHOLMOD refuses no SPD matrix
    assert st2["fallback_reasons"] == [f"frame {t}: the CG cap, MINRES stopped at 1 iterations, {solved}"
                                       for t in range(2)]  # fmt: skip
    # MINRES (the fallback for an indefinite Hessian, where CG stops) gives the same adjoint where it converges
    for t in range(2):
        lam_m, k = sim._minres_adjoint(eq, t, g[t][sim.free], 1e-10)
        assert lam_m is not None and 1 < k <= sim.config.adjoint_max_iter
        assert (lam_m - lam_cg[t][sim.free]).abs().max() < 1e-8 * lam_cg.abs().max()


def sim_attachment(sim):
    from physface.sim import _scipy_csr

    return _scipy_csr(sim.W)


@pytest.mark.parametrize("backend", ["cholespy", "superlu", "cholmod"])
def test_backends_agree(backend, device):
    """Every backend on the test device against cholespy on the CPU."""
    if backend != "cholespy":
        skip_unless_cpu(device, f"the {backend} backend")
    if backend == "cholmod":
        pytest.importorskip("sksparse.cholmod", reason="scikit-sparse (CHOLMOD) not installed")
    m, fixed = bar()
    gen = torch.Generator().manual_seed(15)
    A = actuation(1, m.n_hexes, gen)
    x_ref, _, _ = ShapeTargetingSim(m, SimConfig(rtol=1e-11, backend="cholespy"), fixed_nodes=fixed).forward(A)
    sim = ShapeTargetingSim(m, SimConfig(rtol=1e-11, backend=backend), fixed_nodes=fixed, device=device)
    x, _, _ = sim.forward(A.to(device))
    assert (x.cpu() - x_ref).abs().max() < 1e-8


@pytest.mark.parametrize("warm", ["near", "random"])
def test_compiled_local_step_matches_the_torch_operations(warm):
    """The compiled loop (numba) gives the torch operations' F, R, energy, right-hand side and gradient to
    round-off, from a warm start near the answer (every point on the warm iteration) and from random rotations
    (many points flagged unsafe and redone on the cold path), with moved bones."""
    pytest.importorskip("numba")
    m, _ = bar((4, 3, 2))
    gen = torch.Generator().manual_seed(31)
    W = bone_attachment(m, 12, gen)
    sim = ShapeTargetingSim(m, SimConfig(rtol=1e-10), attachment=W)
    T = 3
    A = actuation(T, m.n_hexes, gen, 0.3)
    p = sim.bone_rest.expand(T, -1, -1) + 0.2 * torch.randn(T, 12, 3, generator=gen)
    x = sim.rest.expand(T, -1, -1) + 0.3 * torch.randn(T, m.n_nodes, 3, generator=gen)
    Ac, p = sim._prepare(A, p)
    n = T * m.n_hexes * 8
    if warm == "near":
        M = pol.matmul(sim.deformation_gradient(x), Ac)
        R_true = pol.polar_rotation(M, tol=1e-15)[0].reshape(3, 3, n)
        R0 = pol.matmul(R_true, pol.cayley(0.05 * torch.randn(3, n, generator=gen)))
    else:
        R0 = random_rotations(n, gen)
    R0 = R0.reshape(3, 3, T, m.n_hexes, 8)
    sim.use_kernel = False
    ref = sim.local_step(x, Ac, p, R0=R0)
    sim.use_kernel = True
    assert sim._kernel_applies(x, Ac, R0)
    with torch.no_grad():  # a tensor that records gradients takes the torch path, also where none are recorded
        assert not sim._kernel_applies(x.clone().requires_grad_(), Ac, R0)
    out = sim.local_step(x, Ac, p, R0=R0)
    for name, a, b in zip(("F", "R", "E", "b", "grad"), ref, out):
        assert a.shape == b.shape, name
        assert (a - b).abs().max() <= 1e-11 * max(1.0, float(a.abs().max())), name
    # the forward from the same warm start takes the same iterations to the same equilibrium
    x_ref, info_ref, _ = ShapeTargetingSim(m, SimConfig(rtol=1e-10), attachment=W).forward(A, p)
    sim_ref = ShapeTargetingSim(m, SimConfig(rtol=1e-10), attachment=W)
    sim_ref.use_kernel = False
    x_t, info_t, _ = sim_ref.forward(A, p)
    assert (x_ref - x_t).abs().max() < 1e-9
    assert (info_ref.iterations == info_t.iterations).all()

"""IPC contact: two blocks pushed into each other stay apart with the barrier, and interpenetrate without it."""

from __future__ import annotations

import ipctk  # a dependency: missing it is a failure, not a skip
import numpy as np
import pytest
import torch
from conftest import make_two_blocks
from physface.actuation import identity_actuation
from physface.contact import ContactConfig, ContactSolver
from physface.sim import ShapeTargetingSim, SimConfig


def _pushing_blocks(device, gap=0.3, stretch=1.12):
    """The simulator (on ``device``) of two blocks fixed at their far faces, the actuation (on ``device``) that
    grows block A towards block B, the face embedding and its triangles."""
    mesh, emb = make_two_blocks(gap)
    n, labels = mesh.components()
    piece_a = labels[emb["face"].hex[0]]
    x = mesh.nodes[:, 0]
    fixed = np.flatnonzero((x <= x.min() + 1e-9) | (x >= x.max() - 1e-9))
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-8), fixed_nodes=fixed, device=device)
    A = identity_actuation(1, mesh.n_hexes)
    A[0, torch.as_tensor(labels == piece_a), :, 0, 0] = stretch  # block A grows towards block B
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    return sim, A.to(device), W, emb.faces["face"]


def test_barrier_keeps_pushed_blocks_apart(device):
    sim, A, W, faces = _pushing_blocks(device)
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, rtol=1e-6))
    x_free, _, _ = sim.forward(A)
    assert solver.has_intersections(x_free[0].cpu().numpy())  # without contact the blocks overlap
    x, st = solver.solve(A, None, sim.mesh.nodes)
    assert not solver.has_intersections(x)
    assert st.converged and 0 < st.min_distance_mm < 0.1 and st.n_collisions > 0
    # block A is held back: its far face moved less than without contact, and block B is pushed
    face = W @ x
    face_free = W @ x_free[0].cpu().numpy()
    assert face[:8, 0].max() < face_free[:8, 0].max() - 0.1
    assert (face[8:, 0] - (W[8:] @ sim.mesh.nodes)[:, 0]).max() > 1e-3


def test_surfaces_within_dhat_at_rest_are_counted_and_warned_about(device, caplog):
    """The blocks lie 0.3 mm apart at rest: no pair within dhat 0.1, and with dhat 0.5 the facing sides' pairs
    (the barrier would push them apart in every frame) are counted, with a warning naming dhat_mm."""
    sim, A, W, faces = _pushing_blocks(device, gap=0.3)
    assert ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1)).rest_contacts == 0
    with caplog.at_level("WARNING", logger="physface.contact"):
        n = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.5)).rest_contacts
    assert n > 0 and f"{n} pairs of the contact proxy lie within dhat_mm = 0.5" in caplog.text


def test_without_contact_activity_the_solution_is_the_forward_solve(device):
    sim, A, W, faces = _pushing_blocks(device, gap=0.3, stretch=1.02)  # 0.1 mm growth: never within dhat
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.05, rtol=1e-7))
    x, st = solver.solve(A, None, sim.mesh.nodes)
    x_free, _, _ = sim.forward(A)
    assert st.n_collisions == 0 and st.converged
    assert np.abs(x - x_free[0].cpu().numpy()).max() < 1e-5


def test_intersecting_start_state_is_refused(device):
    sim, A, W, faces = _pushing_blocks(device)
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1))
    x_free, _, _ = sim.forward(A)
    with pytest.raises(ValueError, match="collision-free"):
        solver.solve(A, None, x_free[0].cpu().numpy())


def test_friction_drags_the_other_block_along(device):
    """Block A presses on block B, then shears: with friction B's contact face follows A's sliding."""
    from physface.contact import solve_sequence

    sim, A, W, faces = _pushing_blocks(device)
    A2 = A.clone()
    hex_a = A[0, :, 0, 0, 0] != 1.0
    A2[0, hex_a, :, 1, 0] = A2[0, hex_a, :, 0, 1] = 0.08  # shear in the x-y plane
    seq = torch.cat([A, A2])
    slide = {}
    for mu in (0.0, 0.8):
        solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, rtol=1e-6, friction=mu))
        x, stats = solve_sequence(solver, lambda t: (seq[t : t + 1], None), len(seq), sim.mesh.nodes)
        assert all(s.converged for s in stats) and not solver.has_intersections(x[1])
        face_b = W[8:] @ (x[1] - x[0])  # block B's vertices between the frames
        slide[mu] = float(np.abs(face_b[:, 1]).max())
        if mu > 0:  # the elastic-only preconditioner: the same drag (the symmetric push has no unique equilibrium:
            # the two land 0.15 mm apart), in more Newton iterations than the contact-aware one
            other = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, rtol=1e-6, friction=mu,
                                                               preconditioner="elastic"))  # fmt: skip
            xe, se = solve_sequence(other, lambda t: (seq[t : t + 1], None), len(seq), sim.mesh.nodes)
            assert all(s.converged for s in se) and not other.has_intersections(xe[1])
            slide["elastic"] = float(np.abs((W[8:] @ (xe[1] - xe[0]))[:, 1]).max())
            assert sum(s.iterations for s in stats) <= sum(s.iterations for s in se), (stats, se)
    assert min(slide[0.8], slide["elastic"]) > 1.5 * slide[0.0] + 1e-3, slide


def test_contact_adjoint_matches_finite_differences(device):
    """d(w . x)/dA through the contact-augmented equilibrium (fixed barrier stiffness, barrier active).

    The base actuation is perturbed off the symmetric push: there the frictionless contact is a bifurcation point
    (either sign of a tiny perturbation picks another branch, 0.07 mm apart) and has no derivative."""
    from physface.layer import LayerStats, simulate, simulate_contact

    sim, A, W, faces = _pushing_blocks(device, stretch=1.03)
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.3, rtol=1e-10, max_iter=300,
                                                        barrier_stiffness=10.0))  # fmt: skip
    x0 = sim.mesh.nodes[None]
    rng = np.random.default_rng(0)
    sym = lambda d: 0.5 * (d + d.transpose(-1, -2))  # noqa: E731
    Ab = A + 1e-3 * sym(torch.as_tensor(rng.normal(size=A.shape), device=device))
    dA = 0.01 * sym(torch.as_tensor(rng.normal(size=A.shape), device=device))
    w = torch.as_tensor(rng.normal(size=x0.shape), device=device)
    A_ = Ab.clone().requires_grad_(True)
    stats = LayerStats()
    x = simulate_contact(solver, A_, None, x0, stats)
    assert stats.contact[0].n_collisions > 0 and stats.contact[0].converged
    (w * x).sum().backward()
    assert stats.backward["contact"][0]["converged"]
    analytic = float((A_.grad * dA).sum())
    L = lambda a: float((w * simulate_contact(solver, a, None, x0)).sum())  # noqa: E731
    fd = (L(Ab + 1e-3 * dA) - L(Ab - 1e-3 * dA)) / 2e-3
    assert abs(analytic - fd) < 1e-5 * abs(fd), (analytic, fd)
    # the barrier term matters: the contact-free adjoint at the same state gives another gradient
    A2 = Ab.clone().requires_grad_(True)
    (w * simulate(sim, A2)).sum().backward()
    assert abs(float((A2.grad * dA).sum()) - fd) > 1e-2 * abs(fd)


def test_where_pcg_stops_short_the_contact_adjoint_is_solved_directly(device):
    """The assembled contact-augmented Hessian is the matrix-free operator PCG applies, and an adjoint whose PCG
    stops short (here a cap of 2 iterations) is solved directly to the PCG solution at full convergence."""
    sim, A, W, faces = _pushing_blocks(device, stretch=1.03)
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.3, rtol=1e-10, max_iter=300,
                                                        barrier_stiffness=10.0))  # fmt: skip
    x, st = solver.solve(A, None, sim.mesh.nodes, keep_state=True)
    assert st.converged and st.n_collisions > 0
    eq, HB = st.state
    assert HB.nnz
    rng = np.random.default_rng(1)
    g = rng.normal(size=(sim.N, 3))
    Hs = solver.assembled_hessian(eq, HB)
    v = rng.normal(size=(len(solver.free), 3))
    lam_pcg, info_pcg = solver.adjoint(st.state, g, rtol=1e-11)
    assert info_pcg["converged"] and info_pcg["direct"] is None and info_pcg["iterations"] > 2
    lam, info = solver.adjoint(st.state, g, rtol=1e-11, max_iter=2)
    assert info["converged"] and info["direct"] in ("cholmod", "superlu") and info["residual"] < 1e-11
    assert np.abs(lam - lam_pcg).max() < 1e-8 * np.abs(lam_pcg).max()
    # MINRES (tried before the direct solve) on the same operator and preconditioner reaches the same adjoint
    from physface.linsolve import minres_solve

    gf = g[solver.free]
    x, k, rel = minres_solve(lambda u: solver._H_apply(eq, HB, u.reshape(-1, 3)).ravel(),
                             lambda r: solver._K_solve(r.reshape(-1, 3)).ravel(), gf.ravel(), 1e-11, 300)  # fmt: skip
    assert x is not None and k > 2 and rel <= 1e-11
    assert np.abs(x.reshape(-1, 3) - lam_pcg[solver.free]).max() < 1e-8 * np.abs(lam_pcg).max()
    # the assembled matrix applied to v is the operator PCG and MINRES use: H v equals the matrix-free product
    Hv = solver._H_apply(eq, HB, v)
    assert np.abs((Hs @ v.ravel()).reshape(-1, 3) - Hv).max() < 1e-10 * np.abs(Hv).max()


def test_an_unconverged_contact_solve_is_never_used_silently(device):
    """One Newton iteration cannot reach rtol 1e-10 with the blocks pressed together: the sequence solve stops
    naming the frame, the differentiable layer refuses to return (no gradient through a non-equilibrium), and
    only an explicit raise_on_failure=False returns the frame, marked unconverged."""
    from physface.contact import solve_sequence
    from physface.layer import simulate_contact
    from physface.sim import ConvergenceError

    sim, A, W, faces = _pushing_blocks(device)
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, rtol=1e-10, max_iter=1))
    with pytest.raises(ConvergenceError, match="contact solve failed for 1 frame.*frame 0"):
        solve_sequence(solver, lambda t: (A[t : t + 1], None), len(A), sim.mesh.nodes)
    with pytest.raises(ConvergenceError, match="frame 0"):
        simulate_contact(solver, A.clone().requires_grad_(True), None, sim.mesh.nodes[None])
    x, stats = solve_sequence(solver, lambda t: (A[t : t + 1], None), len(A), sim.mesh.nodes,
                               raise_on_failure=False)
    assert [s.converged for s in stats] == [False] and stats[0].residual > 1e-10
    good = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, rtol=1e-6))
    assert all(s.converged for s in solve_sequence(good, lambda t: (A[t : t + 1], None), len(A), sim.mesh.nodes)[1])


def test_bone_target_gradient_through_contact_at_training_tolerances(device):
    """d(w . x)/dp for the bone targets p through the contact-augmented equilibrium, with the adaptive barrier
    stiffness (barrier_stiffness None) and the training tolerances of config.yaml (simulate rtol / adjoint_rtol
    1e-5, contact rtol 1e-6): the nodes of block A's far face are attached and pushed towards block B. Measured:
    0.03% from the finite differences of tight solves."""
    import scipy.sparse as sp
    from physface.layer import LayerStats, simulate_contact

    mesh, emb = make_two_blocks(0.3)
    n, labels = mesh.components()
    x = mesh.nodes[:, 0]
    held = np.flatnonzero(x <= x.min() + 1e-9)  # block A's far face: driven by the "bone"
    far_b = np.flatnonzero(x >= x.max() - 1e-9)  # block B's far face: fixed
    att = sp.csr_matrix((np.ones(len(held)), (np.arange(len(held)), held)), shape=(len(held), mesh.n_nodes))
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-5, adjoint_rtol=1e-5), attachment=att, fixed_nodes=far_b,
                            device=device)  # fmt: skip
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    solver = ContactSolver(sim, W, emb.faces["face"], ContactConfig(dhat_mm=0.2, rtol=1e-6, max_iter=300))
    tight = ContactSolver(sim, W, emb.faces["face"], ContactConfig(dhat_mm=0.2, rtol=1e-10, max_iter=300))
    A = identity_actuation(1, mesh.n_hexes)
    A[0, torch.as_tensor(labels == labels[emb["face"].hex[0]]), :, 0, 0] = 1.06
    A = A.to(device)
    rng = np.random.default_rng(1)
    # pushed into contact, a little off the symmetric push (there frictionless contact bifurcates: no derivative)
    p0 = torch.as_tensor(mesh.nodes[held] + [0.45, 0.0, 0.0] + 0.02 * rng.normal(size=(len(held), 3)))[None]
    dp = torch.as_tensor(rng.normal(size=p0.shape)) * torch.tensor([1.0, 0.2, 0.2])
    w = torch.as_tensor(rng.normal(size=(1, mesh.n_nodes, 3)))
    p0, dp, w = p0.to(device), dp.to(device), w.to(device)
    x0 = mesh.nodes[None]
    p_ = p0.clone().requires_grad_(True)
    stats = LayerStats()
    (w * simulate_contact(solver, A, p_, x0, stats)).sum().backward()
    assert stats.contact[0].n_collisions > 0 and stats.contact[0].converged
    analytic = float((p_.grad * dp).sum())
    # finite differences of tight solves (at rtol 1e-6 they are noisier than the gradient they check)
    L = lambda p: float((w * simulate_contact(tight, A, p, x0)).sum())  # noqa: E731
    eps = 1e-3
    fd = (L(p0 + eps * dp) - L(p0 - eps * dp)) / (2 * eps)
    assert abs(analytic - fd) < 2e-3 * abs(fd), (analytic, fd)


def test_the_contact_band_keeps_a_pressed_lip_off_the_skin_outside_the_mask(device):
    """Block A is the lip (the lip mask), block B the skin around it; A's far face is attached to a "jaw" that
    presses it 0.6 mm towards B across the 0.3 mm gap. With the proxy on the mask alone (band 0) the barrier
    never sees B: the whole surface intersects, between the lip and the skin. With the mask grown by a band
    (and with the whole face) no iterate intersects and the gap stays open."""
    import scipy.sparse as sp
    from physface.contact import surface_intersections

    mesh, emb = make_two_blocks(0.3, subdivide=2)
    x = mesh.nodes[:, 0]
    held = np.flatnonzero(x <= x.min() + 1e-9)
    far_b = np.flatnonzero(x >= x.max() - 1e-9)
    att = sp.csr_matrix((np.ones(len(held)), (np.arange(len(held)), held)), shape=(len(held), mesh.n_nodes))
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-8), attachment=att, fixed_nodes=far_b, device=device)
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    faces = emb.faces["face"]
    rest = W @ mesh.nodes
    lip = rest[:, 0] < 5.15  # block A's vertices
    assert 0 < lip.sum() < len(lip)
    A = identity_actuation(1, mesh.n_hexes).to(device)
    jaw = torch.as_tensor(mesh.nodes[held] + [0.6, 0.0, 0.0], device=device)[None]
    results = {}
    for band in (0.0, 2.0, None):
        solver = ContactSolver.for_lips(sim, W, faces, lip, ContactConfig(dhat_mm=0.1, rtol=1e-6, band_mm=band))
        xs, st = solver.solve(A, jaw, mesh.nodes)
        assert st.converged
        hits = surface_intersections((W @ xs)[None], faces, lip)
        results[band] = (hits, W @ xs, st)
    hits, face, st = results[0.0]
    assert hits["intersecting"][0] and hits["lips_skin"][0] and not (hits["lips"][0] or hits["skin"][0])
    assert st.n_collisions == 0
    for band in (2.0, None):
        hits, face, st = results[band]
        assert not hits["intersecting"][0] and st.n_collisions > 0
        gap = face[~lip, 0].min() - face[lip, 0].max()
        assert 0 < gap < 0.1, (band, gap)


def test_triangles_intersecting_at_rest_are_found_and_left_out_of_the_proxy():
    """Two triangles that cross each other at rest and one apart: the crossing pair is found (pymeshlab), the
    collision proxy and the whole-surface count leave it out, so a rest state like ICT's mouth corners does not
    read as a contact failure."""
    import scipy.sparse as sp
    from physface.contact import lip_proxy, rest_intersecting, surface_intersections, without_rest_intersections

    V = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0],  # in z = 0
                  [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, -1, 0.2],  # through the first one
                  [10, 0, 0], [12, 0, 0], [10, 2, 0]], float)  # fmt: skip
    F = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    np.testing.assert_array_equal(rest_intersecting(V, F), [True, True, False])
    assert surface_intersections(V[None], F)["intersecting"][0]
    kept = without_rest_intersections(V, F)
    np.testing.assert_array_equal(kept, F[2:])
    assert not surface_intersections(V[None], kept)["intersecting"][0]
    W, tri, used = lip_proxy(sp.eye(9, format="csr"), F, np.ones(9, bool), None, V)
    np.testing.assert_array_equal(used, [6, 7, 8])
    assert len(tri) == 1


def test_triangles_closer_than_dhat_at_rest_are_left_out_of_the_proxy():
    """A strip of two triangles 0.1 mm above another and a third strip far away: with dhat 0.2 mm the barrier
    would hold the two close strips apart in every frame, so the proxy leaves their triangles out (and the
    solver finds no pair within dhat at rest); with dhat 0.05 mm, or no dhat, every triangle stays."""
    import scipy.sparse as sp
    from physface.contact import lip_proxy, rest_contact_triangles

    quad = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], float)
    V = np.concatenate([quad, quad + [0.5, 0.5, 0.1], quad + [10, 0, 0]])
    F = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * k for k in range(3)])
    np.testing.assert_array_equal(rest_contact_triangles(V, F, 0.2), [True] * 4 + [False] * 2)
    assert not rest_contact_triangles(V, F, 0.05).any()
    W = sp.eye(len(V), format="csr")
    _, tri, used = lip_proxy(W, F, np.ones(len(V), bool), None, V, dhat_mm=0.2)
    np.testing.assert_array_equal(used, [8, 9, 10, 11])
    assert len(tri) == 2
    assert len(lip_proxy(W, F, np.ones(len(V), bool), None, V, dhat_mm=0.05)[1]) == 6
    assert len(lip_proxy(W, F, np.ones(len(V), bool), None, V)[1]) == 6


def test_the_contact_preconditioner_is_the_inverse_of_elastic_plus_contact_matrix(device):
    """The Woodbury form over K's factorization (few vertices in contact) and the sparse factorization (many)
    both apply M^-1 with M = K (x) I3 + (Wc (x) I3)^T HB (Wc (x) I3), here with a random PSD HB on a few proxy
    vertices; the columns kept for one contact set serve the next."""
    import scipy.sparse as sp

    sim, A, W, faces = _pushing_blocks(device)
    solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, friction=0.5))
    rng = np.random.default_rng(0)
    K3 = sp.kron(sim.K_ff_scipy, sp.identity(3)).toarray()
    Wf3 = sp.kron(solver.Wc[:, solver.free], sp.identity(3)).toarray()
    Vc = solver.Wc.shape[0]
    for verts in ([1, 4, 9], [4, 9, 12, 13]):
        idx = (3 * np.asarray(verts)[:, None] + np.arange(3)).ravel()
        B = rng.normal(size=(len(idx), len(idx)))
        HB = np.zeros((3 * Vc, 3 * Vc))
        HB[np.ix_(idx, idx)] = 1e3 * (B @ B.T)
        M = K3 + Wf3.T @ HB @ Wf3
        r = rng.normal(size=(len(solver.free), 3))
        want = np.linalg.solve(M, r.ravel()).reshape(r.shape)
        got = solver._contact_preconditioner(sp.csr_matrix(HB))(r)
        assert np.abs(got - want).max() < 1e-9 * np.abs(want).max()
        assert np.abs(solver._factored_preconditioner(sp.csr_matrix(HB))(r) - want).max() < 1e-9 * np.abs(want).max()
        # the elastic part alone would be far off: the contact term matters here
        assert np.abs(np.linalg.solve(K3, r.ravel()).reshape(r.shape) - want).max() > 1e-3 * np.abs(want).max()
    assert solver._green.shape[1] == 5  # columns of the 5 distinct vertices, each solved once


def test_the_contact_solve_uses_the_stages_thread_count(device):
    """ipctk's thread pool follows torch's (the stage's --threads): a job declared with one thread uses one core in
    the contact solve too, and the blocks' solution is the one of two threads."""
    before = torch.get_num_threads()
    try:
        results = {}
        for n in (2, 1):
            torch.set_num_threads(n)
            sim, A, W, faces = _pushing_blocks(device)
            solver = ContactSolver(sim, W, faces, ContactConfig(dhat_mm=0.1, rtol=1e-6))
            assert ipctk.get_num_threads() == n
            results[n], _ = solver.solve(A, None, sim.mesh.nodes)
        np.testing.assert_allclose(results[1], results[2], rtol=0, atol=1e-9)
    finally:
        torch.set_num_threads(before)

"""The simulator as one differentiable layer: ``x = simulate(sim, A, bone_targets)``.

Forward runs the Projective Dynamics solve of :class:`physface.sim.ShapeTargetingSim`; backward solves one
DiffPD adjoint system per frame (never differentiating through the PD iterations) and returns gradients for
the per-Gauss-point actuations A (T,H,8,3,3) (symmetrized: for a 6-dof parameterization autograd then sums the
two off-diagonal entries) and for the bone targets (T,B,3).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .sim import ConvergenceError, ShapeTargetingSim, SolveInfo


@dataclass
class LayerStats:
    """Filled by :func:`simulate`: forward SolveInfo and, after backward, the adjoint statistics."""

    forward: SolveInfo | None = None
    backward: dict = field(default_factory=dict)
    seconds_forward: float = 0.0  # wall time of the simulator's forward solve
    seconds_backward: float = 0.0  # wall time of the adjoint solve and parameter gradients
    contact: list = field(default_factory=list)  # simulate_contact: ContactStats per frame


class _SimulateFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, A, bone_targets, x0, sim: ShapeTargetingSim, stats: LayerStats):
        t0 = time.perf_counter()
        x, info, eq = sim.forward(
            A.detach(),
            None if bone_targets is None else bone_targets.detach(),
            None if x0 is None else x0.detach(),
        )
        stats.forward = info
        stats.seconds_forward += time.perf_counter() - t0
        ctx.sim, ctx.eq, ctx.stats = sim, eq, stats
        ctx.has_p = bone_targets is not None
        return x.to(A.dtype)

    @staticmethod
    def backward(ctx, gx):
        t0 = time.perf_counter()
        sim, eq = ctx.sim, ctx.eq
        lam, astats = sim.adjoint(eq, gx.detach())
        ctx.stats.backward = astats
        gA, gp = sim.parameter_gradients(eq, lam, p_given=ctx.has_p)
        ctx.stats.seconds_backward += time.perf_counter() - t0
        return gA, gp, None, None, None


def simulate(
    sim: ShapeTargetingSim,
    A: torch.Tensor,
    bone_targets: torch.Tensor | None = None,
    x0: torch.Tensor | None = None,
    stats: LayerStats | None = None,
) -> torch.Tensor:
    """Equilibrium node positions x (T,N,3) [mm] for actuations A (T,H,8,3,3) and bone targets (T,B,3) [mm].

    Differentiable with respect to ``A`` and ``bone_targets``; ``x0`` (T,N,3) is a warm start only. Pass a
    :class:`LayerStats` to receive iteration counts, residuals and adjoint statistics.
    """
    return _SimulateFunction.apply(A, bone_targets, x0, sim, stats if stats is not None else LayerStats())


def sym_from6(a6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> symmetric (..., 3, 3), order (xx, yy, zz, yz, xz, xy)."""
    xx, yy, zz, yz, xz, xy = a6.unbind(-1)
    return torch.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], dim=-1).reshape(*a6.shape[:-1], 3, 3)


class _ContactFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, A, bone_targets, x0, solver, stats: LayerStats):
        t0 = time.perf_counter()
        xs, states = [], []
        for t in range(A.shape[0]):
            p = None if bone_targets is None else bone_targets[t : t + 1].detach()
            x, st = solver.solve(A[t : t + 1].detach(), p, x0[t], x_prev=x0[t], keep_state=True)
            xs.append(x)
            states.append(st.state)
            st.state = None
            stats.contact.append(st)
            if not st.converged:  # no gradient through a non-equilibrium
                raise ConvergenceError("contact solve", [t], [st.residual])
        stats.seconds_forward += time.perf_counter() - t0
        ctx.solver, ctx.states, ctx.stats = solver, states, stats
        ctx.has_p = bone_targets is not None
        return torch.as_tensor(np.stack(xs), dtype=A.dtype, device=A.device)

    @staticmethod
    def backward(ctx, gx):
        t0 = time.perf_counter()
        solver, sim = ctx.solver, ctx.solver.sim
        gAs, gps, infos = [], [], []
        for t, state in enumerate(ctx.states):
            lam, info = solver.adjoint(state, gx[t].detach().cpu().numpy(), rtol=sim.config.adjoint_rtol)
            infos.append(info)
            if not info["converged"]:  # not even the direct solve met the tolerance: a partial adjoint is no gradient
                raise ConvergenceError("contact adjoint", [t], [info["residual"]])
            lam_t = torch.as_tensor(lam, dtype=sim.dtype, device=sim.device)[None]
            gA, gp = sim.parameter_gradients(state[0], lam_t, p_given=ctx.has_p)
            gAs.append(gA)
            gps.append(gp)
        gp = torch.cat(gps) if ctx.has_p else None
        ctx.stats.backward = {"contact": infos}
        ctx.stats.seconds_backward += time.perf_counter() - t0
        return torch.cat(gAs), gp, None, None, None


def simulate_contact(solver, A: torch.Tensor, bone_targets: torch.Tensor | None, x0: np.ndarray,
                     stats: LayerStats | None = None) -> torch.Tensor:  # fmt: skip
    """Contact-aware equilibria x (T,N,3) [mm] of :class:`physface.contact.ContactSolver`, frame by frame, each
    started from the collision-free state x0[t] (T,N,3); differentiable with respect to A and the bone targets
    through the adjoint of the contact-augmented equilibrium (the differentiable collision of the paper's
    Fig. 16). ``stats`` receives the ContactStats per frame (``contact``) and the adjoint info
    (``backward["contact"]``). A frame whose contact solve or adjoint misses its tolerance raises ConvergenceError
    naming its index in the batch: a gradient is never taken through a non-equilibrium."""
    return _ContactFunction.apply(A, bone_targets, x0, solver, stats if stats is not None else LayerStats())

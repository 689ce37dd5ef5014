"""Quasi-static shape-targeting simulation on a hex lattice: Projective Dynamics forward, DiffPD adjoint.

Energy (paper Eq. 1 and 8; method.md section 2), for nodes ``x`` (N,3):

    E(x) = sum_{e,q} (mu w / 2) ||F_eq - R_eq A_eq||^2 + sum_b (kappa / 2) ||W_b x - p_b||^2

with ``F_eq`` the deformation gradient at Gauss point q of hex e, ``A_eq`` its symmetric actuation,
``R_eq = polar(F_eq A_eq)``, ``w = h^3 / 8``, ``W_b`` the trilinear embedding of attached bone vertices and
``p_b`` their targets (rest positions moved rigidly by the skull or jaw transform). Fixed nodes, when given,
are eliminated (held at rest).

Forward (Bouaziz et al. 2014, Eq. 9 of the paper): local step ``P = polar(F A) A`` at every Gauss point, global
step ``K x = sum mu w G^T P + kappa W^T p`` with the constant ``K = sum mu w G^T G + kappa W^T W`` factored
once. ``K`` acts on each coordinate alike, so one scalar (N,N) factor serves 3 right-hand sides per frame and
frames are extra columns. Anderson acceleration (Peng et al. 2018) with an energy safeguard: a step that raises
the energy is replaced by the plain PD step, which never does. Stop on ``||grad E(x)|| <= rtol ||grad E(rest)||``.

Backward (Du et al. 2022, DiffPD): at equilibrium ``grad E(x*, A, p) = 0``; for ``g = dL/dx*`` solve
``H lam = g`` with ``H = K - Delta``, ``Delta = sum mu w G^T (dP/dF) G`` applied matrix-free through the polar
differential, by conjugate gradients preconditioned with ``K^-1``. Where CG meets negative curvature or does not
converge, the frame falls back to a direct LU solve of the assembled Hessian (counted in ``fallbacks``). Then
``dL/dA_eq = mu w dP/dA_eq^T (G lam)_eq`` and ``dL/dp_b = kappa (W lam)_b``.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import torch

from . import polar as pol
from .config import build_config
from .io import InputError
from .lattice import HexMesh, gauss_gradients
from .linsolve import Factor, minres_solve, solve_symmetric

log = logging.getLogger("physface.sim")
_kernel = None  # physface._local_kernel once imported, False where numba is not importable


class ConvergenceError(RuntimeError):
    """The solver did not reach its tolerance (or diverged) for some frames."""

    def __init__(self, what: str, frames, residuals):
        self.frames = [int(f) for f in frames]
        self.residuals = [float(r) for r in residuals]
        pairs = ", ".join(f"frame {f}: {r:.3g}" for f, r in zip(self.frames[:10], self.residuals[:10]))
        more = "" if len(self.frames) <= 10 else f" (+{len(self.frames) - 10} more)"
        super().__init__(f"{what} failed for {len(self.frames)} frame(s): {pairs}{more}")


class SingularLattice(InputError):
    """Lattice pieces that nothing holds (no fixed node, no bone attachment): bad input, not a solver failure."""

    def __init__(self, problem: str):
        super().__init__(None, problem)


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings (config key ``simulate``); every field documented in the config schema."""

    mu: float = 1.0
    """Shape-targeting stiffness [energy / mm^3]; only its ratio to the attachment stiffness matters."""
    attachment_weight: float = 100.0
    """Bone attachment stiffness per bone vertex, kappa = attachment_weight * mu * h."""
    rtol: float = 1e-6
    """Forward stop: ||grad E(x)|| <= rtol * ||grad E(rest)||."""
    max_iter: int = 2000
    """Forward iteration cap; frames not converged by then raise ConvergenceError."""
    anderson: int = 10
    """Anderson history size (0 = plain Projective Dynamics)."""
    adjoint_rtol: float = 1e-6
    """Backward stop: ||H lam - g|| <= adjoint_rtol * ||g||."""
    adjoint_max_iter: int = 500
    """Iteration cap of the adjoint's CG, and of MINRES where CG stops short, before the direct solve."""
    polar_tol: float | None = None
    """Error bound of the polar rotations (max abs entry); None: rtol / 100, so the local step's error stays
    well below the forward tolerance."""
    backend: str = "auto"
    """Sparse Cholesky backend: auto, cholmod, cholespy or superlu."""

    @classmethod
    def from_dict(cls, d: dict | None) -> SimConfig:
        return build_config(cls, d, "simulate")


@dataclass
class SolveInfo:
    """Per-frame statistics of one forward solve (arrays of length T) plus the time split [s]."""

    iterations: np.ndarray
    residual: np.ndarray
    energy: np.ndarray
    converged: np.ndarray
    safeguard_rejections: int = 0
    seconds: dict = field(default_factory=dict)


@dataclass
class Equilibrium:
    """What the adjoint needs from a converged forward solve (component layout (3,3,T,H,8))."""

    x: torch.Tensor  # (T,N,3)
    A: torch.Tensor  # (3,3,T,H,8)
    F: torch.Tensor
    R: torch.Tensor
    Minv: torch.Tensor | None = None
    C: torch.Tensor | None = None  # dP/dF per Gauss point, (9,9,T,H,8): C[a, b] = dP_a / dF_b (row-major 3x3)


class ShapeTargetingSim:
    """The static part of a simulation: lattice, attachments, the factored global matrix.

    hexmesh : the lattice (N nodes, H hexes)
    attachment : sparse (B,N) trilinear weights of attached bone vertices, or None
    fixed_nodes : (n_fixed,) node indices held at rest, or None
    One instance per identity: build once (one factorization), reuse for every frame, forward and backward.
    """

    def __init__(
        self,
        hexmesh: HexMesh,
        config: SimConfig = SimConfig(),
        attachment: sp.spmatrix | None = None,
        fixed_nodes: np.ndarray | None = None,
        device: str | torch.device = "cpu",
    ):
        self.mesh, self.config = hexmesh, config
        self.device = torch.device(device)
        self.dtype = torch.float64
        N, H, h = hexmesh.n_nodes, hexmesh.n_hexes, hexmesh.spacing
        self.N, self.H = N, H
        self.w = h**3 / 8.0
        self.mu = float(config.mu)
        self.polar_tol = config.polar_tol if config.polar_tol is not None else max(config.rtol * 1e-2, 1e-15)
        self.kappa = float(config.attachment_weight) * self.mu * h
        dev = dict(device=self.device, dtype=self.dtype)
        self.D = torch.as_tensor(gauss_gradients(h), **dev)  # (8 q, 3 j, 8 k)
        self.hexes = torch.as_tensor(hexmesh.hexes, device=self.device)
        self.D_table = self.D.permute(1, 0, 2).reshape(24, 8).contiguous()  # (j q) x k
        H8 = 8 * H
        scatter = sp.csr_matrix((np.ones(H8), (hexmesh.hexes.ravel(), np.arange(H8))), shape=(N, H8))
        self.scatter = _torch_csr(scatter, self.device)  # corner slot -> node
        self.rest = torch.as_tensor(hexmesh.nodes, **dev)

        fixed = np.zeros(N, bool)
        if fixed_nodes is not None and len(fixed_nodes):
            fixed_nodes = np.asarray(fixed_nodes, np.int64)
            if fixed_nodes.min() < 0 or fixed_nodes.max() >= N:
                raise ValueError(f"fixed node indices out of range [0, {N})")
            fixed[fixed_nodes] = True
        self.fixed_mask = fixed
        self.free = torch.as_tensor(np.flatnonzero(~fixed), device=self.device)
        self.n_free = int((~fixed).sum())

        K = self._elastic_laplacian()
        if attachment is not None:
            attachment = sp.csr_matrix(attachment)
            if attachment.shape[1] != N:
                raise ValueError(f"attachment matrix must have {N} columns, got {attachment.shape}")
            K = K + self.kappa * (attachment.T @ attachment)
            self.W = _torch_csr(attachment, self.device)
            self.WT = _torch_csr(attachment.T.tocsr(), self.device)
            self.n_bone = attachment.shape[0]
            self.bone_rest = torch.as_tensor(attachment @ hexmesh.nodes, **dev)
        else:
            self.W = self.WT = None
            self.n_bone = 0
            self.bone_rest = None
        self._check_anchored(attachment)
        K = sp.csr_matrix(K)
        free_np = np.flatnonzero(~fixed)
        Kff = K[free_np][:, free_np]
        # coupling of free nodes to the fixed ones (held at rest): K_fc x_c, moved to the right-hand side
        Kfc_xc = K[free_np][:, np.flatnonzero(fixed)] @ hexmesh.nodes[fixed]
        self.fixed_coupling = torch.as_tensor(np.asarray(Kfc_xc).reshape(-1, 3), **dev)
        self.K_ff = _torch_csr(Kff.tocsr(), self.device)
        self.K_ff_scipy = Kff.tocsc()
        # below this a gradient norm is round-off, whatever rtol says: the larger of a uniform 1e-13 strain's
        # gradient and 1e-13 of the forces K x that cancel in grad = K x - b at positions of this size
        # (coordinates far from the origin and stiff attachments raise the round-off)
        free_np_rest = hexmesh.nodes[free_np]
        kx = np.linalg.norm(np.asarray(Kff @ free_np_rest))
        self.gradient_floor = max(1e-13 * self.mu * h**2 * np.sqrt(3 * max(self.n_free, 1)), 1e-13 * kx)
        self.factor = Factor(Kff, backend=config.backend, device=self.device)
        log.info(
            "lattice %d nodes (%d free), %d hexes; factored with %s in %.3f s",
            N,
            self.n_free,
            H,
            self.factor.backend,
            self.factor.factor_seconds,
        )

    # ---------------------------------------------------------------- assembly
    def _elastic_laplacian(self) -> sp.csr_matrix:
        """Scalar (N,N) ``sum_{e,q} mu w D_q^T D_q`` (the same 8x8 block for every hex)."""
        D = gauss_gradients(self.mesh.spacing)
        Ke = self.mu * self.w * np.einsum("qjk,qjl->kl", D, D)  # (8,8)
        hx = self.mesh.hexes
        rows = np.repeat(hx, 8, axis=1).ravel()
        cols = np.tile(hx, (1, 8)).ravel()
        vals = np.tile(Ke.ravel(), len(hx))
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.N, self.N))

    def _check_anchored(self, attachment) -> None:
        """Every connected piece of the lattice needs an attachment or a fixed node, or K is singular."""
        n, labels = self.mesh.components()
        anchored_nodes = self.fixed_mask.copy()
        if attachment is not None:
            anchored_nodes |= np.asarray(abs(attachment).sum(axis=0)).ravel() > 0
        node_label = np.full(self.N, -1)
        node_label[self.mesh.hexes.ravel()] = np.repeat(labels, 8)
        anchored = np.zeros(n, bool)
        anchored[node_label[anchored_nodes & (node_label >= 0)]] = True
        if not anchored.all():
            sizes = np.bincount(labels, minlength=n)
            free_pieces = np.flatnonzero(~anchored)
            raise SingularLattice(
                f"{len(free_pieces)} of {n} lattice pieces have neither fixed nodes nor bone attachments "
                f"(hex counts {sizes[free_pieces][:5].tolist()}); the quasi-static problem is singular there"
            )

    # ---------------------------------------------------------------- kinematics
    def deformation_gradient(self, x: torch.Tensor) -> torch.Tensor:
        """x (T,N,3) -> F (3,3,T,H,8): F[c,j] = sum_k x[hex_k, c] D_q[j,k]."""
        X = x[:, self.hexes]  # (T,H,8,3)
        return torch.einsum("thkc,qjk->cjthq", X, self.D)

    def divergence(self, P: torch.Tensor) -> torch.Tensor:
        """The transpose of :meth:`deformation_gradient`, weighted by mu w: (3,3,T,H,8) -> (T,N,3).

        Per-corner forces by one dense matmul with the (24,8) gradient table, then a sparse (N, 8H) scatter.
        """
        T = P.shape[2]
        f = P.permute(2, 3, 0, 1, 4).reshape(T * self.H * 3, 24) @ self.D_table  # (t,h,c | k)
        return self._gather_corners(f.reshape(T, self.H, 3, 8).permute(1, 3, 2, 0))

    def _gather_corners(self, f: torch.Tensor) -> torch.Tensor:
        """Per-corner forces (H,8,3,T) summed onto the nodes and weighted by mu w -> (T,N,3)."""
        T = f.shape[3]
        b = self.scatter @ f.reshape(self.H * 8, 3 * T)
        return b.reshape(self.N, 3, T).permute(2, 0, 1) * (self.mu * self.w)

    def embed(self, W: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Sparse (V,n) torch matrix applied to every frame of x (T,n,3) -> (T,V,3)."""
        T, n = x.shape[:2]
        xs = x.permute(1, 0, 2).reshape(n, 3 * T)
        return (W @ xs).reshape(-1, T, 3).permute(1, 0, 2)

    def _K_apply(self, v: torch.Tensor) -> torch.Tensor:
        """Free-DOF K times v (T, n_free, 3)."""
        return self.embed(self.K_ff, v)

    def _solve(self, b: torch.Tensor) -> torch.Tensor:
        """K_ff^-1 b for b (T, n_free, 3)."""
        T = b.shape[0]
        y = self.factor.solve(b.permute(1, 0, 2).reshape(self.n_free, 3 * T))
        return y.reshape(self.n_free, T, 3).permute(1, 0, 2)

    def _full(self, xf: torch.Tensor) -> torch.Tensor:
        """Free coordinates (T,n_free,3) -> all nodes (T,N,3), fixed nodes at rest."""
        if self.n_free == self.N:
            return xf
        x = self.rest.expand(xf.shape[0], -1, -1).clone()
        x[:, self.free] = xf
        return x

    # ---------------------------------------------------------------- local step
    def local_step(self, x: torch.Tensor, A: torch.Tensor, p: torch.Tensor | None, R0=None):
        """Projection at every Gauss point. Returns (F, R, E per frame, b (T,n_free,3), grad (T,n_free,3)).

        ``b`` is the global right-hand side ``G^T mu w P + kappa W^T p`` restricted to free nodes (with the
        fixed nodes' coupling moved over) and ``grad = K x - b`` the energy gradient on free nodes.
        """
        if R0 is not None and self._kernel_applies(x, A, R0):
            F, R, E, b = self._compiled_projection(x, A, R0)
        else:
            F = self.deformation_gradient(x)
            M = pol.matmul(F, A)
            R, _ = pol.polar_rotation(M, R0, tol=self.polar_tol)
            P = pol.matmul(R, A)
            E = 0.5 * self.mu * self.w * ((F - P) ** 2).sum(dim=(0, 1, 3, 4))
            b = self.divergence(P)
        if p is not None:
            Wx = self.embed(self.W, x)
            E = E + 0.5 * self.kappa * ((Wx - p) ** 2).sum(dim=(1, 2))
            b = b + self.kappa * self.embed(self.WT, p)
        bf = b[:, self.free] - self.fixed_coupling
        grad = self._K_apply(x[:, self.free]) - bf
        return F, R, E, bf, grad

    #: the warm-started projections of the forward take the compiled loop (physface._local_kernel) where it
    #: applies: float64 on the CPU, no input that records gradients. False: always the torch operations (the
    #: reference).
    use_kernel: bool = True

    def _kernel_applies(self, x: torch.Tensor, A: torch.Tensor, R0: torch.Tensor) -> bool:
        global _kernel
        if not self.use_kernel or self.device.type != "cpu" or self.dtype != torch.float64:
            return False
        if x.requires_grad or A.requires_grad or R0.requires_grad:  # (numpy views of them are refused, too)
            return False
        if _kernel is None:
            try:
                from . import _local_kernel as _kernel
            except ImportError as err:  # numba missing or broken: the torch operations do the same, slower
                log.warning("numba is not importable (%s): the local step runs on torch operations", err)
                _kernel = False
        return _kernel is not False

    def _compiled_projection(self, x: torch.Tensor, A: torch.Tensor, R0: torch.Tensor):
        """:meth:`local_step`'s F, R, E per frame and ``G^T mu w P`` (T,N,3) from the compiled loop; the points it
        flags (warm iteration not safe) are redone on the cold path as in :func:`physface.polar.polar_rotation`."""
        T, H = x.shape[0], self.H
        shape = (3, 3, T, H, 8)
        F, R, P = (torch.empty(shape, dtype=self.dtype) for _ in range(3))
        e = torch.empty(T * H * 8, dtype=self.dtype)
        unsafe = torch.empty(T * H * 8, dtype=torch.bool)
        force = torch.empty((H, 8, 3, T), dtype=self.dtype)
        flat = (3, 3, -1)
        _kernel.local_step(
            x.contiguous().numpy(), self.hexes.numpy(), self.D.numpy(), A.contiguous().reshape(flat).numpy(),
            R0.contiguous().reshape(flat).numpy(), self.polar_tol**0.5, pol.MAX_ITER, F.reshape(flat).numpy(),
            R.reshape(flat).numpy(), P.reshape(flat).numpy(), e.numpy(), unsafe.numpy(), force.numpy(),
        )  # fmt: skip
        if bool(unsafe.any()):
            idx = unsafe.nonzero().squeeze(1)
            Ff, Rf, Pf, Af = (t.reshape(flat) for t in (F, R, P, A))
            Rf[:, :, idx] = pol.polar_rotation(pol.matmul(Ff[:, :, idx], Af[:, :, idx]), None, tol=self.polar_tol)[0]
            Pf[:, :, idx] = pol.matmul(Rf[:, :, idx], Af[:, :, idx])
            e[idx] = ((Ff[:, :, idx] - Pf[:, :, idx]) ** 2).sum(dim=(0, 1))
            b = self.divergence(P)
        else:
            b = self._gather_corners(force)
        E = 0.5 * self.mu * self.w * e.reshape(T, -1).sum(1)
        return F, R, E, b

    # ---------------------------------------------------------------- input checks
    def _prepare(self, A: torch.Tensor, p: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """A (T,H,8,3,3) -> component layout (3,3,T,H,8); p (T,B,3) checked (or the rest targets)."""
        if A.dim() != 5 or A.shape[1:] != (self.H, 8, 3, 3):
            raise ValueError(f"actuation must be (T,{self.H},8,3,3), got {tuple(A.shape)}")
        A = A.to(device=self.device, dtype=self.dtype)
        if not torch.isfinite(A).all():
            frames = torch.nonzero(~torch.isfinite(A).reshape(A.shape[0], -1).all(1)).ravel().tolist()
            raise ConvergenceError("input check (non-finite actuation)", frames, [float("nan")] * len(frames))
        Ac = A.permute(3, 4, 0, 1, 2).contiguous()
        Ac = 0.5 * (Ac + Ac.transpose(0, 1))
        if self.W is None:
            if p is not None:
                raise ValueError("bone targets given but the simulator has no bone attachment")
            return Ac, None
        T = A.shape[0]
        if p is None:
            p = self.bone_rest.expand(T, -1, -1)
        if p.shape != (T, self.n_bone, 3):
            raise ValueError(f"bone targets must be ({T},{self.n_bone},3), got {tuple(p.shape)}")
        return Ac, p.to(device=self.device, dtype=self.dtype)

    # ---------------------------------------------------------------- forward
    def forward(
        self,
        A: torch.Tensor,
        bone_targets: torch.Tensor | None = None,
        x0: torch.Tensor | None = None,
        raise_on_failure: bool = True,
    ) -> tuple[torch.Tensor, SolveInfo, Equilibrium]:
        """Solve for the equilibrium of every frame.

        A : (T,H,8,3,3) symmetric actuations; bone_targets : (T,B,3) [mm] or None (rest targets);
        x0 : (T,N,3) warm start [mm] or None (rest shape).
        Returns x (T,N,3) [mm], the per-frame :class:`SolveInfo` and the :class:`Equilibrium` for the adjoint.
        """
        cfg = self.config
        with torch.no_grad():
            A, p = self._prepare(A, bone_targets)
            T = A.shape[2]
            t_local = t_solve = 0.0
            t0 = time.perf_counter()
            rest = self.rest.expand(T, -1, -1)
            F, R, E, b, grad = self.local_step(rest, A, p)
            ref = grad.flatten(1).norm(dim=1)
            scale = ref.clamp_min(self.gradient_floor)
            if x0 is None:
                x = rest.clone()
            else:
                if x0.shape != (T, self.N, 3):
                    raise ValueError(f"warm start must be ({T},{self.N},3), got {tuple(x0.shape)}")
                x = x0.to(device=self.device, dtype=self.dtype).clone()
                F, R, E, b, grad = self.local_step(x, A, p)
            t_local += time.perf_counter() - t0
            xf = x[:, self.free]
            res = grad.flatten(1).norm(dim=1) / scale
            iterations = torch.zeros(T, dtype=torch.int64, device=self.device)
            # the frames still iterating (the working set): a converged frame leaves it, its state written to the
            # full-batch outputs, so the next iterations cost only the frames that are left
            out = {"xf": xf.clone(), "F": F.clone(), "R": R.clone(), "E": E.clone(), "res": res.clone()}
            work = torch.arange(T, device=self.device)
            Aw, pw, sw = A, p, scale
            m = cfg.anderson
            dF_hist: list[torch.Tensor] = []
            dG_hist: list[torch.Tensor] = []
            f_prev = g_prev = None
            rejections = 0

            def met(res, scale):  # the forward stop, per frame
                return (res <= cfg.rtol) | (res * scale <= self.gradient_floor)

            def retire(done):  # write the frames `done` of the working set to the outputs
                j = work[done]
                out["xf"][j], out["F"][:, :, j], out["R"][:, :, j] = xf[done], F[:, :, done], R[:, :, done]
                out["E"][j], out["res"][j] = E[done], res[done]

            for _ in range(cfg.max_iter):
                done = met(res, sw)
                if bool(done.any()):
                    retire(done)
                    keep = (~done).nonzero().ravel()
                    work, xf, F, R, E, b, res, sw = (work[keep], xf[keep], F[:, :, keep], R[:, :, keep], E[keep],
                                                     b[keep], res[keep], sw[keep])  # fmt: skip
                    Aw, pw = Aw[:, :, keep], _sel(pw, keep)
                    dF_hist, dG_hist = [h[keep] for h in dF_hist], [h[keep] for h in dG_hist]
                    if f_prev is not None:
                        f_prev, g_prev = f_prev[keep], g_prev[keep]
                if not len(work):
                    break
                t1 = time.perf_counter()
                g = self._solve(b)  # plain PD iterate
                t_solve += time.perf_counter() - t1
                fcur = (g - xf).flatten(1)
                x_new = g
                if m > 0:
                    if f_prev is not None:
                        dF_hist.append(fcur - f_prev)
                        dG_hist.append((g - g_prev).flatten(1))
                        if len(dF_hist) > m:
                            dF_hist.pop(0)
                            dG_hist.pop(0)
                    f_prev, g_prev = fcur, g
                    if dF_hist:
                        x_new = g - _anderson_correction(dF_hist, dG_hist, fcur).reshape(g.shape)
                t1 = time.perf_counter()
                Fn, Rn, En, bn, gradn = self.local_step(self._full(x_new), Aw, pw, R0=R)
                if m > 0 and dF_hist:
                    worse = En > E + 1e-12 * E.abs().clamp_min(1e-300)
                    if bool(worse.any()):
                        rejections += int(worse.sum())
                        idx = worse.nonzero().ravel()
                        x_new = x_new.clone()
                        x_new[idx] = g[idx]
                        Fs, Rs, Es, bs, grads = self.local_step(
                            self._full(g[idx]), Aw[:, :, idx], _sel(pw, idx), R0=R[:, :, idx]
                        )
                        Fn[:, :, idx], Rn[:, :, idx], En[idx], bn[idx], gradn[idx] = Fs, Rs, Es, bs, grads
                        # restart the history of those frames
                        for hist in (dF_hist, dG_hist):
                            for hk in hist:
                                hk[idx] = 0.0
                t_local += time.perf_counter() - t1
                xf, F, R, E, b = x_new, Fn, Rn, En, bn
                iterations[work] += 1
                res = gradn.flatten(1).norm(dim=1) / sw
                if not bool(torch.isfinite(res).all()):
                    break
            retire(torch.ones(len(work), dtype=torch.bool, device=self.device))
            xf, F, R, E, res = out["xf"], out["F"], out["R"], out["E"], out["res"]
            converged = met(res, scale)
            x = self._full(xf)
            res_c = res.cpu()
            info = SolveInfo(
                iterations=iterations.cpu().numpy(),
                residual=res_c.numpy(),
                energy=E.cpu().numpy(),
                converged=converged.cpu().numpy(),
                safeguard_rejections=rejections,
                seconds={"local": t_local, "solve": t_solve, "total": time.perf_counter() - t0},
            )
            bad = ~info.converged | ~np.isfinite(info.residual)
            if bad.any() and raise_on_failure:
                raise ConvergenceError("forward solve", np.flatnonzero(bad), info.residual[bad])
            if bad.any():
                log.warning("forward solve did not converge for frames %s", np.flatnonzero(bad).tolist())
            return x, info, Equilibrium(x=x, A=A, F=F, R=R)

    # ---------------------------------------------------------------- backward
    def _prepare_adjoint(self, eq: Equilibrium) -> None:
        """Cache the polar differential operator and the 9x9 projection Jacobian of every Gauss point."""
        if eq.Minv is None:
            M = pol.matmul(eq.F, eq.A)
            eq.Minv = pol.polar_differential_operator(eq.R, M)
        if eq.C is None:
            eq.C = projection_jacobian(eq.R, eq.A, eq.Minv)

    def dP_dF(self, eq: Equilibrium, dF: torch.Tensor) -> torch.Tensor:
        """Directional derivative of the projection P = polar(F A) A along dF (3,3,T,H,8)."""
        dR = pol.polar_jvp(eq.R, eq.Minv, pol.matmul(dF, eq.A))
        return pol.matmul(dR, eq.A)

    def hessian_apply(self, eq: Equilibrium, v: torch.Tensor) -> torch.Tensor:
        """H v on free DOFs for v (T,n_free,3): ``K v - G^T mu w dP/dF G v`` (dP/dF from the 9x9 cache)."""
        dF = self.deformation_gradient(self._full_zero(v)).reshape(9, *eq.C.shape[2:])
        dP = torch.empty_like(dF)
        for a in range(9):
            o = dP[a]
            torch.mul(eq.C[a, 0], dF[0], out=o)
            for b in range(1, 9):
                o.addcmul_(eq.C[a, b], dF[b])
        delta = self.divergence(dP.reshape(3, 3, *dP.shape[1:]))[:, self.free]
        return self._K_apply(v) - delta

    def _full_zero(self, vf: torch.Tensor) -> torch.Tensor:
        if self.n_free == self.N:
            return vf
        v = torch.zeros(vf.shape[0], self.N, 3, dtype=vf.dtype, device=vf.device)
        v[:, self.free] = vf
        return v

    def adjoint(self, eq: Equilibrium, g: torch.Tensor, rtol: float | None = None) -> tuple[torch.Tensor, dict]:
        """Solve ``H lam = g`` (free DOFs) for the upstream gradient g (T,N,3). Returns lam (T,N,3), stats."""
        rtol = self.config.adjoint_rtol if rtol is None else rtol
        self._prepare_adjoint(eq)
        t0 = time.perf_counter()
        gf = g.to(self.dtype)[:, self.free]
        T = gf.shape[0]
        lam = torch.zeros_like(gf)
        r = gf.clone()
        gnorm = gf.flatten(1).norm(dim=1)
        z = self._solve(r)
        pdir = z.clone()
        rz = (r * z).flatten(1).sum(1)
        done = gnorm == 0
        failed = torch.zeros(T, dtype=torch.bool, device=gf.device)
        its = torch.zeros(T, dtype=torch.int64, device=gf.device)
        for _ in range(self.config.adjoint_max_iter):
            if bool((done | failed).all()):
                break
            act = ~(done | failed)
            Hp = self.hessian_apply(eq, pdir)
            pHp = (pdir * Hp).flatten(1).sum(1)
            failed = failed | (act & (pHp <= 0))
            act = ~(done | failed)
            alpha = torch.where(act, rz / torch.where(pHp > 0, pHp, 1.0), 0.0)
            lam = lam + alpha[:, None, None] * pdir
            r = r - alpha[:, None, None] * Hp
            its += act.long()
            rel = r.flatten(1).norm(dim=1) / gnorm.clamp_min(1e-300)
            done = done | (act & (rel <= rtol))
            z = self._solve(r)
            rz_new = (r * z).flatten(1).sum(1)
            beta = torch.where(act, rz_new / torch.where(rz != 0, rz, 1.0), 0.0)
            pdir = z + beta[:, None, None] * pdir
            rz = rz_new
        fallback_frames = (~done).nonzero().ravel().tolist()
        reasons = []
        for t in fallback_frames:
            why = f"non-positive curvature at CG iteration {int(its[t]) + 1}" if failed[t] else "the CG cap"
            lam_t, k = self._minres_adjoint(eq, t, gf[t], rtol)
            if lam_t is not None:
                lam[t] = lam_t
                reasons.append(f"frame {t}: {why}, MINRES in {k} iterations")
                continue
            lam[t], backend = self._direct_adjoint(eq, t, gf[t])
            solved = "positive definite" if backend == "cholmod" else backend
            reasons.append(f"frame {t}: {why}, MINRES stopped at {k} iterations, {solved}")
        stats = {
            "iterations": its.cpu().numpy(),
            "fallbacks": len(fallback_frames),
            "fallback_frames": fallback_frames,
            "fallback_reasons": reasons,
            "seconds": time.perf_counter() - t0,
        }
        if fallback_frames:
            log.info("adjoint: CG stopped short (%s)", "; ".join(reasons))
        return self._full_zero(lam), stats

    def assemble_hessian(self, eq: Equilibrium, t: int) -> sp.csr_matrix:
        """Assembled (3 n_free, 3 n_free) Hessian of frame t (DOF order node-major: 3*i + c)."""
        self._prepare_adjoint(eq)
        H_, D = self.H, self.D
        C = eq.C[:, :, t].permute(2, 3, 0, 1)  # (H,8,9 out,9 in)
        # B_q: (9, 24) maps hex corner coordinates (k, c) to F[c, j]
        B = torch.zeros(8, 3, 3, 8, 3, dtype=self.dtype, device=self.device)  # q, c, j, k, c'
        for c in range(3):
            B[:, c, :, :, c] = D
        B = B.reshape(8, 9, 24)
        I9 = torch.eye(9, dtype=self.dtype, device=self.device)
        blocks = torch.einsum("qak,hqab,qbl->hkl", B, I9 - C, B) * (self.mu * self.w)  # (H,24,24)
        dof = (3 * self.hexes[:, :, None] + torch.arange(3, device=self.device)).reshape(H_, 24)
        rows = dof[:, :, None].expand(H_, 24, 24).reshape(-1).cpu().numpy()
        colz = dof[:, None, :].expand(H_, 24, 24).reshape(-1).cpu().numpy()
        Hel = sp.csr_matrix((blocks.reshape(-1).cpu().numpy(), (rows, colz)), shape=(3 * self.N, 3 * self.N))
        if self.W is not None:
            Wsp = _scipy_csr(self.W)
            Hel = Hel + sp.kron(self.kappa * (Wsp.T @ Wsp), sp.identity(3), format="csr")
        free_dof = (3 * self.free.cpu().numpy()[:, None] + np.arange(3)).ravel()
        return Hel[free_dof][:, free_dof].tocsr()

    def _minres_adjoint(self, eq: Equilibrium, t: int, gf: torch.Tensor, rtol: float):
        """Frame t's adjoint by MINRES (:func:`physface.linsolve.minres_solve`), matrix-free and preconditioned by
        the prefactored K, for a Hessian that CG cannot take: MINRES needs H symmetric only, not positive definite
        (an equilibrium of the non-convex shape-targeting energy whose Hessian is indefinite). Returns
        (lam (n_free,3), iterations), or (None, iterations) when ``||H lam - g|| <= rtol ||g||`` is not met within
        ``adjoint_max_iter``."""
        eq_t = Equilibrium(x=eq.x[t : t + 1], A=eq.A[:, :, t : t + 1], F=eq.F[:, :, t : t + 1],
                           R=eq.R[:, :, t : t + 1], C=eq.C[:, :, t : t + 1])  # fmt: skip
        shape = (1, self.n_free, 3)

        def as_t(v: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(v, np.float64).reshape(shape), dtype=self.dtype, device=self.device)

        b = gf.reshape(-1).detach().cpu().double().numpy()
        x, its, _ = minres_solve(lambda v: self.hessian_apply(eq_t, as_t(v)).reshape(-1).cpu().numpy(),
                                 lambda v: self._solve(as_t(v)).reshape(-1).cpu().numpy(), b, rtol,
                                 self.config.adjoint_max_iter)  # fmt: skip
        if x is None:
            return None, its
        return torch.as_tensor(x, dtype=self.dtype, device=self.device).reshape(-1, 3), its

    def _direct_adjoint(self, eq: Equilibrium, t: int, gf: torch.Tensor) -> tuple[torch.Tensor, str]:
        """Frame t's adjoint by a direct solve of its assembled Hessian (:func:`physface.linsolve.solve_symmetric`:
        CHOLMOD where the Hessian is positive definite, else SuperLU). Returns (lam (n_free,3), the backend)."""
        x, backend = solve_symmetric(self.assemble_hessian(eq, t), gf.reshape(-1).detach().cpu().double().numpy())
        return torch.as_tensor(x, device=self.device, dtype=self.dtype).reshape(-1, 3), backend

    def parameter_gradients(self, eq: Equilibrium, lam: torch.Tensor, p_given: bool = True):
        """dL/dA (T,H,8,3,3), symmetrized, and dL/dp (T,B,3) from the adjoint solution lam (T,N,3)."""
        self._prepare_adjoint(eq)
        Lam = self.deformation_gradient(lam) * (self.mu * self.w)
        R, A, F = eq.R, eq.A, eq.F
        Rt = pol.transpose(R)
        Y = pol.matmul(pol.matmul(Rt, Lam), A)  # R^T Lam A^T (A symmetric)
        w = (eq.Minv * pol.vee(Y).unsqueeze(0)).sum(1)
        gA = pol.matmul(Rt, Lam) + pol.matmul(pol.matmul(pol.transpose(F), R), pol.hat(w))
        gA = 0.5 * (gA + pol.transpose(gA))
        gA = gA.permute(2, 3, 4, 0, 1)
        gp = None
        if self.W is not None and p_given:
            gp = self.kappa * self.embed(self.W, lam)
        return gA, gp


def projection_jacobian(R: torch.Tensor, A: torch.Tensor, Minv: torch.Tensor) -> torch.Tensor:
    """dP/dF of the shape-targeting projection ``P = polar(F A) A`` per Gauss point: (9,9,*b).

    For ``dF = e_i e_j^T``: ``R^T dF A = r_i a_j^T`` (r_i, a_j rows i of R and j of A), so
    ``w = Minv (a_j x r_i)`` and ``dP = R [w]_x A = sum_m w_m Z_m`` with the three ``Z_m = R [e_m]_x A``.
    """
    shape = A.shape[2:]
    eye = torch.eye(3, dtype=A.dtype, device=A.device)
    Z = [pol.matmul(R, pol.matmul(pol.hat(eye[m].reshape(3, *([1] * len(shape))).expand(3, *shape)), A))
         for m in range(3)]  # fmt: skip
    C = torch.empty(9, 9, *shape, dtype=A.dtype, device=A.device)
    for i in range(3):
        r = R[i]
        for j in range(3):
            a = A[j]
            cross = torch.stack([a[1] * r[2] - a[2] * r[1], a[2] * r[0] - a[0] * r[2], a[0] * r[1] - a[1] * r[0]])
            w = (Minv * cross.unsqueeze(0)).sum(1)
            Cb = C[:, 3 * i + j].reshape(3, 3, *shape)
            torch.mul(Z[0], w[0], out=Cb)
            Cb.addcmul_(Z[1], w[1])
            Cb.addcmul_(Z[2], w[2])
    return C


def _sel(p, idx):
    return None if p is None else p[idx]


def _anderson_correction(dF: list[torch.Tensor], dG: list[torch.Tensor], f: torch.Tensor) -> torch.Tensor:
    """Per-frame least squares ``gamma = argmin ||f - dF gamma||``; returns ``dG gamma`` (T, n)."""
    Fm = torch.stack(dF, dim=2)  # (T,n,m)
    Gm = torch.stack(dG, dim=2)
    FtF = Fm.transpose(1, 2) @ Fm
    reg = 1e-10 * FtF.diagonal(dim1=1, dim2=2).sum(1).clamp_min(1e-300)
    FtF = FtF + reg[:, None, None] * torch.eye(FtF.shape[1], dtype=f.dtype, device=f.device)
    gamma = torch.linalg.solve(FtF, (Fm.transpose(1, 2) @ f.unsqueeze(2)))
    return (Gm @ gamma).squeeze(2)


def _torch_csr(M: sp.spmatrix, device) -> torch.Tensor:
    M = sp.csr_matrix(M)
    return torch.sparse_csr_tensor(
        torch.as_tensor(M.indptr, dtype=torch.int64),
        torch.as_tensor(M.indices, dtype=torch.int64),
        torch.as_tensor(M.data, dtype=torch.float64),
        size=M.shape,
    ).to(device)


warnings.filterwarnings("ignore", message="Sparse (CSR tensor support is in beta|invariant checks)")


def _scipy_csr(M: torch.Tensor) -> sp.csr_matrix:
    return sp.csr_matrix(
        (M.values().cpu().numpy(), M.col_indices().cpu().numpy(), M.crow_indices().cpu().numpy()),
        shape=M.shape,
    )

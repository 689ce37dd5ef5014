"""Contact-aware quasi-static solve with the IPC Toolkit (paper section 4.4, Eq. 10-13; method.md section 3).

Solves ``min_x E(x) + kappa_B B(W_c x)`` per frame, where E is the shape-targeting + attachment energy of
:class:`physface.sim.ShapeTargetingSim`, ``p = W_c x`` the collision proxy (the collision-prone part of the
embedded face, e.g. the lips) and B ipctk's clamped log barrier over its vertex-triangle and edge-edge pairs
closer than ``dhat``. Every iteration is a Newton step: the direction solves
``(K - Delta + W_c^T hess(B) W_c) dx = -grad`` by conjugate gradients preconditioned with the prefactored K
(truncated at negative curvature), the barrier Hessian PSD-projected by ipctk; the step is capped (length and
ipctk's CCD ``compute_collision_free_stepsize``) and a backtracking line search on the total energy keeps it
decreasing. Barrier stiffness: ipctk's adaptive ``initial_barrier_stiffness`` / ``update_barrier_stiffness``.

A frame must start collision-free (the previous frame's result or the rest shape); the barrier and CCD keep
every iterate collision-free. The barrier and CCD come from ipctk: nothing here re-implements them.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import torch

from .config import build_config
from .io import InputError
from .linsolve import minres_solve, solve_symmetric
from .sim import ConvergenceError, Equilibrium, ShapeTargetingSim

log = logging.getLogger("physface.contact")


def ipc_toolkit():
    """The ipctk module, its thread pool (TBB) limited to torch's thread count: the stage's ``--threads``, which the
    workflow sets to the job's declared threads (ipctk's own default is every core, which oversubscribes a node
    shared by side-by-side jobs)."""
    import ipctk

    n = torch.get_num_threads()
    if ipctk.get_num_threads() != n:
        ipctk.set_num_threads(n)
    return ipctk


@dataclass(frozen=True)
class ContactConfig:
    """Settings of the contact solve (config key ``contact``)."""

    dhat_mm: float = 0.2
    """Barrier activation distance [mm]."""
    barrier_stiffness: float | None = None
    """Fixed barrier stiffness, or None for ipctk's adaptive stiffness."""
    rtol: float = 1e-5
    """Stop: ||grad (E + B)|| <= rtol * ||grad E(rest)|| (plus a few iterations without progress)."""
    max_iter: int = 100
    """Newton iteration cap per frame."""
    max_step_mm: float = 1.0
    """Largest node displacement of one iteration [mm] (long CCD sweeps are slow and memory hungry)."""
    cg_max_iter: int = 200
    """Conjugate-gradient cap per Newton direction."""
    friction: float = 0.0
    """Friction coefficient mu at the contacts (0: frictionless); lagged from the previous frame."""
    friction_eps_mm: float = 1e-3
    """Smoothed static friction: sliding below this displacement per frame [mm] counts as sticking."""
    band_mm: float | None = 20.0
    """Collision proxy of the lips: the lip mask grown by this distance on the rest face [mm] (Euclidean), so the
    skin just outside the mask and the mouth's lining behind the lips, which the lips reach when the jaw closes,
    are in the barrier too; None: the whole face surface. Measured on the default press example: at 10 mm 13 of
    30 frames still intersect (the lining 10-12 mm from the mask), at 20 mm none."""
    preconditioner: str = "contact"
    """Of the conjugate gradients of each Newton direction: ``contact`` applies the inverse of the elastic matrix
    plus the barrier's and friction's (PSD-projected) Hessian on the proxy, so the stiff contact terms are in it
    (a low-rank update of the simulator's factorization while few vertices touch, else a factorization per
    iteration); ``elastic`` the simulator's factorization alone (more CG and Newton iterations against stiff
    contacts). Measured on the default press example (id1, 30 frames, beside two training jobs): 1.17 s per frame
    (7.3 Newton iterations) against 2.44 (14.1); with friction 0.5, 3.83 s (18.4) against 11.0 (27.4)."""

    @classmethod
    def from_dict(cls, d: dict | None) -> ContactConfig:
        cfg = build_config(cls, d, "contact")
        if cfg.preconditioner not in ("contact", "elastic"):
            raise ValueError(f"preconditioner must be contact or elastic, got {cfg.preconditioner!r}")
        if not cfg.dhat_mm > 0 or not cfg.max_step_mm > 0 or cfg.max_iter < 1:
            raise ValueError("dhat_mm and max_step_mm must be positive and max_iter >= 1")
        if cfg.band_mm is not None and not cfg.band_mm >= 0:
            raise ValueError("band_mm must be >= 0 (or null: the whole face)")
        return cfg


@dataclass
class ContactStats:
    """Per-frame statistics of a contact solve."""

    iterations: int
    residual: float
    min_distance_mm: float
    n_collisions: int
    barrier_stiffness: float
    seconds: float
    converged: bool
    state: object = field(default=None, repr=False)
    """With ``solve(keep_state=True)``: (Equilibrium, barrier Hessian on the proxy) at the result, for the adjoint."""


def reindexed(tri: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (F,3) of a mesh with ``n_vertices`` vertices as a mesh of their own: the triangles reindexed
    (F,3) int32 and the original vertices they use (Vc,)."""
    used = np.unique(tri)
    remap = np.full(n_vertices, -1)
    remap[used] = np.arange(len(used))
    return remap[tri].astype(np.int32), used


def lip_submesh(faces: np.ndarray, lip_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The face triangles wholly in the lip mask, reindexed (Fc,3) int32, and the face vertices they use (Vc,)."""
    tri = faces[lip_mask[faces].all(axis=1)]
    if len(tri) == 0:
        raise InputError(None, "the lip mask holds no whole triangle of the face")
    return reindexed(tri, len(lip_mask))


def contact_region(face: np.ndarray, lip_mask: np.ndarray, band_mm: float | None) -> np.ndarray:
    """(V,) bool: the face vertices within ``band_mm`` (Euclidean) of the lip mask on the face ``face`` (V,3);
    every vertex when ``band_mm`` is None."""
    from scipy.spatial import cKDTree

    if band_mm is None:
        return np.ones(len(lip_mask), bool)
    lip_mask = np.asarray(lip_mask, bool)
    if not lip_mask.any():
        raise InputError(None, "the lip mask is empty")
    d, _ = cKDTree(face[lip_mask]).query(face, distance_upper_bound=band_mm + 1e-9)
    return d <= band_mm + 1e-9


def rest_intersecting(rest: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the triangles of the surface (rest (V,3), faces (F,3)) that intersect another one of it at rest
    (pymeshlab's per-face self-intersection test). A real head can come so (ICT-FaceKit's mouth corners): contact
    cannot undo what the rest state already has, so the collision proxy and the intersection counts leave them out."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(rest, np.float64), np.asarray(faces, np.int32)))
    ms.apply_filter("compute_selection_by_self_intersections_per_face")
    return np.asarray(ms.current_mesh().face_selection_array(), bool)


def without_rest_intersections(rest: np.ndarray, faces: np.ndarray, what: str = "the face") -> np.ndarray:
    """The triangles that do not intersect the surface at rest; a warning counts the others."""
    bad = rest_intersecting(rest, faces)
    if bad.any():
        log.warning("%d of %d triangles of %s intersect it at rest; contact and the intersection counts leave them "
                    "out", int(bad.sum()), len(faces), what)  # fmt: skip
    return np.asarray(faces)[~bad]


def rest_contact_triangles(rest: np.ndarray, tri: np.ndarray, dhat_mm: float) -> np.ndarray:
    """(F,) bool: the triangles tri (F,3) of the surface ``rest`` (V,3) that the barrier would hold apart at rest,
    found as ipctk's collision candidates within ``dhat_mm``, then again on what is left until none is (every
    triangle holding a vertex of such a pair: the slit of a mouth that tapers shut at its corners)."""
    ipctk = ipc_toolkit()
    bad = np.zeros(len(tri), bool)
    for _ in range(10):
        if bad.all():
            break
        t, used = reindexed(tri[~bad], len(rest))
        P = np.asfortranarray(rest[used], dtype=np.float64)
        mesh = ipctk.CollisionMesh(P, np.asfortranarray(ipctk.edges(t)), np.asfortranarray(t))
        col = ipctk.NormalCollisions()
        col.build(mesh, P, dhat_mm)
        ids = np.unique(np.array([i for k in range(len(col)) for i in col[k].vertex_ids(mesh.edges, mesh.faces)],
                                 dtype=np.int64))  # fmt: skip
        ids = used[ids[ids >= 0]]
        if not len(ids):
            break
        bad[~bad] = np.isin(tri[~bad], ids).any(axis=1)
    return bad


def lip_proxy(W_face: sp.spmatrix, faces: np.ndarray, lip_mask: np.ndarray, band_mm: float | None,
              rest: np.ndarray, dhat_mm: float | None = None):  # fmt: skip
    """Collision proxy of the lips: the rows of the face embedding of the submesh of the lip mask grown by
    ``band_mm`` on the rest face ``rest`` (V,3), its triangles and vertices. It leaves out the triangles that
    intersect the face at rest and, given ``dhat_mm``, those closer than dhat at rest
    (:func:`rest_contact_triangles`): contact cannot undo what the rest state already has, and a barrier on them
    would push the face away from the model's in every frame."""
    if band_mm != 0.0:
        lip_mask = contact_region(rest, lip_mask, band_mm)
    tri, used = lip_submesh(without_rest_intersections(rest, faces), lip_mask)
    if dhat_mm is not None:
        close = rest_contact_triangles(rest, used[tri], dhat_mm)
        if close.any():
            log.warning("%d of %d triangles of the contact proxy lie within dhat_mm = %g of another at rest; contact "
                        "leaves them out", int(close.sum()), len(tri), dhat_mm)  # fmt: skip
            tri, used = lip_submesh(used[tri[~close]], lip_mask)
    return sp.csr_matrix(W_face)[used], tri, used


def surface_intersections(faces_seq: np.ndarray, tri: np.ndarray, lip_mask: np.ndarray | None = None) -> dict:
    """Self-intersection of the whole surface per frame (ipctk's edge-triangle test): faces_seq (T,V,3),
    triangles tri (F,3). Returns {"intersecting": (T,) bool} and, with ``lip_mask`` (V,) bool, which regions
    touch in those frames: "lips" (the lip triangles among themselves), "skin" (the other triangles among
    themselves) and "lips_skin" (neither part alone intersects: the lips against the skin around them)."""
    ipctk = ipc_toolkit()
    faces_seq = np.asarray(faces_seq, np.float64)
    T = len(faces_seq)

    def checker(sub_tri):
        if len(sub_tri) == 0:
            return lambda f: False
        t, used = reindexed(np.asarray(sub_tri), faces_seq.shape[1])
        mesh = ipctk.CollisionMesh(np.asfortranarray(faces_seq[0][used]), np.asfortranarray(ipctk.edges(t)),
                                   np.asfortranarray(t))  # fmt: skip
        return lambda f: bool(ipctk.has_intersections(mesh, np.asfortranarray(f[used])))

    whole = checker(tri)
    out = {"intersecting": np.array([whole(f) for f in faces_seq], bool)}
    if lip_mask is None:
        return out
    in_lips = np.asarray(lip_mask, bool)[tri].all(axis=1)
    lips, skin = checker(tri[in_lips]), checker(tri[~in_lips])
    for k in ("lips", "skin", "lips_skin"):
        out[k] = np.zeros(T, bool)
    for t in np.flatnonzero(out["intersecting"]):
        out["lips"][t], out["skin"][t] = lips(faces_seq[t]), skin(faces_seq[t])
        out["lips_skin"][t] = not (out["lips"][t] or out["skin"][t])
    return out


class ContactSolver:
    """IPC contact on the embedded collision proxy of one lattice.

    sim : the identity's simulator (its factorization is the CG preconditioner)
    proxy_weights : sparse (Vc,N) trilinear weights of the collision proxy vertices
    proxy_faces : (Fc,3) triangles over the proxy vertices
    """

    @classmethod
    def for_lips(cls, sim: ShapeTargetingSim, W_face: sp.spmatrix, faces: np.ndarray, lip_mask: np.ndarray,
                 config: ContactConfig | dict | None = None) -> ContactSolver:  # fmt: skip
        """The solver of the lips: the collision proxy is the embedded face's submesh of the lip mask grown by
        ``config.band_mm`` on the rest face (``W_face`` (V,N) the face embedding, ``faces`` its triangles,
        ``lip_mask`` (V,) bool), less the triangles intersecting or within ``config.dhat_mm`` of each other at
        rest; ``config`` a ContactConfig or its fields. Inference, training, simulate and the generator's truth
        set up contact this one way."""
        cfg = config if isinstance(config, ContactConfig) else ContactConfig.from_dict(config)
        W_face = sp.csr_matrix(W_face)
        Wc, tri, _ = lip_proxy(W_face, faces, lip_mask, cfg.band_mm, W_face @ sim.mesh.nodes, cfg.dhat_mm)
        return cls(sim, Wc, tri, cfg)

    def __init__(self, sim: ShapeTargetingSim, proxy_weights: sp.spmatrix, proxy_faces: np.ndarray,
                 config: ContactConfig = ContactConfig()):  # fmt: skip
        ipctk = ipc_toolkit()
        self.ipctk, self.sim, self.config = ipctk, sim, config
        self.Wc = sp.csr_matrix(proxy_weights)
        if self.Wc.shape[1] != sim.N:
            raise ValueError(f"proxy weights must have {sim.N} columns, got {self.Wc.shape}")
        self.WcT = self.Wc.T.tocsr()
        faces = np.asarray(proxy_faces, np.int32)
        rest = np.asfortranarray(self.Wc @ sim.mesh.nodes)
        self.mesh = ipctk.CollisionMesh(rest, np.asfortranarray(ipctk.edges(faces)), np.asfortranarray(faces))
        self.barrier = ipctk.BarrierPotential(config.dhat_mm, 1.0)
        # additive CCD (conservative, fast near contact) rather than tight-inclusion's default, which took seconds
        # per call on nearly touching triangles
        self.ccd = ipctk.AdditiveCCD()
        self.friction = ipctk.FrictionPotential(config.friction_eps_mm)
        self.bbox_diagonal = float(np.linalg.norm(np.ptp(rest, axis=0)))
        Kd = sim.K_ff_scipy.diagonal()
        self.average_stiffness = float(Kd.mean())  # plays IPC's "average mass" in the quasi-static setting
        self.free = sim.free.cpu().numpy()
        self._Wf = sp.csr_matrix(self.Wc[:, self.free])  # the proxy's weights on the free nodes
        self.rest_contacts = self._rest_contacts(rest)

    def _rest_contacts(self, rest: np.ndarray) -> int:
        """Pairs of the proxy closer than dhat at rest (closed eyelids, lips that touch): the barrier pushes them
        apart in every frame, which moves the face away from the capture (a warning says how many)."""
        col = self.ipctk.NormalCollisions()
        col.build(self.mesh, rest, self.config.dhat_mm)
        n = len(col)
        if n:
            log.warning("%d pairs of the contact proxy lie within dhat_mm = %g of each other at rest: the barrier "
                        "pushes them apart in every frame; a dhat_mm below their distance at rest avoids that",
                        n, self.config.dhat_mm)  # fmt: skip
        return n

    # ------------------------------------------------------------------ proxy helpers
    def proxy(self, x: np.ndarray) -> np.ndarray:
        """(N,3) nodes -> (Vc,3) proxy vertices (Fortran order for ipctk)."""
        return np.asfortranarray(self.Wc @ x)

    def has_intersections(self, x: np.ndarray) -> bool:
        return bool(self.ipctk.has_intersections(self.mesh, self.proxy(x)))

    def _barrier(self, P, kappa, collisions, friction=None, gradient: bool = True):
        """Barrier (+ lagged friction) energy of proxy positions P and, unless ``gradient`` is False (line
        search), its gradient on the nodes (N,3)."""
        B = kappa * self.barrier(collisions, self.mesh, P)
        U = None if friction is None else np.asfortranarray(P - friction[1])
        if friction is not None:
            B += self.friction(friction[0], self.mesh, U)
        if not gradient:
            return B, None
        g = kappa * self.barrier.gradient(collisions, self.mesh, P).reshape(-1, 3)
        if friction is not None:
            g = g + self.friction.gradient(friction[0], self.mesh, U).reshape(-1, 3)
        return B, self.WcT @ g

    def _lagged_friction(self, x_prev: np.ndarray | None, kappa: float):
        """Tangential collisions and sliding basis of the previous frame (lagged friction, IPC section 5)."""
        if self.config.friction <= 0 or x_prev is None:
            return None
        P_prev = self.proxy(x_prev)
        normal = self.ipctk.NormalCollisions()
        normal.build(self.mesh, P_prev, self.config.dhat_mm)
        tangential = self.ipctk.TangentialCollisions()
        potential = self.ipctk.BarrierPotential(self.config.dhat_mm, kappa)
        tangential.build(self.mesh, P_prev, normal, potential, self.config.friction)
        return tangential, P_prev

    # ------------------------------------------------------------------ solve
    def toward(self, x0: np.ndarray, target: np.ndarray, fraction: float = 0.8) -> np.ndarray:
        """A collision-free start on the way from x0 (N,3) to ``target`` (N,3), e.g. the frame's contact-free
        equilibrium: ``fraction`` of the collision-free part of the straight line (ipctk's CCD), so that the
        solve starts near the answer instead of walking there in capped steps."""
        P0, P1 = self.proxy(x0), self.proxy(target)
        alpha = self.ipctk.compute_collision_free_stepsize(self.mesh, P0, P1, narrow_phase_ccd=self.ccd)
        return x0 + fraction * min(1.0, float(alpha)) * (target - x0)

    def solve(
        self, A: torch.Tensor, bone_targets: torch.Tensor | None, x0: np.ndarray, x_prev: np.ndarray | None = None,
        keep_state: bool = False,
    ) -> tuple[np.ndarray, ContactStats]:
        """Contact-aware equilibrium of one frame: A (1,H,8,3,3), bone targets (1,B,3) or None, x0 (N,3) the
        collision-free start (see :meth:`toward`).

        ``x_prev`` (N,3), the previous frame's result, anchors the lagged friction (when friction > 0).
        ``keep_state`` keeps what :meth:`adjoint` needs in ``stats.state``.
        """
        ipctk, sim, cfg = self.ipctk, self.sim, self.config
        t0 = time.perf_counter()
        Ac, p = sim._prepare(A, bone_targets)
        x = np.array(x0, dtype=np.float64)
        if self.has_intersections(x):
            raise InputError(None, "the contact surface (the lip region and its band) intersects itself where the "
                                   "contact solve starts; IPC needs a collision-free start (check the lip mask and "
                                   "contact.band_mm on the rest face, or run without IPC)")  # fmt: skip
        rest = sim.rest[None]
        ref = float(sim.local_step(rest, Ac, p)[4].norm().clamp_min(sim.gradient_floor))

        def energy(xn, R0=None):
            xt = torch.as_tensor(xn, device=sim.device)[None]
            F, R, E, b, grad = sim.local_step(xt, Ac, p, R0=R0)
            return float(E[0]), grad[0].cpu().numpy(), F, R

        E, gE, F, R = energy(x)
        P = self.proxy(x)
        collisions = ipctk.NormalCollisions()
        collisions.build(self.mesh, P, cfg.dhat_mm)
        if cfg.barrier_stiffness is not None:
            kappa, kappa_max = float(cfg.barrier_stiffness), float(cfg.barrier_stiffness)
        else:
            gE_full = np.zeros_like(x)
            gE_full[self.free] = gE
            gB_unit = self.WcT @ self.barrier.gradient(collisions, self.mesh, P).reshape(-1, 3)
            kappa, kappa_max = ipctk.initial_barrier_stiffness(
                self.bbox_diagonal, self.barrier.barrier, cfg.dhat_mm, self.average_stiffness,
                gE_full.ravel(), gB_unit.ravel())  # fmt: skip
            kappa = max(kappa, 1e-12)
        dmin_prev = collisions.compute_minimum_distance(self.mesh, P) if len(collisions) else np.inf
        friction = self._lagged_friction(x_prev if x_prev is not None else x0, kappa)
        it, res, converged = 0, np.inf, False
        for it in range(1, cfg.max_iter + 1):
            B, gB = self._barrier(P, kappa, collisions, friction)
            g = gE + gB[self.free]
            res = float(np.linalg.norm(g)) / ref
            if res <= cfg.rtol:
                converged = True
                it -= 1
                break
            eq = Equilibrium(x=torch.as_tensor(x, device=sim.device)[None], A=Ac, F=F, R=R)
            sim._prepare_adjoint(eq)
            HB = self._barrier_hessian(P, kappa, collisions, friction)
            d = self._newton_direction(eq, HB, g, min(0.5, np.sqrt(res)))
            dx = np.zeros_like(x)
            dx[self.free] = d
            step = min(1.0, cfg.max_step_mm / max(float(np.abs(dx).max()), 1e-300))
            P1 = np.asfortranarray(self.Wc @ (x + step * dx))
            step *= ipctk.compute_collision_free_stepsize(self.mesh, P, P1, narrow_phase_ccd=self.ccd)
            total = E + B
            slope = float((g * d).sum())
            accepted, step0 = False, step

            def trial(step, x=x, dx=dx, R=R):  # the iterate, direction and rotations of this iteration
                xn = x + step * dx
                Pn = self.proxy(xn)
                cn = ipctk.NormalCollisions()
                cn.build(self.mesh, Pn, cfg.dhat_mm)
                En, gEn, Fn, Rn = energy(xn, R)
                return xn, Pn, cn, En, gEn, Fn, Rn

            while step > 1e-12:
                xn, Pn, cn, En, gEn, Fn, Rn = trial(step)
                Bn = self._barrier(Pn, kappa, cn, friction, gradient=False)[0]
                # Armijo, up to the round-off of the total energy (near the solution its decrease is below it)
                if En + Bn <= total + 1e-4 * step * slope + 1e-12 * abs(total):
                    accepted = True
                    break
                step *= 0.5
            if not accepted:
                # near the solution the energy's decrease drowns in its evaluation error (the polar rotations'
                # tolerance): accept a step that lowers the gradient norm, the energy within that error
                step = step0
                for _ in range(30):
                    xn, Pn, cn, En, gEn, Fn, Rn = trial(step)
                    Bn, gBn = self._barrier(Pn, kappa, cn, friction)
                    res_n = float(np.linalg.norm(gEn + gBn[self.free])) / ref
                    if res_n <= (1.0 - 1e-4 * step) * res and En + Bn <= total + 1e-9 * abs(total):
                        accepted = True
                        log.debug("contact: iteration %d accepted on the gradient norm (%.3g -> %.3g)", it, res,
                                  res_n)  # fmt: skip
                        break
                    step *= 0.5
            if not accepted:  # the caller decides (converged is False): raise, or record the frame as unconverged
                log.info("contact: line search stalled at iteration %d (residual %.3g > rtol %.3g)", it, res,
                         cfg.rtol)  # fmt: skip
                break
            log.debug("contact: iteration %d residual %.3g step %.3g (of %.3g mm) collisions %d kappa %.3g", it,
                      res, step, float(np.abs(dx).max()), len(cn), kappa)  # fmt: skip
            x, P, collisions, E, gE, F, R = xn, Pn, cn, En, gEn, Fn, Rn
            if cfg.barrier_stiffness is None and len(collisions):
                dmin = collisions.compute_minimum_distance(self.mesh, P)
                kappa = ipctk.update_barrier_stiffness(dmin_prev, dmin, kappa_max, kappa, self.bbox_diagonal)
                dmin_prev = dmin
        dmin = float(np.sqrt(collisions.compute_minimum_distance(self.mesh, P))) if len(collisions) else np.inf
        state = None
        if keep_state:
            eq = Equilibrium(x=torch.as_tensor(x, device=sim.device)[None], A=Ac, F=F, R=R)
            state = (eq, self._barrier_hessian(P, kappa, collisions, friction, project=False))
        stats = ContactStats(iterations=it, residual=res, min_distance_mm=dmin, n_collisions=len(collisions),
                             barrier_stiffness=float(kappa), seconds=time.perf_counter() - t0,
                             converged=converged, state=state)  # fmt: skip
        return x, stats

    def _barrier_hessian(self, P, kappa, collisions, friction=None, project: bool = True) -> sp.spmatrix:
        """Hessian (3Vc,3Vc) of the barrier (+ lagged friction) on the proxy vertices, PSD-projected per
        collision (Newton directions) or exact (``project=False``: the adjoint)."""
        ipctk = self.ipctk
        method = ipctk.PSDProjectionMethod.CLAMP if project else ipctk.PSDProjectionMethod.NONE
        HB = kappa * self.barrier.hessian(collisions, self.mesh, P, method)
        if friction is not None:
            U = np.asfortranarray(P - friction[1])
            HB = HB + self.friction.hessian(friction[0], self.mesh, U, method)
        return HB

    def adjoint(self, state, g: np.ndarray, rtol: float = 1e-8, max_iter: int = 1000) -> tuple[np.ndarray, dict]:
        """Adjoint of the contact-augmented equilibrium: ``(H + Wc^T HB Wc) lam = g`` on the free DOFs.

        ``state`` from ``solve(keep_state=True)``; g (N,3) the upstream gradient on the nodes. H is the
        simulator's Hessian (the PD system plus the projection term), HB the exact barrier Hessian: the
        equilibrium grad E(x; A, p) + grad B(x) = 0 depends on A and p through E only, so the parameter
        gradients are the simulator's (:meth:`ShapeTargetingSim.parameter_gradients`) for this lam.

        PCG first (preconditioned by the prefactored K); where it stops short (negative curvature: the exact
        barrier Hessian is indefinite, or the iteration cap), MINRES on the same operator and preconditioner
        (:func:`physface.linsolve.minres_solve`), then a direct solve of the assembled system, as the simulator's
        own adjoint does (:func:`physface.linsolve.solve_symmetric`). Returns lam (N,3) and {iterations, residual,
        converged, direct}: ``residual`` is the relative residual of the returned lam, ``direct`` the solver after
        PCG (None, "minres", "cholmod" or "superlu").
        """
        eq, HB = state
        self.sim._prepare_adjoint(eq)
        gf = np.asarray(g, np.float64)[self.free]
        bnorm = max(float(np.linalg.norm(gf)), 1e-300)
        lam, its, rel = self._pcg(eq, HB, gf, rtol, max_iter)
        pcg_rel, direct = rel, None
        if rel > rtol:
            H = lambda v: self._H_apply(eq, HB, v.reshape(-1, 3)).ravel()  # noqa: E731
            x, k, m_rel = minres_solve(H, lambda r: self._K_solve(r.reshape(-1, 3)).ravel(), gf.ravel(), rtol,
                                       max_iter)  # fmt: skip
            if x is not None:
                lam, direct, rel = x.reshape(-1, 3), "minres", m_rel
                log.info("contact adjoint: PCG stopped at residual %.3g after %d iterations; MINRES in %d, residual "
                         "%.3g", pcg_rel, its, k, rel)  # fmt: skip
        if rel > rtol:
            Hs = self.assembled_hessian(eq, HB)
            x, direct = solve_symmetric(Hs, gf.ravel())
            rel = float(np.linalg.norm(Hs @ x - gf.ravel())) / bnorm
            lam = x.reshape(-1, 3)
            log.info("contact adjoint: PCG stopped at residual %.3g after %d iterations; direct solve (%s), "
                     "residual %.3g", pcg_rel, its, direct, rel)  # fmt: skip
        out = np.zeros((self.sim.N, 3))
        out[self.free] = lam
        info = {"iterations": its, "residual": rel, "converged": bool(rel <= rtol), "direct": direct}
        return out, info

    def assembled_hessian(self, eq: Equilibrium, HB: sp.spmatrix) -> sp.csr_matrix:
        """The contact-augmented Hessian ``H + (Wf (x) I3)^T HB (Wf (x) I3)`` assembled on the free DOFs
        (3 n_free, 3 n_free), node-major like :meth:`ShapeTargetingSim.assemble_hessian` (frame 0 of eq)."""
        Wf3 = sp.kron(self._Wf, sp.identity(3, format="csr"), format="csr")
        return (self.sim.assemble_hessian(eq, 0) + Wf3.T @ sp.csr_matrix(HB) @ Wf3).tocsr()

    #: active proxy vertices above which the preconditioner factors M itself instead of its low-rank update
    WOODBURY_MAX_VERTICES = 600

    def _contact_preconditioner(self, HB: sp.spmatrix):
        """r (n_free,3) -> M^-1 r with M = K (x) I3 + (Wc (x) I3)^T HB (Wc (x) I3) on the free DOFs, exactly (the
        elastic matrix and the contact's PSD-projected Hessian; M lacks only H's projection term).

        HB touches only the proxy vertices in contact (a of them), so M is K (x) I3 updated by rank 3a. With few of
        them (up to WOODBURY_MAX_VERTICES) it is applied by the Woodbury identity over the simulator's factorization
        of K, ``M^-1 = K3^-1 - K3^-1 Wa^T (I + Ha Ga)^-1 Ha Wa K3^-1`` with ``Ga = (Wa K^-1 Wa^T) (x) I3``, whose
        columns are solved once per proxy vertex and kept; a dense (3a,3a) LU per iteration instead of a sparse
        factorization of the (3 n_free) system. Beyond that, M is factored."""
        from scipy.linalg import lu_factor, lu_solve

        sim = self.sim
        HB = sp.csr_matrix(HB)
        rows = np.flatnonzero(np.diff(HB.indptr))
        act = np.unique(rows // 3)
        if len(act) > self.WOODBURY_MAX_VERTICES:
            log.debug("contact: %d proxy vertices touch; the preconditioner is factored", len(act))
            return self._factored_preconditioner(HB)
        if not hasattr(self, "_green_index"):
            self._green_index = np.full(self.Wc.shape[0], -1)
            self._green = np.zeros((self.Wc.shape[0], 0))  # columns Wf K^-1 Wf[v]^T of the proxy vertices v so far
        new = act[self._green_index[act] < 0]
        if len(new):
            rhs = torch.as_tensor(self._Wf[new].T.toarray(), device=sim.device)
            cols = self._Wf @ sim.factor.solve(rhs).cpu().numpy()
            self._green_index[new] = self._green.shape[1] + np.arange(len(new))
            self._green = np.hstack([self._green, cols])
        idx3 = (3 * act[:, None] + np.arange(3)).ravel()
        Ha = HB[idx3][:, idx3].toarray()
        Ga = np.kron(self._green[act][:, self._green_index[act]], np.eye(3))
        lu = lu_factor(np.eye(len(idx3)) + Ha @ Ga)
        Wa = self._Wf[act]

        def apply(r: np.ndarray) -> np.ndarray:
            z0 = sim._solve(torch.as_tensor(r, device=sim.device)[None])[0].cpu().numpy()
            y = lu_solve(lu, Ha @ (Wa @ z0).ravel()).reshape(-1, 3)
            return z0 - sim._solve(torch.as_tensor(Wa.T @ y, device=sim.device)[None])[0].cpu().numpy()

        return apply

    def _factored_preconditioner(self, HB: sp.csr_matrix):
        """The contact preconditioner by a sparse factorization of M (many vertices in contact)."""
        from .linsolve import Factor

        sim = self.sim
        if not hasattr(self, "_K3"):
            I3 = sp.identity(3, format="csr")
            self._K3 = sp.kron(sim.K_ff_scipy, I3, format="csc")
            self._Wf3 = sp.kron(self._Wf, I3, format="csr")
        M = (self._K3 + (self._Wf3.T @ HB @ self._Wf3)).tocsc()
        f = Factor(M, device=sim.device)

        def apply(r: np.ndarray) -> np.ndarray:
            return f.solve(torch.as_tensor(r.reshape(-1, 1), device=sim.device)).cpu().numpy().reshape(r.shape)

        return apply

    def _K_solve(self, r: np.ndarray) -> np.ndarray:
        """K^-1 r on the free DOFs, r (n_free,3), by the simulator's factorization."""
        return self.sim._solve(torch.as_tensor(r, device=self.sim.device)[None])[0].cpu().numpy()

    def _H_apply(self, eq: Equilibrium, HB: sp.spmatrix, v: np.ndarray) -> np.ndarray:
        """(K - Delta + Wc^T HB Wc) v on the free DOFs, v (n_free,3): the simulator's Hessian plus the barrier's."""
        sim, free = self.sim, self.free
        out = sim.hessian_apply(eq, torch.as_tensor(v, device=sim.device)[None])[0].cpu().numpy()
        if HB.nnz:
            vf = np.zeros((sim.N, 3))
            vf[free] = v
            out += (self.WcT @ (HB @ (self.Wc @ vf).ravel()).reshape(-1, 3))[free]
        return out

    def _pcg(self, eq: Equilibrium, HB: sp.spmatrix, b: np.ndarray, rtol: float, max_iter: int, Minv=None):
        """PCG on (K - Delta + Wc^T HB Wc) d = b (free DOFs, (n_free,3)), preconditioned by ``Minv`` (r -> M^-1 r)
        or the prefactored K. Stops at ||r|| <= rtol ||b||, or on negative curvature (keeping the iterate so far,
        or the preconditioned right-hand side when there is none). Returns (d, iterations, relative residual)."""

        def Kinv(r: np.ndarray) -> np.ndarray:
            return Minv(r) if Minv is not None else self._K_solve(r)

        d = np.zeros_like(b)
        r = b.copy()
        z = Kinv(r)
        q = z.copy()
        rz = float((r * z).sum())
        bnorm = max(float(np.linalg.norm(b)), 1e-300)
        rel = 1.0
        for k in range(max_iter):
            Hq = self._H_apply(eq, HB, q)
            qHq = float((q * Hq).sum())
            if qHq <= 0:  # negative curvature: keep what we have (or the preconditioned right-hand side)
                return (d if k else z), k, rel
            alpha = rz / qHq
            d += alpha * q
            r -= alpha * Hq
            rel = float(np.linalg.norm(r)) / bnorm
            if rel <= rtol:
                return d, k + 1, rel
            z = Kinv(r)
            rz_new = float((r * z).sum())
            q = z + (rz_new / rz) * q
            rz = rz_new
        return d, max_iter, rel

    def _newton_direction(self, eq: Equilibrium, HB: sp.spmatrix, g: np.ndarray, forcing: float) -> np.ndarray:
        """Truncated PCG on (K - Delta + Wc^T HB Wc) d = -g (free DOFs, (n_free,3)); the contact-aware
        preconditioner where contacts are active (config.preconditioner), else K^-1."""
        pre = self.config.preconditioner
        Minv = self._contact_preconditioner(HB) if HB.nnz and pre == "contact" else None
        return self._pcg(eq, HB, -g, forcing, self.config.cg_max_iter, Minv)[0]


def solve_sequence(solver: ContactSolver, frames, T: int, x0: np.ndarray, raise_on_failure: bool = True,
                   start=None, progress: bool = False, desc: str = "contact solve"):  # fmt: skip
    """Frames one after another, each started from the previous result. ``frames(t)`` gives frame t's actuation
    (1,H,8,3,3) and bone targets (or None); ``start(t, x_prev)`` the iterate a frame starts from (default the
    previous result). Returns nodes (T,N,3) and the per-frame stats (their ``seconds`` the frame's solve).

    A frame that misses the contact tolerance raises ConvergenceError naming it, unless ``raise_on_failure`` is
    False: then a warning names it, its stats say ``converged=False`` and the caller must record it."""
    import time

    from tqdm.auto import tqdm

    out, stats = [], []
    x = x0
    for t in tqdm(range(T), desc=desc, unit="frame", disable=not progress):
        A, targets = frames(t)
        t0 = time.perf_counter()
        x_new, st = solver.solve(A, targets, x if start is None else start(t, x), x_prev=x)
        st.seconds = time.perf_counter() - t0
        if not st.converged:
            if raise_on_failure:
                raise ConvergenceError(desc, [t], [st.residual])
            log.warning("frame %d: %s unconverged (residual %.3g), kept", t, desc, st.residual)
        x = x_new
        out.append(x)
        stats.append(st)
    return np.stack(out), stats

"""Multi-identity actuation training (paper sections 4.2-4.5, Eq. 3-7; method.md sections 4 and 5).

Per step: a batch of frames from several identities. For each identity, its frames' blendweights and its style
code give the activation code z (networks.ConstraintGenerator), the modulation code m, the canonical
actuation field at the identity's Gauss points mapped to canonical space by its frozen mapping phi, warped back
to material space (Eq. 3: ``A~ = R^T A(phi(x)) R``, R the rotation of grad phi), and the jaw transform; the
differentiable simulator (physface.layer) gives the equilibrium, warm-started from that frame's last solution,
and the loss compares the embedded face with the capture (Eq. 4: positions + normals), plus the actuation
regularizer (Eq. 5), the Lipschitz term (Eq. 6) and a supervision of the jaw by the tracked mandible.

Variants (Table 1) are switches of one configuration, never copies of this code: ``N`` (query in material
space), ``CS`` (canonical, no warp), ``CSL``, ``CSW``, ``CSWL`` (the full model), ``displacement`` (no physics:
the network gives face displacements), ``single`` (CSWL on one identity) and ``yang2022`` (single identity,
SIREN in every layer, no tanh, no Lipschitz).
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import torch

from . import polar as pol
from .config import build_config
from .io import InputError
from .layer import LayerStats, simulate, simulate_contact, sym_from6
from .networks import ConstraintGenerator, NetworkConfig, jaw_to_identity
from .polar import polar_rotation
from .sim import ConvergenceError, ShapeTargetingSim, SimConfig
from .simulate import BoneAttachment, rigid_transform

log = logging.getLogger("physface.train")

#: variant -> (canonical space, warp, Lipschitz, physics, SIREN everywhere, single identity)
VARIANTS = {
    "N": dict(canonical=False, warp=False, lipschitz=False, physics=True, siren=False, single=False),
    "CS": dict(canonical=True, warp=False, lipschitz=False, physics=True, siren=False, single=False),
    "CSL": dict(canonical=True, warp=False, lipschitz=True, physics=True, siren=False, single=False),
    "CSW": dict(canonical=True, warp=True, lipschitz=False, physics=True, siren=False, single=False),
    "CSWL": dict(canonical=True, warp=True, lipschitz=True, physics=True, siren=False, single=False),
    "displacement": dict(canonical=True, warp=True, lipschitz=True, physics=False, siren=False, single=False),
    "single": dict(canonical=True, warp=True, lipschitz=True, physics=True, siren=False, single=True),
    "yang2022": dict(canonical=True, warp=True, lipschitz=False, physics=True, siren=True, single=True),
}


@dataclass(frozen=True)
class TrainConfig:
    """Settings of ``physface train-actuation`` (config key ``train_actuation``)."""

    variant: str = "CSWL"
    """One of N, CS, CSL, CSW, CSWL, displacement, single, yang2022."""
    steps: int = 1000
    """Optimizer steps."""
    lr: float = 3e-3
    """Adam learning rate at the start (cosine decay to lr_final)."""
    lr_final: float = 1e-4
    """Learning rate at the last step."""
    lr_lipschitz_scale: float = 1.0
    """Learning rate of the trainable Lipschitz bounds c_i relative to the other parameters (Lipschitz variants).
    With Adam a bound moves by about its learning rate per step, so over a short schedule at the shared rate the
    bounds stay near their initial values and act as a hard cap on every layer's weights."""
    identities_per_step: int = 2
    """Identities in one step's batch."""
    frames_per_identity: int = 2
    """Frames per identity in one step's batch."""
    w_normal: float = 1.0
    """Weight of the normal term of Eq. 4 (positions have weight 1)."""
    w_act: float = 0.01
    """lambda_act of Eq. 7 (actuation regularizer, Eq. 5)."""
    w_lip: float = 1e-6
    """lambda_lip of Eq. 7 (Lipschitz term, Eq. 6; only with Lipschitz variants)."""
    w_jaw: float = 1.0
    """Weight of the jaw supervision: mean distance [mm] between the mandible's attached points moved by N_B's
    transform and by the tracked one (the transforms' Frobenius distance for an identity without a mandible)."""
    jaw_frames: int = 64
    """Frames per training identity (all of them, every step) in the jaw supervision: it needs no simulation, so
    it is not limited to the step's simulated batch."""
    jaw_points: int = 512
    """At most this many of the mandible's attached points in the jaw supervision (evenly strided)."""
    act_samples: int = 2048
    """N_a: Gauss points sampled per frame for the actuation regularizer."""
    val_sequences: int = 1
    """Validation split: the last this many performance sequences of every identity's training capture are held
    out (never trained on); settings, schedules and the early stop are chosen on them. 0: no validation."""
    val_frames: int = 10
    """Held-out frames per identity simulated at each validation (evenly strided over its validation frames)."""
    val_every: int = 25
    """Steps between validations (and at the end of the physics-informed fit)."""
    patience: int = 4
    """Early stop after this many validations in a row without a new best (relative gain below min_improvement);
    the written model is the best one by validation error. 0: never stop early."""
    min_improvement: float = 0.005
    """Relative drop of the validation error that counts as a new best."""
    fit_steps: int = 0
    """Physics-informed start (physics variants): steps of supervised regression of the actuation network onto the
    inverted actuations A* = S(F(x_t)) of the fitted lattices (physface fit-lattice), with the jaw term, before the
    end-to-end steps. 0: start end to end from the initialization."""
    fit_val_every: int = 0
    """Steps between validations during the regression (0: only when it ends)."""
    fit_lr: float = 3e-3
    """Adam learning rate at the start of the regression (cosine decay to lr_final)."""
    fit_loss: str = "frobenius"
    """Regression loss: ``frobenius`` (squared distance to A* at fit_points random Gauss points) or ``force`` (the
    force imbalance ``f = div(R* (A - A*))`` the predicted actuation leaves at the fitted lattice, in the energy
    norm ``f^T K^-1 f`` of the simulator's factored matrix, relative to that of A = I; every Gauss point of
    fit_frames frames: blind to the stress errors that do not move the equilibrium)."""
    fit_coef_weight: float = 0.03
    """With the network's basis_components: weight of the squared error of the J component weights against the
    training frames' own coefficients (RMS 1 each), beside the regression loss (whose share of them is small: what
    the expressions miss is a small part of the actuations, and N_A can take it)."""
    fit_frames: int = 8
    """Training frames per identity (every identity, every regression step)."""
    fit_points: int = 2048
    """Gauss points per identity and regression step (random)."""
    fit_min_stretch: float = 0.2
    """Lower clamp of the principal stretches of A*."""
    fit_max_stretch: float = 5.0
    """Upper clamp of the principal stretches of A*."""
    expression_basis: bool = False
    """The model starts from the identity's linear rig: for physics variants its actuation basis, blended linearly by
    the blendweights (an actuation rig), and the network adds the rest: ``A = I + sym(sum_k b_k a*_k + N_A)`` in the
    network's (canonical) frame, ``a*_k`` the 6-vector of ``A*_k - I`` inverted from the lattice fitted to the
    identity's k-th static expression (physface.inversion, as fit-lattice fits frames). The network learns only
    the nonlinear, style-dependent part the linear blend misses, and training starts at the rig's accuracy. Needs
    every identity's expressions (capture/expressions.npz). The displacement variant adds the network's output to
    the linear blendshape rig ``sum_k b_k (E_k - E_0)`` the same way. The jaw network N_B likewise adds its output
    to the blend ``sum_k b_k xi_k`` of the expressions' mandible transforms (axis-angle, translation in the jaw
    frame)."""
    kernel_mixing: bool = False
    """With expression_basis (physics variants) and the physics-informed start: the basis' mixing weights start from
    a closed-form map fitted per identity to its training frames, ``c(b) = [b, 0] + [1, b] W + sum_t k(b, b_t)
    alpha_t`` (physface.kernel_mixing: a ridge correction of the actuation rig ``[b, 0]`` plus an RBF kernel ridge on
    what is left, fitted to each frame's least-squares weights of the basis against its A*; the kernel width and
    ridge weight, or the rig alone, chosen on the training frames' last sequence; the rig where that sequence leaves
    too few frames beside it), instead of ``[b, 0]``; MLP_c adds its output to it. Stored with the bases
    (bases.npz), which evaluation and inference read."""
    displacement_scale_mm: float = 10.0
    """displacement variant: network output times this is the face displacement [mm]."""
    checkpoint_every: int = 50
    """Steps between checkpoints (a killed run resumes from the last one)."""
    log_every: int = 10
    """Steps between loss lines in the log."""
    seed: int = 0
    """Seed of initialization and frame sampling."""
    network: dict = field(default_factory=dict)
    """NetworkConfig fields (sizes, omega0, ...); n_expressions, lipschitz and siren_everywhere are set here."""
    simulate: dict = field(default_factory=dict)
    """SimConfig fields for the training simulations."""
    contact: dict | None = None
    """ContactConfig fields: solve every training frame contact-aware on the lips and back-propagate through the
    contact-augmented equilibrium (differentiable collision, the paper's Fig. 16), typically to fine-tune a
    trained model (train-actuation --init-model); None: no contact."""

    @classmethod
    def from_dict(cls, d: dict | None) -> TrainConfig:
        cfg = build_config(cls, d, "train_actuation")
        if cfg.variant not in VARIANTS:
            raise ValueError(f"unknown variant {cfg.variant!r}; expected one of {sorted(VARIANTS)}")
        if cfg.steps < 0 or cfg.identities_per_step < 1 or cfg.frames_per_identity < 1:
            raise ValueError("steps >= 0, identities_per_step >= 1 and frames_per_identity >= 1 are required")
        if min(cfg.val_sequences, cfg.val_frames - 1, cfg.val_every - 1, cfg.patience, cfg.fit_val_every) < 0:
            raise ValueError("val_sequences, patience, fit_val_every >= 0 and val_frames, val_every >= 1 are required")
        if cfg.fit_steps < 0 or cfg.fit_frames < 1 or cfg.fit_points < 1 or cfg.fit_coef_weight < 0:
            raise ValueError("fit_steps >= 0, fit_frames >= 1, fit_points >= 1 and fit_coef_weight >= 0 are required")
        if cfg.kernel_mixing and not cfg.expression_basis:
            raise ValueError("kernel_mixing mixes the expression basis: it needs expression_basis")
        if cfg.fit_loss not in ("frobenius", "force"):
            raise ValueError(f"fit_loss must be frobenius or force, got {cfg.fit_loss!r}")
        if not 0 < cfg.fit_min_stretch < 1 < cfg.fit_max_stretch:
            raise ValueError("0 < fit_min_stretch < 1 < fit_max_stretch is required")
        NetworkConfig.from_dict(cfg.network)
        SimConfig.from_dict(cfg.simulate)
        if cfg.contact is not None:
            from .contact import ContactConfig

            ContactConfig.from_dict(cfg.contact)
            if not cfg.switches["physics"]:
                raise ValueError("contact needs a physics variant (not displacement)")
        return cfg

    @property
    def switches(self) -> dict:
        return VARIANTS[self.variant]

    def for_evaluation(self) -> TrainConfig:
        """These settings for a trained model driven on other frames: no steps, no regression start, no validation
        split, no contact (inference brings its own)."""
        return replace(self, steps=0, fit_steps=0, val_sequences=0, contact=None)


@dataclass
class IdentityData:
    """One identity's frozen inputs (all arrays in mm, float64)."""

    name: str
    hexmesh: object  # HexMesh
    embedding: object  # Embedding
    faces: np.ndarray  # (F,3) face triangles
    jaw_frame: np.ndarray  # (4,4)
    frames_face: np.ndarray  # (T,V,3) captured faces
    frames_jaw: np.ndarray  # (T,4,4) tracked mandible transforms
    weights: np.ndarray  # (T,K) blendweights
    mapping: object | None = None  # phi: torch module material -> canonical (None: identity)
    lip_mask: np.ndarray | None = None  # (V,) bool collision-prone face vertices (contact training)
    sequence: np.ndarray | None = None  # (T,) performance sequence of each frame (None: one sequence)
    lattice_fit: np.ndarray | None = None  # (T,N,3) fitted lattice per frame (physface fit-lattice) [mm]
    expressions: tuple | None = None  # (face (K,V,3), mandible (K,4,4)): the static expressions [mm]


def split_frames(sequence: np.ndarray | None, T: int, val_sequences: int, name: str = "") -> tuple:
    """(train, validation) frame indices: the last ``val_sequences`` sequences (in order of appearance) held out."""
    seq = np.zeros(T, np.int64) if sequence is None else np.asarray(sequence)
    if seq.shape != (T,):
        raise InputError(None, f"identity {name}: sequence must be ({T},), got {seq.shape}")
    if val_sequences == 0:
        return np.arange(T), np.zeros(0, np.int64)
    labels = list(dict.fromkeys(seq.tolist()))
    if len(labels) <= val_sequences:
        raise InputError(None, f"identity {name}: its training capture has {len(labels)} performance "
                               f"sequence(s); holding out val_sequences={val_sequences} for validation leaves none "
                               "to train on")  # fmt: skip
    val = np.isin(seq, labels[-val_sequences:])
    return np.flatnonzero(~val), np.flatnonzero(val)


def face_normals(V: torch.Tensor, F: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals of (T,V,3) vertices and (F,3) triangles -> (T,V,3)."""
    a, b, c = V[:, F[:, 0]], V[:, F[:, 1]], V[:, F[:, 2]]
    fn = torch.cross(b - a, c - a, dim=-1)
    n = torch.zeros_like(V)
    for k in range(3):
        n = n.index_add(1, F[:, k], fn)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)


class _Prepared:
    """Per-identity tensors and the simulator (built once)."""

    def __init__(self, data: IdentityData, cfg: TrainConfig, device):
        sw = cfg.switches
        mesh, emb = data.hexmesh, data.embedding
        self.data = data
        self.bones = BoneAttachment.from_embedding(mesh, emb)
        self.sim = None
        if sw["physics"]:
            W = None if self.bones is None else self.bones.W
            self.sim = ShapeTargetingSim(mesh, SimConfig.from_dict(cfg.simulate), attachment=W, device=device)
        Wf = emb["face"].matrix(mesh.hexes, mesh.n_nodes).tocoo()
        self.W_face = torch.sparse_coo_tensor(np.vstack([Wf.row, Wf.col]), Wf.data, Wf.shape, device=device).coalesce()
        self.faces = torch.as_tensor(data.faces, device=device)
        self.neutral = torch.as_tensor(sp.csr_matrix(Wf) @ mesh.nodes, device=device)
        self.target = torch.as_tensor(data.frames_face, device=device)
        self.target_normals = face_normals(self.target, self.faces)
        self.jaw_target = torch.as_tensor(data.frames_jaw, device=device)
        self.weights = torch.as_tensor(data.weights, dtype=torch.float32, device=device)
        self.jaw_frame = torch.as_tensor(data.jaw_frame, dtype=torch.float32, device=device)
        self.jaw_points = None  # (J,3) float64 rest positions of the mandible's attached points
        if self.bones is not None and self.bones.jaw_mask.any():
            P = self.bones.rest[self.bones.jaw_mask]
            P = P[:: max(1, -(-len(P) // max(cfg.jaw_points, 1)))]
            self.jaw_points = torch.as_tensor(P, dtype=torch.float64, device=device)
        # query points: Gauss points (physics) or face vertices (displacement), in canonical or material space
        pts = mesh.gauss_points().reshape(-1, 3) if sw["physics"] else self.neutral.cpu().numpy()
        X = torch.as_tensor(pts, dtype=torch.float32, device=device)
        self.R = None
        if sw["canonical"] and data.mapping is not None:
            phi = data.mapping.to(device)
            with torch.no_grad():
                Xc = phi(X)
            if sw["warp"]:
                from .mapping import mapping_jacobian

                J = mapping_jacobian(phi, X).detach().double()  # (n,3,3)
                R, _ = polar_rotation(J.permute(1, 2, 0).contiguous())
                self.R = R.permute(2, 0, 1).to(torch.float32)
            X = Xc
        self.X = X
        T = len(data.frames_face)
        self.train_idx, self.val_idx = split_frames(data.sequence, T, cfg.val_sequences, data.name)
        self.cache = None if self.sim is None else self.sim.rest.expand(T, -1, -1).clone()
        self.touched = np.zeros(T, bool)  # frames whose warm starts training has replaced (kept by checkpoints)
        self.fit_target = None  # (T_train, n, 6) float32: A* - I per training frame and query point (canonical)
        if self.sim is not None and cfg.fit_steps > 0:
            if data.lattice_fit is None:
                raise InputError(None, f"identity {data.name}: fit_steps > 0 needs its fitted lattices (fit-lattice)")
            if data.lattice_fit.shape != (T, mesh.n_nodes, 3):
                raise InputError(None, f"identity {data.name}: lattice fit must be ({T},{mesh.n_nodes},3), "
                                       f"got {data.lattice_fit.shape}")  # fmt: skip
            self.fit_target, clamped = actuation_targets(mesh, data.lattice_fit[self.train_idx], self.R, cfg)
            self.cache[self.train_idx] = torch.as_tensor(data.lattice_fit[self.train_idx], device=device)
            log.info("identity %s: inverted actuations of %d training frames (%d Gauss points clamped)", data.name,
                     len(self.train_idx), clamped)  # fmt: skip
        self.fit_coef = None  # (T_train,J) float32: the training frames' coefficients of the basis_components rows
        self.basis = None  # (K,n,6) float32: the actuation basis a*_k (expression_basis), in the network's frame
        self.jaw_basis = None  # (K,6) float32: the expressions' jaw transforms (axis-angle, translation; jaw frame)
        if cfg.expression_basis:
            if data.expressions is None:
                raise InputError(None, f"identity {data.name}: expression_basis needs its static expressions "
                                       "(expressions.npz)")  # fmt: skip
            self.jaw_basis = torch.as_tensor(jaw_twists(data), dtype=torch.float32, device=device)
            if self.sim is not None:
                self.basis = expression_basis(data, self.bones, self.R, cfg)
            else:  # displacement variant: the expressions' face displacements (K,V,3)
                self.basis = torch.as_tensor(data.expressions[0], dtype=torch.float32, device=device) - \
                    self.neutral.to(torch.float32)[None]  # fmt: skip
        J = int((cfg.network or {}).get("basis_components", 0))
        if J and self.basis is not None and self.sim is not None:
            if self.fit_target is not None:
                extra, self.fit_coef = frame_components(self.basis, self.fit_target, J, data.name)
            else:  # evaluation, inference, fine-tuning: the model's stored rows replace these (use_stored_components)
                extra = torch.zeros((J, *self.basis.shape[1:]), dtype=self.basis.dtype, device=device)
            self.basis = torch.cat([self.basis, extra])
        self.kernel = None  # KernelMixing of the basis rows (kernel_mixing), or a blend of styles' (MixingBlend)
        if cfg.kernel_mixing and self.basis is not None and self.sim is not None and self.fit_target is not None:
            from .kernel_mixing import KernelMixing, basis_weights

            seq = np.asarray(data.sequence)[self.train_idx] if data.sequence is not None else None
            hold = np.zeros(len(self.train_idx), bool) if seq is None else seq == list(dict.fromkeys(seq.tolist()))[-1]
            y, gram = basis_weights(self.basis, self.fit_target)
            self.kernel = KernelMixing.fit(self.weights[torch.as_tensor(self.train_idx, device=device)], y, hold,
                                           data.name, metric=gram)  # fmt: skip
        self.contact = self.contact_cache = None
        if cfg.contact is not None and self.sim is not None:
            from .contact import ContactSolver

            if data.lip_mask is None:
                raise InputError(None, f"identity {data.name}: contact training needs its lip mask (meta lip_mask)")
            self.contact = ContactSolver.for_lips(self.sim, Wf, data.faces, data.lip_mask, cfg.contact)
            # per frame the last contact solution: collision-free by construction, the next solve starts there
            self.contact_cache = np.broadcast_to(mesh.nodes, (T, *mesh.nodes.shape)).copy()


#: weights of (xx, yy, zz, yz, xz, xy) so that the weighted squared 6-vector is the squared Frobenius norm
SYM6_WEIGHTS = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)


def sym6_weights(n: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """The square roots of SYM6_WEIGHTS repeated for n points: (n*6,), to scale flattened (..., n, 6) rows."""
    return torch.tensor(SYM6_WEIGHTS, dtype=dtype, device=device).sqrt().repeat(n)


def actuation_targets(mesh, x: np.ndarray, R: torch.Tensor | None, cfg: TrainConfig, chunk: int = 16):
    """Regression targets of the physics-informed start: (T,n,6) float32 ``A* - I`` at the query points, in the
    frame the network answers in (``R A* R^T`` with the warp, Eq. 3 inverted; on R's device), and the count of
    clamped points."""
    from . import polar as pol
    from .inversion import stretch_components

    out, clamped = [], 0
    device = "cpu" if R is None else R.device
    dtype = torch.as_tensor(x[:1]).dtype  # the rotation in the lattices' dtype, converted once
    Rc = None if R is None else R.to(dtype).permute(1, 2, 0)[:, :, None]  # (3,3,1,n)
    for s in range(0, len(x), chunk):
        xs = torch.as_tensor(x[s : s + chunk], device=device)
        A, c = stretch_components(mesh, xs, cfg.fit_min_stretch, cfg.fit_max_stretch)  # (3,3,t,n)
        if Rc is not None:
            A = pol.matmul(pol.matmul(Rc, A), pol.transpose(Rc))
        six = torch.stack([A[a, b] - float(a == b) for a, b in pol.SYM6], -1)
        out.append(six.to(torch.float32))
        clamped += int(c.sum())
    return torch.cat(out), clamped


def jaw_twists(data: IdentityData) -> np.ndarray:
    """The static expressions' mandible transforms in the jaw frame as N_B's 6 numbers (axis-angle, translation):
    (K,6). Blended by the blendweights they are the jaw's linear rig (expression_basis; ``data.expressions``
    given)."""
    from scipy.spatial.transform import Rotation

    F = np.asarray(data.jaw_frame, np.float64)
    local = np.linalg.inv(F)[None] @ data.expressions[1] @ F[None]
    return np.concatenate([Rotation.from_matrix(local[:, :3, :3]).as_rotvec(), local[:, :3, 3]], axis=1)


def expression_basis(data: IdentityData, bones, R: torch.Tensor | None, cfg: TrainConfig) -> torch.Tensor:
    """The actuation basis (K,n,6) float32 of an identity: ``A*_k - I`` at its query points (in the network's frame),
    A*_k inverted from the lattice fitted to its k-th static expression (one factorization, K solves; on R's
    device; ``data.expressions`` given)."""
    from .inversion import InversionConfig, fit_lattice

    face, mandible = data.expressions
    mesh = data.hexmesh
    W = data.embedding["face"].matrix(mesh.hexes, mesh.n_nodes)
    mu = SimConfig.from_dict(cfg.simulate).mu
    fit = fit_lattice(mesh, W, bones, face, mandible, np.arange(len(face)), InversionConfig(), mu)
    basis, clamped = actuation_targets(mesh, fit["x"], R, cfg)
    log.info("identity %s: actuation basis of %d expressions (fit %.4f mm mean, %d Gauss points clamped)",
             data.name, len(face), fit["face_error_mm"].mean(), clamped)  # fmt: skip
    return basis


def frame_components(basis: torch.Tensor, targets: torch.Tensor, J: int, name: str = "") -> tuple:
    """The J principal components P (J,n,6) float32 (uncentred; in the Frobenius norm of the 3x3 actuations) of the
    training frames' inverted actuations ``targets`` (T,n,6) less their least-squares fit by the expressions'
    ``basis`` (K,n,6), each scaled to its RMS over the frames, and the frames' coefficients on them (T,J) float32
    (RMS 1 each; P is orthogonal to the basis, so they are the projections of the frames themselves)."""
    T = len(targets)
    if J > T:
        raise InputError(None, f"identity {name}: basis_components = {J} needs at least as many training frames, "
                               f"it has {T}")  # fmt: skip
    # the weights repeated along the flattened rows: a broadcast of (6,) over (T,n,6) ran up to 25x slower here
    w = sym6_weights(targets.shape[1], torch.float32, targets.device)
    X = targets.reshape(T, -1) * w  # (T, n*6)
    B = basis.to(targets).reshape(len(basis), -1) * w  # (K, n*6)
    G = (B @ B.T).double()
    G = G + 1e-9 * G.diagonal().mean() * torch.eye(len(G), dtype=G.dtype, device=G.device)
    C = (B @ X.T).double()  # (K,T)
    proj = torch.linalg.solve(G, C)  # (K,T): each frame's least-squares weights of the basis
    gram = (X @ X.T).double() - C.T @ proj  # (T,T) of the residuals
    lam, V = torch.linalg.eigh(0.5 * (gram + gram.T))
    order = torch.argsort(lam, descending=True)[:J]
    V = V[:, order]  # (T,J)
    P = (X.T @ V.to(X)) - B.T @ (proj @ V).to(X)  # (n*6, J): the residuals' components, |P_j| = sqrt(lambda_j)
    P = ((P.T / T**0.5) / w).reshape(J, -1, 6)
    total = float(gram.trace())
    log.info("identity %s: %d components of what its expressions miss in %d training frames (%.1f%% of that, "
             "which is %.1f%% of the actuations)", name, J, T, 100 * float(lam[order].sum()) / max(total, 1e-30),
             100 * total / max(float((X.double() ** 2).sum()), 1e-30))  # fmt: skip
    return P.to(torch.float32), (T**0.5 * V).to(torch.float32)


class ModelDriver:
    """A ConstraintGenerator over prepared identities: what training, evaluation and inference share (the
    physical constraints of blendweights and a style, the simulated faces, the training styles and their bases).
    Subclasses set cfg, device, net_config, model, rng, ids (list of _Prepared), stored_bases and style_names."""

    cfg: TrainConfig
    model: ConstraintGenerator
    ids: list
    stored_bases: dict | None = None  # name -> (X, basis, jaw basis) of the training styles, read with a model
    stored_mixings: dict | None = None  # name -> KernelMixing of the training styles (kernel_mixing), likewise
    style_names: list[str]

    # ------------------------------------------------------------------ one identity's frames
    def constraints(self, k: int, weights: torch.Tensor, style: torch.Tensor | None = None,
                    actuation_mask: torch.Tensor | None = None):  # fmt: skip
        """The generated physical constraints of identity k for blendweights (T,K) and style codes (T,style_dim)
        (default: its own). Returns (A (T,H,8,3,3) float64 material-space actuations, or (T,V,3) face
        displacements for the displacement variant; canonical actuations (T,n,3,3) or None; world jaw (T,4,4);
        bone targets (T,B,3) or None). ``actuation_mask`` (n,) in [0,1] blends the actuation towards the
        identity where it is 1 (paralysis)."""
        p = self.ids[k]
        b = weights.to(device=self.device, dtype=torch.float32)
        s = self.model.style_codes[k].expand(len(b), -1) if style is None else style.to(self.device)
        z = self.model.code(b, s)
        m = self.model.modulation_code(z)
        c = self.mixing(k, z, b)
        jaw = jaw_to_identity(self.jaw_transform(k, z, b), p.jaw_frame)
        if p.sim is None:  # displacement variant
            d = self.model.field(p.X, m, b)[..., :3]
            d = d * self.cfg.displacement_scale_mm
            if p.R is not None:
                d = torch.einsum("nji,tnj->tni", p.R, d)
            if p.basis is not None:  # expression_basis: the linear blendshape rig plus the network
                d = d + torch.einsum("tk,kvi->tvi", b.to(p.basis.dtype), p.basis)
            return d.double(), None, jaw, None
        Ac = torch.eye(3, device=m.device) + sym_from6(self.field(k, m, b, c=c))  # (T,n,3,3) canonical
        A = Ac if p.R is None else p.R.transpose(1, 2)[None] @ Ac @ p.R[None]
        if actuation_mask is not None:
            s_ = actuation_mask.to(A.dtype)[None, :, None, None]
            A = (1 - s_) * A + s_ * torch.eye(3, dtype=A.dtype, device=A.device)
        A = A.reshape(len(b), p.sim.H, 8, 3, 3).double()
        targets = None if p.bones is None else p.bones.targets(jaw.double())
        return A, Ac, jaw, targets

    def mixing(self, k: int, z: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Identity k's basis mixing weights for codes z and blendweights b (T,K): MLP_c's over the identity's
        kernel mixing (kernel_mixing) or over [b, 0] (ConstraintGenerator.mixing_weights)."""
        km = self.ids[k].kernel
        return self.model.mixing_weights(z, b, None if km is None else km(b))

    def jaw_transform(self, k: int, z: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """N_B's (T,4,4) jaw-frame transform of identity k for codes z and blendweights b (T,K), over the jaw's linear
        rig with expression_basis."""
        jb = self.ids[k].jaw_basis
        return self.model.jaw_transform(z, None if jb is None else b.to(jb.dtype) @ jb)

    def field(self, k: int, m: torch.Tensor, b: torch.Tensor, pts: torch.Tensor | None = None,
              c: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
        """The 6-vector of ``A - I`` (T,n,6) at identity k's query points (or those indexed by ``pts``) for codes m
        and blendweights b (T,K): N_A's output, plus with expression_basis the actuation basis mixed by the weights
        c (T,K) (ConstraintGenerator.mixing_weights; default b)."""
        p = self.ids[k]
        X = p.X if pts is None else p.X[pts]
        a = self.model.field(X, m, b)
        if p.basis is not None:
            B = p.basis if pts is None else p.basis.index_select(1, pts)  # (advanced indexing of dim 1 is ~10x slower)
            a = a + torch.einsum("tk,kni->tni", (b if c is None else c).to(B.dtype), B)
        return a

    def predict(self, k: int, frames: torch.Tensor, weights: torch.Tensor | None = None, style=None,
                warm: bool = True, stats: LayerStats | None = None, actuation_mask=None):  # fmt: skip
        """Face (T,V,3) [mm], canonical actuations (T,n,3,3) or None, world jaw (T,4,4) for identity k.

        ``weights`` (T,K) and ``style`` (T,style_dim) override the identity's own blendweights and style code
        (retargeting, style transfer); ``frames`` index its warm-start cache.
        """
        p = self.ids[k]
        b = p.weights[frames] if weights is None else weights
        A, Ac, jaw, targets = self.constraints(k, b, style, actuation_mask)
        if p.sim is None:
            return p.neutral[None] + A, None, jaw
        if p.contact is not None:
            idx = frames.cpu().numpy()
            x0 = p.contact_cache[idx] if warm else np.broadcast_to(p.data.hexmesh.nodes, (len(idx), p.sim.N, 3))
            x = simulate_contact(p.contact, A, targets, x0, stats=stats)
            if warm:
                p.contact_cache[idx] = x.detach().cpu().numpy()
                p.touched[idx] = True
            return self.embed_face(k, x), Ac, jaw
        x0 = p.cache[frames] if warm else None
        x = simulate(p.sim, A, targets, x0=x0, stats=stats)
        if warm:
            p.cache[frames] = x.detach()
            p.touched[frames.cpu().numpy()] = True
        return self.embed_face(k, x), Ac, jaw

    def embed_face(self, k: int, x: torch.Tensor) -> torch.Tensor:
        """Embedded face vertices (T,V,3) of lattice nodes x (T,N,3)."""
        return torch.stack([torch.sparse.mm(self.ids[k].W_face, xt) for xt in x])

    def basis_rows(self) -> int:
        """Rows of an actuation basis: K expressions plus the network's basis_components."""
        return self.net_config.n_expressions + self.net_config.basis_components

    def use_stored_components(self, bases_path) -> None:
        """With basis_components and kernel_mixing: every identity's component rows and kernel mixing from the
        model's stored bases (they come from its training frames, which evaluation, inference and fine-tuning do
        not have): its own where the model was trained on it, the rows resampled in canonical space if its lattice
        changed since; zero rows and the mixing [b, 0], with a warning, for an identity the model was not trained on
        (drive it in a training style: styled_basis and styled_mixing bring that style's)."""
        from pathlib import Path

        K, J = self.net_config.n_expressions, self.net_config.basis_components
        kernel = self.cfg.kernel_mixing
        if not (J or kernel) or all(p.basis is None or p.sim is None for p in self.ids):
            return
        if (self.stored_bases is None or (kernel and self.stored_mixings is None)) and not Path(bases_path).is_file():
            what = " and ".join(([f"basis_components = {J}"] if J else []) + (["kernel_mixing"] if kernel else []))
            raise InputError(bases_path, f"is missing: a model with {what} needs the bases stored with it (bases.npz "
                                         "beside model.pt)")  # fmt: skip
        stored = self.stored_bases
        if stored is None:
            stored = load_bases(bases_path, self.style_names, K, self.basis_rows())
        if kernel and self.stored_mixings is None:
            self.stored_mixings = load_mixings(bases_path, self.style_names)
        for p in self.ids:
            if p.basis is None or p.sim is None:
                continue
            if p.data.name not in stored:
                log.warning("identity %s is not one the model was trained on: its basis has no components or kernel "
                            "mixing of its own; drive it in a training identity's style", p.data.name)  # fmt: skip
                continue
            if kernel:
                p.kernel = self.stored_mixings[p.data.name].to(p.basis.device)
            if not J:
                continue
            X, B, _ = stored[p.data.name]
            X, B = X.to(p.X), B[K:].to(p.basis)
            same = X.shape == p.X.shape and bool(torch.allclose(X, p.X, atol=1e-3))
            p.basis[K:] = B if same else resample_basis(X, B, p.X).to(p.basis)

    def style_mixings(self) -> dict:
        """name -> KernelMixing of every training style with one (kernel_mixing): the training identities' own, or
        those stored with the model."""
        from .kernel_mixing import KernelMixing

        if self.stored_mixings is not None:
            return self.stored_mixings
        return {p.data.name: p.kernel for p in self.ids if isinstance(p.kernel, KernelMixing)}

    def styled_mixing(self, k: int, blend: dict[str, float]):
        """Identity k's basis mixing in a (blended) training style (the companion of styled_basis): the blend of
        the styles' kernel mixings (MixingBlend), or None for a model without kernel_mixing."""
        from .kernel_mixing import MixingBlend

        if not self.cfg.kernel_mixing or self.ids[k].basis is None:
            return None
        mixings = self.style_mixings()
        missing = sorted(n for n in blend if n not in mixings)
        if missing:
            raise InputError(None, f"no kernel mixing of style(s) {missing} (the model's: {sorted(mixings)})")
        dev = self.ids[k].basis.device
        return MixingBlend([(w, mixings[n].to(dev)) for n, w in blend.items()])

    def style_bases(self) -> dict:
        """name -> (canonical query points (n,3), actuation basis (K,n,6), jaw basis (K,6)) of every training style
        with a basis: the training identities' own, or those stored with the model (Inference)."""
        if self.stored_bases is not None:
            return self.stored_bases
        return {p.data.name: (p.X, p.basis, p.jaw_basis) for p in self.ids if p.basis is not None}

    def styled_basis(self, k: int, blend: dict[str, float]) -> tuple:
        """Identity k's (actuation basis (K,n,6), jaw basis (K,6)) in a (blended) training style, e.g.
        {"id1": 1.0}: ``sum_s w_s B_s``, each style's actuation basis resampled at k's canonical query points
        (inverse-distance weights of the 8 nearest of its own), its own where the style is k's own. (None, None)
        for a model without expression_basis."""
        p = self.ids[k]
        if p.basis is None:
            return None, None
        bases = self.style_bases()
        missing = sorted(n for n in blend if n != p.data.name and n not in bases)
        if missing:
            raise InputError(None, f"no actuation basis of style(s) {missing} (the model's: {sorted(bases)})")
        out, jaw = torch.zeros_like(p.basis), torch.zeros_like(p.jaw_basis)
        for name, w in blend.items():
            if name == p.data.name:
                out += w * p.basis
                jaw += w * p.jaw_basis
            else:
                X, B, J = bases[name]
                out += w * resample_basis(X, B, p.X).to(out)
                jaw += w * J.to(jaw)
        return out, jaw

    def style_code(self, blend: dict[str, float]) -> torch.Tensor:
        """A style code (style_dim,) as a blend of training identities' codes, e.g. {"id0": 0.3, "id1": 0.7}."""
        names = self.style_names
        unknown = sorted(set(blend) - set(names))
        if unknown:
            raise InputError(None, f"unknown style(s) {unknown}; the model knows {names}")
        total = sum(blend.values())
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"style blend weights must sum to 1, they sum to {total:g}")
        codes = self.model.style_codes
        return sum(w * codes[names.index(n)] for n, w in blend.items())


class Trainer(ModelDriver):
    """Trains one ConstraintGenerator on several identities; state is checkpointable and resumable."""

    def __init__(self, identities: list[IdentityData], cfg: TrainConfig, device="cpu"):
        sw = cfg.switches
        if sw["single"] and len(identities) != 1:
            raise InputError(None, f"variant {cfg.variant} trains on one identity, got {len(identities)}")
        K = identities[0].weights.shape[1]
        for d in identities:
            if d.weights.shape[1] != K:
                raise InputError(None, f"identity {d.name}: {d.weights.shape[1]} blendweights, expected {K}")
        self.cfg, self.device = cfg, torch.device(device)
        net = NetworkConfig.from_dict({**cfg.network, "n_expressions": K, "lipschitz": sw["lipschitz"],
                                       "siren_everywhere": sw["siren"]})  # fmt: skip
        self.net_config = net
        torch.manual_seed(cfg.seed)
        self.model = ConstraintGenerator(net, len(identities)).to(device=self.device, dtype=torch.float32)
        self.optimizer = self._optimizer()
        self.rng = torch.Generator().manual_seed(cfg.seed)
        self.ids = [_Prepared(d, cfg, self.device) for d in identities]
        if net.grid_resolution:
            self.model.actuation.set_grid_box(torch.cat([p.X for p in self.ids]))
        self.stored_bases = self.stored_mixings = None
        self.style_names = [d.name for d in identities]
        self.step = 0
        self.history: list[dict] = []
        self._reset_progress()

    def _reset_progress(self) -> None:
        self.best: dict | None = None  # {"step", "val", "model": state_dict} of the best validation so far
        self.stale = 0  # validations in a row without a new best
        self.stopped: str | None = None  # why training ended before total_steps (early stop), or None
        self.init_digest: str | None = None  # digest of the model a fine-tuning starts from

    def _optimizer(self) -> torch.optim.Adam:
        """Adam over the generator; the Lipschitz bounds c_i in their own group (``lr_lipschitz_scale``)."""
        bounds = [p for n, p in self.model.named_parameters() if n.endswith(".c")]
        rest = [p for n, p in self.model.named_parameters() if not n.endswith(".c")]
        groups = [{"params": rest, "lr_scale": 1.0}]
        if bounds:
            groups.append({"params": bounds, "lr_scale": self.cfg.lr_lipschitz_scale})
        return torch.optim.Adam(groups, lr=self.cfg.lr)

    def losses(self, k: int, frames: torch.Tensor, stats: LayerStats | None = None) -> dict:
        p, cfg = self.ids[k], self.cfg
        face, Ac, jaw = self.predict(k, frames, stats=stats)
        tgt = p.target[frames]
        out = {"position": (face - tgt).norm(dim=-1).mean()}
        n = face_normals(face, p.faces)
        out["normal"] = (1.0 - (n * p.target_normals[frames]).sum(-1)).mean()
        if Ac is not None:
            idx = torch.randint(0, Ac.shape[1], (min(cfg.act_samples, Ac.shape[1]),), generator=self.rng)
            rest = torch.eye(3, device=Ac.device)
            if p.basis is not None:  # the regularizer (Eq. 5) acts on N_A's part, not on the mixed basis
                b = p.weights[frames]
                c = self.mixing(k, self.model.code(b, self.model.style_codes[k].expand(len(b), -1)), b)
                rest = rest + sym_from6(torch.einsum("tk,kni->tni", c.to(p.basis.dtype), p.basis[:, idx]))
            out["actuation"] = (Ac[:, idx] - rest).flatten(2).norm(dim=-1).mean()
        else:
            out["actuation"] = torch.zeros((), device=face.device)
        return out

    def jaw_loss(self, k: int, frames: torch.Tensor) -> torch.Tensor:
        """The jaw supervision of identity k on its training frames (see ``TrainConfig.w_jaw``)."""
        p = self.ids[k]
        b = p.weights[frames]
        z = self.model.code(b, self.model.style_codes[k].expand(len(b), -1))
        jaw = jaw_to_identity(self.jaw_transform(k, z, b), p.jaw_frame).double()
        tgt = p.jaw_target[frames]
        if p.jaw_points is None:
            return (jaw - tgt).flatten(1).norm(dim=-1).mean()
        return (rigid_transform(jaw, p.jaw_points) - rigid_transform(tgt, p.jaw_points)).norm(dim=-1).mean()

    @property
    def total_steps(self) -> int:
        """Regression steps of the physics-informed start plus end-to-end steps."""
        return (self.cfg.fit_steps if self.ids[0].fit_target is not None else 0) + self.cfg.steps

    @property
    def fitting(self) -> bool:
        """True while the physics-informed regression runs (the first fit_steps steps)."""
        return self.ids[0].fit_target is not None and self.step < self.cfg.fit_steps

    def _set_lr(self, lr0: float, step: int, steps: int) -> float:
        """Cosine decay from lr0 to lr_final over ``steps``, applied to every parameter group."""
        cfg = self.cfg
        lr = float(cfg.lr_final + 0.5 * (lr0 - cfg.lr_final) * (1 + np.cos(np.pi * step / max(steps, 1))))
        for g in self.optimizer.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0)
        return lr

    def _sample(self, idx: np.ndarray, n: int) -> torch.Tensor:
        """n distinct frames drawn from the frame indices ``idx`` (all of them when n >= len(idx)), in order."""
        pick = torch.randperm(len(idx), generator=self.rng)[: min(n, len(idx))]
        return torch.as_tensor(idx)[pick.sort().values]

    def _jaw_and_lipschitz(self, terms: dict) -> float:
        """The jaw term on frames of every identity and the Lipschitz term, back-propagated; their seconds."""
        cfg = self.cfg
        t1 = time.perf_counter()
        jaw = torch.stack([self.jaw_loss(k, self._sample(p.train_idx, cfg.jaw_frames)) for k, p in enumerate(self.ids)])
        jaw = jaw.mean()
        (cfg.w_jaw * jaw).backward()
        terms["jaw"] = float(jaw.detach())
        lip = self.model.lipschitz_loss()
        if self.cfg.switches["lipschitz"]:
            (cfg.w_lip * lip).backward()
        terms["lipschitz"] = float(lip.detach())
        return time.perf_counter() - t1

    def step_once(self) -> dict:
        """One optimizer step: a regression step of the physics-informed start, or an end-to-end step. The
        end-to-end phase starts with a fresh Adam state: moments of the regression's gradients (another loss, of
        another scale) would make its first steps far too long and undo the start."""
        if self.fitting:
            return self.fit_step()
        if self.ids[0].fit_target is not None and self.step == self.cfg.fit_steps:
            self.optimizer = self._optimizer()
            self.stale = 0  # the early stop counts end-to-end validations only
        return self.train_step()

    def fit_step(self) -> dict:
        """Supervised regression of the actuation network onto the inverted actuations A* (no simulation): every
        identity, fit_frames training frames and fit_points Gauss points each, squared Frobenius distance; plus the
        jaw and Lipschitz terms."""
        cfg = self.cfg
        t0 = time.perf_counter()
        lr = self._set_lr(cfg.fit_lr, self.step, cfg.fit_steps)
        self.optimizer.zero_grad()
        wts = torch.tensor(SYM6_WEIGHTS, device=self.device)
        total = coef_total = 0.0
        for k, p in enumerate(self.ids):
            loc = torch.randint(0, len(p.train_idx), (min(cfg.fit_frames, len(p.train_idx)),), generator=self.rng)
            b = p.weights[torch.as_tensor(p.train_idx)[loc]]
            z = self.model.code(b, self.model.style_codes[k].expand(len(b), -1))
            m, c = self.model.modulation_code(z), self.mixing(k, z, b)
            if cfg.fit_loss == "force":
                value, surrogate = self._force_residual(k, loc, m, b, c)
            else:
                pts = torch.randint(0, p.X.shape[0], (min(cfg.fit_points, p.X.shape[0]),), generator=self.rng)
                a = self.field(k, m, b, pts, c)
                value = surrogate = (((a - p.fit_target[loc[:, None], pts]) ** 2) * wts).sum(-1).mean()
            if p.fit_coef is not None and cfg.fit_coef_weight > 0:
                coef = ((c[:, -p.fit_coef.shape[1] :] - p.fit_coef[loc]) ** 2).mean()
                surrogate = surrogate + cfg.fit_coef_weight * coef
                coef_total += float(coef.detach()) / len(self.ids)
            (surrogate / len(self.ids)).backward()
            total += float(value.detach()) / len(self.ids)
        terms = {"fit": total}
        if any(p.fit_coef is not None for p in self.ids):
            terms["coef"] = coef_total
        t_jaw = self._jaw_and_lipschitz(terms)
        self.optimizer.step()
        self.step += 1
        record = {"step": self.step, "phase": "fit", "lr": lr, **terms, "seconds_jaw": t_jaw,
                  "seconds": time.perf_counter() - t0}  # fmt: skip
        self.history.append(record)
        return record

    def _force_residual(self, k: int, loc: torch.Tensor, m: torch.Tensor, b: torch.Tensor, c: torch.Tensor):
        """(value, surrogate) of the ``force`` regression loss of identity k's training frames ``loc`` (indices into
        its train_idx) for modulation codes m and basis weights c: value = mean over frames of
        f^T K^-1 f / f0^T K^-1 f0 with f = div(R* (A - A*)) at the fitted lattice (R* = polar(F(x_t)) held fixed)
        and f0 that of A = I; the surrogate has the value's gradient (2 (df/dA)^T K^-1 f) from one solve with the
        factored K."""
        p = self.ids[k]
        sim, T = p.sim, len(loc)
        x = torch.as_tensor(p.data.lattice_fit[p.train_idx[loc.numpy()]], dtype=torch.float64, device=self.device)
        F = sim.deformation_gradient(x)  # (3,3,T,H,8)
        R, _ = polar_rotation(F, tol=1e-8)
        eye = torch.eye(3, dtype=torch.float64, device=self.device)
        Astar = eye + sym_from6(p.fit_target[loc].double())  # canonical (T,n,3,3)
        Ac = eye + sym_from6(self.field(k, m, b, c=c).double())
        dA = Ac - Astar
        if p.R is not None:
            Rw = p.R.double()
            dA = Rw.transpose(1, 2)[None] @ dA @ Rw[None]
            Astar = Rw.transpose(1, 2)[None] @ Astar @ Rw[None]

        def comp(M):  # (T,n,3,3) -> the simulator's component layout (3,3,T,H,8)
            return M.reshape(T, sim.H, 8, 3, 3).permute(3, 4, 0, 1, 2)

        f = sim.divergence(torch.einsum("ik...,kj...->ij...", R, comp(dA)))[:, sim.free]
        f0 = sim.divergence(pol.matmul(R, comp(eye - Astar)))[:, sim.free]
        with torch.no_grad():
            y, y0 = sim._solve(f.detach()), sim._solve(f0)
            ref = (f0 * y0).flatten(1).sum(1).clamp_min(1e-30)
        value = ((f.detach() * y).flatten(1).sum(1) / ref).mean()
        surrogate = (2.0 * (f * y).flatten(1).sum(1) / ref).mean()
        return value, surrogate

    @torch.no_grad()
    def validate(self, frames_per_identity: int | None = None) -> dict:
        """Mean per-vertex error [mm] of the simulated face on the held-out validation frames of every identity
        (``val_frames`` of them, evenly strided): {"val": mean over identities, "val_<name>": per identity}."""
        n = frames_per_identity or self.cfg.val_frames
        out = {}
        for k, p in enumerate(self.ids):
            if not len(p.val_idx):
                continue
            sel = p.val_idx[np.unique(np.linspace(0, len(p.val_idx) - 1, min(n, len(p.val_idx))).round().astype(int))]
            errs = []
            for s in range(0, len(sel), 8):
                fr = torch.as_tensor(sel[s : s + 8])
                face, _, _ = self.predict(k, fr)
                errs.append((face - p.target[fr]).norm(dim=-1).mean(1))
            out[f"val_{p.data.name}"] = float(torch.cat(errs).mean())
        if out:
            out["val"] = float(np.mean(list(out.values())))
        return out

    def train_step(self) -> dict:
        cfg = self.cfg
        t0 = time.perf_counter()
        e2e = self.step - (self.total_steps - cfg.steps)
        lr = self._set_lr(cfg.lr, e2e, cfg.steps)
        n_id = min(cfg.identities_per_step, len(self.ids))
        chosen = torch.randperm(len(self.ids), generator=self.rng)[:n_id].tolist()
        self.optimizer.zero_grad()
        record = {"step": self.step, "phase": "train", "lr": lr, "identities": [self.ids[k].data.name for k in chosen]}
        terms = {"position": 0.0, "normal": 0.0, "actuation": 0.0}
        pd_its, t_fwd, t_bwd, t_sim_fwd, t_sim_bwd = [], 0.0, 0.0, 0.0, 0.0
        for k in chosen:
            frames = self._sample(self.ids[k].train_idx, cfg.frames_per_identity)
            stats = LayerStats()
            t1 = time.perf_counter()
            L = self.losses(k, frames, stats)
            t_fwd += time.perf_counter() - t1
            total = (L["position"] + cfg.w_normal * L["normal"] + cfg.w_act * L["actuation"]) / n_id
            t1 = time.perf_counter()
            total.backward()
            t_bwd += time.perf_counter() - t1
            for key in terms:
                terms[key] += float(L[key].detach()) / n_id
            if stats.forward is not None:
                pd_its.extend(stats.forward.iterations.tolist())
            pd_its.extend(c.iterations for c in stats.contact)
            t_sim_fwd += stats.seconds_forward
            t_sim_bwd += stats.seconds_backward
        t_jaw = self._jaw_and_lipschitz(terms)  # every identity: the jaw term needs no simulation
        self.optimizer.step()
        self.step += 1
        record.update(terms, pd_iterations=float(np.mean(pd_its)) if pd_its else 0.0,
                      seconds_forward=t_fwd, seconds_backward=t_bwd, seconds_sim_forward=t_sim_fwd,
                      seconds_sim_backward=t_sim_bwd, seconds_network=t_fwd - t_sim_fwd + t_bwd - t_sim_bwd + t_jaw,
                      seconds=time.perf_counter() - t0)  # fmt: skip
        self.history.append(record)
        return record

    # ------------------------------------------------------------------ checkpoints
    def fingerprint(self) -> str:
        """The settings, the identities and the content of every input as JSON: a checkpoint resumes only the run
        it came from. ``steps`` is left out, so raising it continues a finished run."""
        import json

        skip = ("steps", "checkpoint_every", "log_every")
        cfg = {k: v for k, v in asdict(self.cfg).items() if k not in skip}
        return json.dumps({"config": cfg, "identities": [p.data.name for p in self.ids],
                           "inputs": [content_digest(p.data) for p in self.ids], "init": self.init_digest,
                           "code": code_digest()},
                          sort_keys=True, default=str)  # fmt: skip

    def state(self) -> dict:
        """The resumable state. Of the warm-start caches only the frames training has replaced: the rest are
        rebuilt from the inputs (a full cache is hundreds of MB, and writing it dominated the regression)."""
        caches = []
        for p in self.ids:
            idx = np.flatnonzero(p.touched)
            x = None if p.cache is None else p.cache[torch.as_tensor(idx, device=p.cache.device)]
            contact = None if p.contact_cache is None else torch.as_tensor(p.contact_cache[idx])
            caches.append({"frames": torch.as_tensor(idx), "x": x, "contact": contact})
        return {"step": self.step, "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "fingerprint": self.fingerprint(),
                "rng": self.rng.get_state(), "torch_rng": torch.get_rng_state(),
                "caches": caches, "history_len": len(self.history),
                "best": self.best, "stale": self.stale, "stopped": self.stopped}  # fmt: skip

    def load_state(self, st: dict) -> None:
        self.step = int(st["step"])
        self.model.load_state_dict(st["model"])
        self.optimizer.load_state_dict(st["optimizer"])
        self.rng.set_state(st["rng"])
        torch.set_rng_state(st["torch_rng"])
        for p, c in zip(self.ids, st["caches"], strict=True):
            idx = c["frames"].numpy()
            p.touched[idx] = True
            if c["x"] is not None:
                p.cache[torch.as_tensor(idx, device=p.cache.device)] = c["x"].to(p.cache)
            if c["contact"] is not None:
                p.contact_cache[idx] = c["contact"].numpy()
        self.best, self.stale, self.stopped = st["best"], int(st["stale"]), st["stopped"]

    # ------------------------------------------------------------------ validation and early stop
    def validation_due(self, was_fitting: bool) -> bool:
        """Whether a validation follows the step just taken (``was_fitting``: it was a regression step)."""
        every = self.cfg.fit_val_every if was_fitting else self.cfg.val_every
        return bool(every and self.step % every == 0) or self.step == self.total_steps or \
            (was_fitting and not self.fitting)  # fmt: skip

    def run_validation(self) -> dict | None:
        """Validate, update the best model and the early stop, append the record to the history and return it
        (None without validation frames)."""
        t0 = time.perf_counter()
        v = self.validate()
        if not v:
            return None
        new = self.after_validation(v["val"])
        rec = {"step": self.step, "phase": "validation", **v, "best": new, "seconds": time.perf_counter() - t0}
        self.history.append(rec)
        return rec

    def after_validation(self, val: float) -> bool:
        """Record a validation error [mm]; returns True when it is a new best. Raises TrainingDiverged when it is
        not finite or more than 5x the best (the last checkpoint, written before, stays the last good one)."""
        import copy

        if not np.isfinite(val) or (self.best is not None and val > 5.0 * self.best["val"]):
            best = "none yet" if self.best is None else f"{self.best['val']:.4f} mm at step {self.best['step']}"
            raise TrainingDiverged(f"validation error {val:.4g} mm at step {self.step} (best {best}): the training "
                                   "diverged; the last checkpoint is kept")  # fmt: skip
        gain = self.best is None or val < (1.0 - self.cfg.min_improvement) * self.best["val"]
        if self.best is None or val < self.best["val"]:  # a small gain does not reset patience, but is kept
            self.best = {"step": self.step, "val": float(val), "model": copy.deepcopy(self.model.state_dict())}
        if gain:
            self.stale = 0
            return True
        self.stale += 1
        if self.cfg.patience and self.stale >= self.cfg.patience and not self.fitting:
            self.stopped = (f"early stop at step {self.step}: {self.stale} validations without a "
                            f"{100 * self.cfg.min_improvement:g}% gain; best {self.best['val']:.4f} mm at step "
                            f"{self.best['step']}")  # fmt: skip
        return False

    def meta(self) -> dict:
        best = None if self.best is None else {"step": self.best["step"], "val_mm": self.best["val"]}
        return {"variant": self.cfg.variant, "identities": [p.data.name for p in self.ids],
                "network": asdict(self.net_config), "config": asdict(replace(self.cfg)), "step": self.step,
                "best": best, "stopped": self.stopped,
                "train_frames": {p.data.name: len(p.train_idx) for p in self.ids},
                "val_frames": {p.data.name: len(p.val_idx) for p in self.ids}}  # fmt: skip


class Inference(ModelDriver):
    """A trained model (model.pt and its model.json) driving ``target``, any identity with a lattice and mapping,
    as identity 0 (``ids[0]``). Style codes by the training identities' names (``style_names``, style_code); pass
    explicit ``style`` codes to predict().

    A model trained with expression_basis needs the target's expressions (its own basis) and, for the other
    training styles' bases (styled_basis) and the network's basis_components, ``bases_path`` (default: bases.npz
    beside the model, when there)."""

    def __init__(self, model_path, meta_path, target: IdentityData, device="cpu", bases_path=None):
        from pathlib import Path

        meta = load_model_meta(meta_path)
        self.cfg = cfg = _model_config(meta, meta_path).for_evaluation()
        self.device = torch.device(device)
        self.net_config = NetworkConfig.from_dict(meta["network"])
        self.model = ConstraintGenerator(self.net_config, len(meta["identities"])).to(
            device=self.device, dtype=torch.float32
        )
        load_weights(self.model, model_path, meta_path)
        self.style_names = list(meta["identities"])
        self.rng = torch.Generator().manual_seed(cfg.seed)
        self.ids = [_Prepared(target, cfg, self.device)]
        self.stored_bases = self.stored_mixings = None
        if self.ids[0].basis is not None:
            bases_path = Path(model_path).with_name("bases.npz") if bases_path is None else Path(bases_path)
            if bases_path.is_file():
                self.stored_bases = load_bases(bases_path, self.style_names, self.net_config.n_expressions,
                                               self.basis_rows())  # fmt: skip
            self.use_stored_components(bases_path)


def resample_basis(X: torch.Tensor, B: torch.Tensor, Y: torch.Tensor, neighbours: int = 8) -> torch.Tensor:
    """An actuation basis B (K,n,6) given at canonical points X (n,3), at the points Y (m,3): inverse-distance
    weights of the ``neighbours`` nearest (a point within 1e-6 mm takes that point's value exactly)."""
    from scipy.spatial import cKDTree

    Xn, Yn = X.detach().cpu().double().numpy(), Y.detach().cpu().double().numpy()
    d, i = cKDTree(Xn).query(Yn, k=min(neighbours, len(Xn)))
    d, i = d.reshape(len(Yn), -1), i.reshape(len(Yn), -1)
    w = 1.0 / np.maximum(d, 1e-6) ** 2
    exact = d[:, 0] <= 1e-6
    w[exact] = 0.0
    w[exact, 0] = 1.0
    w /= w.sum(1, keepdims=True)
    wt = torch.as_tensor(w, dtype=torch.float32, device=B.device)
    return (B.float()[:, torch.as_tensor(i, device=B.device)] * wt[None, :, :, None]).sum(2)


def save_bases(path, bases: dict, mixings: dict | None = None) -> None:
    """The training styles' actuation bases (Trainer.style_bases) as an npz: names (S,), X_<name> (n,3) float32,
    basis_<name> (K,n,6) float16, jaw_<name> (K,6) float32 (style transfer and blending at inference); with
    kernel_mixing their maps (Trainer.style_mixings) as kernel_<name>_anchors (T,K), _lin (K+1,R), _alpha (T,R)
    float32 and _gamma."""
    from .io import save_npz

    arrays = {"names": np.array(sorted(bases))}
    for name, m in (mixings or {}).items():
        arrays.update(m.to_arrays(f"kernel_{name}_"))
    for name, (X, B, J) in bases.items():
        arrays[f"X_{name}"] = X.detach().cpu().numpy().astype(np.float32)
        arrays[f"basis_{name}"] = B.detach().cpu().numpy().astype(np.float16)
        arrays[f"jaw_{name}"] = J.detach().cpu().numpy().astype(np.float32)
    save_npz(path, arrays)


def load_bases(path, names: list[str], n_expressions: int, n_rows: int | None = None) -> dict:
    """The file of :func:`save_bases`, checked: name -> (X (n,3), basis (R,n,c), jaw basis (K,6)) float32
    tensors; R = ``n_rows`` (default K, the expressions; more with the network's basis_components)."""
    from .io import InputError, load_npz

    d = load_npz(path, required=("names",))
    have = [str(n) for n in d["names"]]
    if sorted(have) != sorted(names):
        raise InputError(path, f"holds the bases of {have}, the model was trained on {names}")
    out = {}
    K = n_expressions
    rows = K if n_rows is None else n_rows
    for n in have:
        X, B, J = d.get(f"X_{n}"), d.get(f"basis_{n}"), d.get(f"jaw_{n}")
        if X is None or B is None or J is None or X.ndim != 2 or X.shape[1] != 3 or B.ndim != 3 \
                or B.shape[:2] != (rows, len(X)) or J.shape != (K, 6):  # fmt: skip
            raise InputError(path, f"style {n}: X_{n} (n,3), basis_{n} ({rows},n,c) and jaw_{n} ({K},6) expected")
        out[n] = tuple(torch.as_tensor(a, dtype=torch.float32) for a in (X, B, J))
    return out


def load_mixings(path, names: list[str]) -> dict:
    """The kernel mixings of :func:`save_bases`: name -> KernelMixing for each of ``names``; InputError naming the
    file where one is missing."""
    from .io import load_npz
    from .kernel_mixing import KernelMixing

    d = load_npz(path, required=("names",))
    out = {n: KernelMixing.from_arrays(d, f"kernel_{n}_") for n in names}
    missing = sorted(n for n, m in out.items() if m is None)
    if missing:
        raise InputError(path, f"holds no kernel mixing of style(s) {missing}: the model was trained with "
                               "kernel_mixing (retrain it, or write its bases again)")  # fmt: skip
    return out


def load_weights(model: ConstraintGenerator, model_path, meta_path) -> None:
    """A trained model's weights (model.pt) into ``model``, left in eval mode; InputError naming the file when they
    are not the weights of the network its sidecar ``meta_path`` describes."""
    try:
        model.load_state_dict(torch.load(model_path, map_location=model.style_codes.device, weights_only=True))
    except Exception as exc:
        raise InputError(model_path, f"cannot be loaded as the model of {meta_path} ({exc})") from exc
    model.eval()


def load_model_meta(path) -> dict:
    """A trained model's sidecar (model.json), checked for the keys every consumer reads."""
    from .io import load_json

    return load_json(path, ("config", "network", "identities"), what="model sidecar (model.json)")


def _model_config(meta: dict, meta_path) -> TrainConfig:
    """The TrainConfig of a model sidecar; InputError naming the file when its settings are not this version's."""
    from .io import InputError

    try:
        return TrainConfig.from_dict(meta["config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise InputError(meta_path, f"holds settings this version cannot read ({exc})") from exc


class TrainingDiverged(RuntimeError):
    """The validation error turned non-finite or blew up; the message names the step."""


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """A digest of the package's source: a checkpoint written by other code is not resumed (its model may not
    mean the same), so a changed model's rerun starts afresh instead of writing the old model again. Read once
    per process (every checkpoint asks for it): the digest of the code that runs, even if the files change."""
    import hashlib
    from pathlib import Path

    h = hashlib.blake2b(digest_size=16)
    root = Path(__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def content_digest(data: IdentityData) -> str:
    """A digest of everything an identity brings to training (arrays, embedding, mapping weights)."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    arrays = [data.hexmesh.nodes, data.hexmesh.hexes, data.faces, data.jaw_frame, data.frames_face, data.frames_jaw,
              data.weights, data.sequence, data.lattice_fit, data.lip_mask,
              *(data.expressions or (None,))]  # fmt: skip
    for name in sorted(data.embedding.surfaces):
        e = data.embedding[name]
        arrays += [e.hex, e.weights, e.attached]
    if data.mapping is not None:
        arrays += [v.detach().cpu().numpy() for v in data.mapping.state_dict().values()]
    for a in arrays:
        h.update(b"none" if a is None else np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def load_identity(name, hexmesh, embedding, capture, meta, weights, mapping, mapping_meta,
                  lattice_fit=None, expressions=None) -> IdentityData:  # fmt: skip
    """An identity's training inputs from its stage outputs (paths), checked for consistency.

    ``lattice_fit``: the identity's fit-lattice output (the physics-informed start), or None; ``expressions``: its
    capture/expressions.npz (the actuation basis, expression_basis), or None."""
    from .embedding import Embedding
    from .io import InputError, load_npz
    from .lattice import HexMesh
    from .mapping import load_mapping

    mesh = HexMesh.from_npz(hexmesh)
    emb = Embedding.from_npz(embedding, n_hexes=mesh.n_hexes)
    if "face" not in emb or "face" not in emb.faces:
        raise InputError(embedding, "holds no embedded face with its triangles (face_hex, face_faces)")
    cap = load_npz(capture, required=("face", "mandible"))
    w = load_npz(weights, required=("train_weights",))["train_weights"]
    m = load_npz(meta, required=("jaw_frame",))
    lip = m.get("lip_mask")
    V = len(emb["face"].hex)
    if cap["face"].ndim != 3 or cap["face"].shape[1:] != (V, 3):
        raise InputError(capture, f"face must be (T,{V},3) to match the embedding, got {cap['face'].shape}")
    if len(w) != len(cap["face"]):
        raise InputError(weights, f"train_weights has {len(w)} frames, the capture {len(cap['face'])}")
    if w.ndim != 2:
        raise InputError(weights, f"train_weights must be (T,K), got {w.shape}")
    if "expression_names" in m and len(m["expression_names"]) != w.shape[1]:
        raise InputError(weights, f"train_weights has {w.shape[1]} blendweights per frame, {meta} names "
                                  f"{len(m['expression_names'])} expressions: projected onto another rig")  # fmt: skip
    seq = cap.get("sequence")
    if seq is not None and seq.shape != (len(cap["face"]),):
        raise InputError(capture, f"sequence must be ({len(cap['face'])},), got {seq.shape}")
    fit = None
    if lattice_fit is not None:
        fit = load_npz(lattice_fit, required=("x",))["x"]
        if fit.shape != (len(cap["face"]), mesh.n_nodes, 3):
            raise InputError(lattice_fit, f"x must be ({len(cap['face'])},{mesh.n_nodes},3) for {capture} and "
                                          f"{hexmesh}, got {fit.shape}: fitted to other inputs")  # fmt: skip
    return IdentityData(name=name, hexmesh=mesh, embedding=emb, faces=emb.faces["face"], jaw_frame=m["jaw_frame"],
                        frames_face=cap["face"], frames_jaw=cap["mandible"], weights=w,
                        mapping=load_mapping(mapping, mapping_meta),
                        lip_mask=None if lip is None else np.asarray(lip, bool), sequence=seq,
                        lattice_fit=fit, expressions=load_expressions(expressions, V, w.shape[1]))  # fmt: skip


def load_expressions(path, n_vertices: int, n_expressions: int) -> tuple | None:
    """(face (K,V,3), mandible (K,4,4)) of an expressions.npz, checked against the embedded face and the K
    blendweights; None for no path."""
    if path is None:
        return None
    from .io import InputError, load_npz

    e = load_npz(path, required=("face", "mandible"))
    if e["face"].shape != (n_expressions, n_vertices, 3):
        raise InputError(path, f"face must be ({n_expressions},{n_vertices},3) (K expressions of the embedded "
                               f"face), got {e['face'].shape}")  # fmt: skip
    if e["mandible"].shape != (n_expressions, 4, 4):
        raise InputError(path, f"mandible must be ({n_expressions},4,4), got {e['mandible'].shape}")
    if not (np.isfinite(e["face"]).all() and np.isfinite(e["mandible"]).all()):
        raise InputError(path, "face or mandible holds NaN or inf")
    return np.asarray(e["face"], np.float64), np.asarray(e["mandible"], np.float64)


def run_training(data: list[IdentityData], cfg: TrainConfig, device, out_model, out_meta, out_log, checkpoint,
                 resume: bool = True, progress: bool = False, init_model=None, init_meta=None,
                 out_curve=None, out_bases=None) -> Trainer:  # fmt: skip
    """Train with checkpoints, validation and early stopping; resume from ``checkpoint`` when it exists, ``resume``
    is set and it was written by this run (same settings and input content).

    The physics-informed regression (``fit_steps``) comes first, then the end-to-end steps; every ``val_every``
    steps (and when the regression ends) the held-out validation frames are simulated, and the written model is
    the best by validation error. SIGTERM/SIGINT write a checkpoint, then exit. ``init_model`` / ``init_meta``:
    start from a trained model of the same identities and network (fine-tuning, e.g. with contact).
    ``out_curve``: a PNG of the training and validation curves. ``out_bases``: the training styles' actuation
    bases (expression_basis; save_bases), which inference needs to transfer or blend a style."""
    import hashlib
    import json
    import signal
    from pathlib import Path

    from tqdm.auto import tqdm

    from .io import InputError, atomic_path, outputs_together

    if init_model is not None and cfg.fit_steps and cfg.switches["physics"]:
        raise InputError(None, f"fit_steps = {cfg.fit_steps}: a training from a trained model (--init-model) "
                               "starts end to end; set fit_steps to 0")  # fmt: skip
    if cfg.kernel_mixing and cfg.switches["physics"] and init_model is None and not cfg.fit_steps:
        raise InputError(None, "kernel_mixing is fitted to the training frames' inverted actuations: it needs "
                               "the physics-informed start (fit_steps > 0, with fit-lattice's output) or "
                               "--init-model")  # fmt: skip
    trainer = Trainer(data, cfg, device=device)
    if init_model is not None:
        meta = load_model_meta(init_meta)
        names = [d.name for d in data]
        if meta.get("identities") != names:
            raise InputError(init_meta, f"model trained on {meta.get('identities')}, given {names}")
        try:
            trainer.model.load_state_dict(torch.load(init_model, map_location=trainer.device, weights_only=True))
        except Exception as exc:
            raise InputError(init_model, f"cannot start this training ({exc})") from exc
        trainer.init_digest = hashlib.blake2b(Path(init_model).read_bytes(), digest_size=16).hexdigest()
        log.info("starting from %s (trained %s steps)", init_model, meta.get("step"))
        trainer.use_stored_components(Path(init_model).with_name("bases.npz"))
    ckpt = Path(checkpoint)
    partial = Path(out_log).with_suffix(".partial.json")
    if resume and ckpt.is_file():
        try:
            st = torch.load(ckpt, map_location=trainer.device, weights_only=True)
        except Exception as exc:
            problem = f"is not a readable checkpoint ({type(exc).__name__}); delete it to start afresh"
            raise InputError(ckpt, problem) from exc
        if st.get("fingerprint") != trainer.fingerprint():
            log.warning("%s was written by a run with other settings, inputs or code; starting afresh", ckpt)
        else:
            trainer.load_state(st)
            if partial.is_file():
                trainer.history = json.loads(partial.read_text())[: st["history_len"]]
            log.info("resumed from %s at step %d", ckpt, trainer.step)

    def save_checkpoint():
        with atomic_path(ckpt, suffix=".pt", alone=True) as tmp:
            torch.save(trainer.state(), tmp)
        with atomic_path(partial, alone=True) as tmp:
            tmp.write_text(json.dumps(trainer.history))

    interrupted = []

    def on_signal(signum, frame):
        interrupted.append(signum)

    handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    total = trainer.total_steps
    bar = tqdm(total=total, initial=trainer.step, desc="train", unit="step", disable=not progress)
    try:
        if trainer.step == 0 and not trainer.fitting and total and (v := trainer.run_validation()) is not None:
            # an end-to-end start is validated first: the written model is never worse than the start
            log.info("step 0: validation %.4f mm (%.1f s)", v["val"], v["seconds"])
        while trainer.step < total and trainer.stopped is None:
            was_fitting = trainer.fitting
            try:
                rec = trainer.step_once()
            except ConvergenceError as exc:  # never a gradient through a non-equilibrium
                raise TrainingDiverged(f"step {trainer.step + 1}: {exc}; the step was not taken (the last "
                                       f"checkpoint, {ckpt}, is kept)") from exc  # fmt: skip
            bar.update(1)
            if trainer.step % cfg.log_every == 0 or trainer.step == total:
                _log_step(trainer.step, rec)
            if trainer.validation_due(was_fitting) and (v := trainer.run_validation()) is not None:
                log.info("step %d: validation %.4f mm%s (%.1f s)", trainer.step, v["val"],
                         " (best)" if v["best"] else "", v["seconds"])  # fmt: skip
            if trainer.step % cfg.checkpoint_every == 0 or trainer.stopped is not None:
                save_checkpoint()
            if interrupted:
                save_checkpoint()
                log.warning("signal %d: checkpoint written at step %d; exiting", interrupted[0], trainer.step)
                raise SystemExit(128 + interrupted[0])
    finally:
        bar.close()
        for sig, hnd in handlers.items():
            signal.signal(sig, hnd)
    save_checkpoint()  # the finished state (same fingerprint only: a changed run cannot take it)
    if trainer.stopped:
        log.info("%s", trainer.stopped)
    state = trainer.model.state_dict() if trainer.best is None else trainer.best["model"]
    with outputs_together():  # the model, its sidecars and bases land together
        with atomic_path(out_model, suffix=".pt") as tmp:
            torch.save(state, tmp)
        with atomic_path(out_meta, suffix=".json") as tmp:
            tmp.write_text(json.dumps(trainer.meta(), indent=2))
        with atomic_path(out_log, suffix=".json") as tmp:
            tmp.write_text(json.dumps(trainer.history, indent=1))
        if out_curve is not None:
            with atomic_path(out_curve, suffix=".png") as tmp:
                plot_training_curve(trainer.history, tmp, title=f"{cfg.variant}")
        if out_bases is not None:
            save_bases(out_bases, trainer.style_bases(), trainer.style_mixings())
    return trainer


def _log_step(step: int, rec: dict) -> None:
    if rec["phase"] == "fit":
        log.info("step %d (fit): actuation %.4g, jaw %.4g mm, %.2f s", step, rec["fit"], rec["jaw"], rec["seconds"])
        return
    log.info("step %d: position %.4f mm, normal %.4g, actuation %.4g, jaw %.4g, lipschitz %.4g, "
             "PD its %.1f, %.2f s (network %.2f, sim forward %.2f, sim backward %.2f)", step,
             rec["position"], rec["normal"], rec["actuation"], rec["jaw"], rec["lipschitz"],
             rec["pd_iterations"], rec["seconds"], rec["seconds_network"], rec["seconds_sim_forward"],
             rec["seconds_sim_backward"])  # fmt: skip


def plot_training_curve(history: list[dict], path, title: str = "") -> None:
    """Training position term and validation error [mm] against step (and the regression loss) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    tr = [(r["step"], r["position"]) for r in history if r.get("phase") == "train"]
    va = [(r["step"], r["val"]) for r in history if r.get("phase") == "validation"]
    if tr:
        s, v = np.array(tr).T
        k = max(1, len(v) // 50)
        ax.plot(s, v, color="0.75", lw=0.8, label="training position term (per step)")
        if k > 1:
            ax.plot(s[k - 1 :], np.convolve(v, np.ones(k) / k, "valid"), color="C0", label=f"training, mean of {k}")
    if va:
        s, v = np.array(va).T
        ax.plot(s, v, "o-", color="C3", ms=3, label="validation error")
    fit = [r["step"] for r in history if r.get("phase") == "fit"]
    if fit:
        ax.axvspan(0, max(fit), color="C2", alpha=0.08, label="physics-informed regression")
    ax.set_xlabel("step")
    ax.set_ylabel("mean per-vertex error [mm]")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)

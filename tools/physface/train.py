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

import logging
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import torch

from .config import build_config
from .layer import LayerStats, simulate, simulate_contact
from .networks import ConstraintGenerator, NetworkConfig, jaw_to_identity
from .polar import polar_rotation
from .sim import ShapeTargetingSim, SimConfig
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
        self.cache = None if self.sim is None else self.sim.rest.expand(T, -1, -1).clone()
        self.contact = self.contact_cache = None
        if cfg.contact is not None and self.sim is not None:
            from .contact import ContactConfig, ContactSolver
            from .infer import lip_proxy

            if data.lip_mask is None:
                raise ValueError(f"identity {data.name}: contact training needs its lip mask (meta lip_mask)")
            Wc, tri, _ = lip_proxy(sp.csr_matrix(Wf), data.faces, data.lip_mask)
            self.contact = ContactSolver(self.sim, Wc, tri, ContactConfig.from_dict(cfg.contact))
            # per frame the last contact solution: collision-free by construction, the next solve starts there
            self.contact_cache = np.broadcast_to(mesh.nodes, (T, *mesh.nodes.shape)).copy()


class Trainer:
    """Trains one ConstraintGenerator on several identities; state is checkpointable and resumable."""

    def __init__(self, identities: list[IdentityData], cfg: TrainConfig, device="cpu"):
        sw = cfg.switches
        if sw["single"] and len(identities) != 1:
            raise ValueError(f"variant {cfg.variant} trains on one identity, got {len(identities)}")
        K = identities[0].weights.shape[1]
        for d in identities:
            if d.weights.shape[1] != K:
                raise ValueError(f"identity {d.name}: {d.weights.shape[1]} blendweights, expected {K}")
        self.cfg, self.device = cfg, torch.device(device)
        net = NetworkConfig.from_dict({**cfg.network, "n_expressions": K, "lipschitz": sw["lipschitz"],
                                       "siren_everywhere": sw["siren"]})  # fmt: skip
        self.net_config = net
        torch.manual_seed(cfg.seed)
        self.model = ConstraintGenerator(net, len(identities)).to(device=self.device, dtype=torch.float32)
        self.optimizer = self._optimizer()
        self.rng = torch.Generator().manual_seed(cfg.seed)
        self.ids = [_Prepared(d, cfg, self.device) for d in identities]
        self.step = 0
        self.history: list[dict] = []

    def _optimizer(self) -> torch.optim.Adam:
        """Adam over the generator; the Lipschitz bounds c_i in their own group (``lr_lipschitz_scale``)."""
        bounds = [p for n, p in self.model.named_parameters() if n.endswith(".c")]
        rest = [p for n, p in self.model.named_parameters() if not n.endswith(".c")]
        groups = [{"params": rest, "lr_scale": 1.0}]
        if bounds:
            groups.append({"params": bounds, "lr_scale": self.cfg.lr_lipschitz_scale})
        return torch.optim.Adam(groups, lr=self.cfg.lr)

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
        jaw = jaw_to_identity(self.model.jaw_transform(z), p.jaw_frame)
        if p.sim is None:  # displacement variant
            d = self.model.actuation(p.X.expand(len(b), -1, -1), m[:, None].expand(-1, p.X.shape[0], -1))[..., :3]
            d = d * self.cfg.displacement_scale_mm
            if p.R is not None:
                d = torch.einsum("nji,tnj->tni", p.R, d)
            return d.double(), None, jaw, None
        Ac = self.model.actuation_field(p.X, m)  # (T,n,3,3) canonical
        A = Ac if p.R is None else p.R.transpose(1, 2)[None] @ Ac @ p.R[None]
        if actuation_mask is not None:
            s_ = actuation_mask.to(A.dtype)[None, :, None, None]
            A = (1 - s_) * A + s_ * torch.eye(3, dtype=A.dtype, device=A.device)
        A = A.reshape(len(b), p.sim.H, 8, 3, 3).double()
        targets = None if p.bones is None else p.bones.targets(jaw.double())
        return A, Ac, jaw, targets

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
            return self.embed_face(k, x), Ac, jaw
        x0 = p.cache[frames] if warm else None
        x = simulate(p.sim, A, targets, x0=x0, stats=stats)
        if warm:
            p.cache[frames] = x.detach()
        return self.embed_face(k, x), Ac, jaw

    def embed_face(self, k: int, x: torch.Tensor) -> torch.Tensor:
        """Embedded face vertices (T,V,3) of lattice nodes x (T,N,3)."""
        return torch.stack([torch.sparse.mm(self.ids[k].W_face, xt) for xt in x])

    def losses(self, k: int, frames: torch.Tensor, stats: LayerStats | None = None) -> dict:
        p, cfg = self.ids[k], self.cfg
        face, Ac, jaw = self.predict(k, frames, stats=stats)
        tgt = p.target[frames]
        out = {"position": (face - tgt).norm(dim=-1).mean()}
        n = face_normals(face, p.faces)
        out["normal"] = (1.0 - (n * p.target_normals[frames]).sum(-1)).mean()
        if Ac is not None:
            idx = torch.randint(0, Ac.shape[1], (min(cfg.act_samples, Ac.shape[1]),), generator=self.rng)
            out["actuation"] = (Ac[:, idx] - torch.eye(3, device=Ac.device)).flatten(2).norm(dim=-1).mean()
        else:
            out["actuation"] = torch.zeros((), device=face.device)
        return out

    def jaw_loss(self, k: int, frames: torch.Tensor) -> torch.Tensor:
        """The jaw supervision of identity k on its training frames (see ``TrainConfig.w_jaw``)."""
        p = self.ids[k]
        b = p.weights[frames]
        z = self.model.code(b, self.model.style_codes[k].expand(len(b), -1))
        jaw = jaw_to_identity(self.model.jaw_transform(z), p.jaw_frame).double()
        tgt = p.jaw_target[frames]
        if p.jaw_points is None:
            return (jaw - tgt).flatten(1).norm(dim=-1).mean()
        return (rigid_transform(jaw, p.jaw_points) - rigid_transform(tgt, p.jaw_points)).norm(dim=-1).mean()

    def train_step(self) -> dict:
        cfg = self.cfg
        t0 = time.perf_counter()
        lr = float(cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + np.cos(np.pi * self.step / max(cfg.steps, 1))))
        for g in self.optimizer.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0)
        n_id = min(cfg.identities_per_step, len(self.ids))
        chosen = torch.randperm(len(self.ids), generator=self.rng)[:n_id].tolist()
        self.optimizer.zero_grad()
        record = {"step": self.step, "lr": lr, "identities": [self.ids[k].data.name for k in chosen]}
        terms = {"position": 0.0, "normal": 0.0, "actuation": 0.0}
        pd_its, t_fwd, t_bwd, t_sim_fwd, t_sim_bwd = [], 0.0, 0.0, 0.0, 0.0
        for k in chosen:
            T = len(self.ids[k].data.frames_face)
            frames = torch.randint(0, T, (min(cfg.frames_per_identity, T),), generator=self.rng)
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
        t1 = time.perf_counter()
        jaw_terms = []
        for k, p in enumerate(self.ids):  # every identity: the jaw term needs no simulation
            T = len(p.weights)
            jaw_terms.append(self.jaw_loss(k, torch.randint(0, T, (min(cfg.jaw_frames, T),), generator=self.rng)))
        jaw = torch.stack(jaw_terms).mean()
        (cfg.w_jaw * jaw).backward()
        terms["jaw"] = float(jaw.detach())
        t_jaw = time.perf_counter() - t1
        lip = self.model.lipschitz_loss()
        if self.cfg.switches["lipschitz"]:
            (cfg.w_lip * lip).backward()
        self.optimizer.step()
        self.step += 1
        record.update(terms, lipschitz=float(lip.detach()), pd_iterations=float(np.mean(pd_its)) if pd_its else 0.0,
                      seconds_forward=t_fwd, seconds_backward=t_bwd, seconds_sim_forward=t_sim_fwd,
                      seconds_sim_backward=t_sim_bwd, seconds_network=t_fwd - t_sim_fwd + t_bwd - t_sim_bwd + t_jaw,
                      seconds=time.perf_counter() - t0)  # fmt: skip
        self.history.append(record)
        return record

    @classmethod
    def for_inference(cls, model_path, meta_path, target: IdentityData, device="cpu") -> Trainer:
        """A trained model driving ``target`` (any identity with a lattice and mapping). Style codes by the
        training identities' names: ``trainer.style_names``; pass explicit ``style`` codes to predict()."""
        import json
        from pathlib import Path

        from .io import InputError

        meta = json.loads(Path(meta_path).read_text())
        cfg = replace(TrainConfig.from_dict(meta["config"]), steps=0, contact=None)  # contact is infer's own
        self = cls.__new__(cls)
        self.cfg, self.device = cfg, torch.device(device)
        self.net_config = NetworkConfig.from_dict(meta["network"])
        self.model = ConstraintGenerator(self.net_config, len(meta["identities"])).to(
            device=self.device, dtype=torch.float32
        )
        try:
            self.model.load_state_dict(torch.load(model_path, map_location=self.device, weights_only=True))
        except Exception as exc:
            raise InputError(model_path, f"cannot be loaded as the model of {meta_path} ({exc})") from exc
        self.model.eval()
        self.style_names = list(meta["identities"])
        self.rng = torch.Generator().manual_seed(cfg.seed)
        self.ids = [_Prepared(target, cfg, self.device)]
        self.step, self.history, self.optimizer = 0, [], None
        return self

    def style_code(self, blend: dict[str, float]) -> torch.Tensor:
        """A style code (style_dim,) as a blend of training identities' codes, e.g. {"id0": 0.3, "id1": 0.7}."""
        names = getattr(self, "style_names", [p.data.name for p in self.ids])
        unknown = sorted(set(blend) - set(names))
        if unknown:
            raise ValueError(f"unknown style(s) {unknown}; the model knows {names}")
        total = sum(blend.values())
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"style blend weights must sum to 1, they sum to {total:g}")
        codes = self.model.style_codes
        return sum(w * codes[names.index(n)] for n, w in blend.items())

    # ------------------------------------------------------------------ checkpoints
    def fingerprint(self) -> str:
        """The training configuration and identities as JSON: a checkpoint resumes only the run it came from."""
        import json

        cfg = {k: v for k, v in asdict(self.cfg).items() if k not in ("checkpoint_every", "log_every")}
        return json.dumps({"config": cfg, "identities": [p.data.name for p in self.ids]}, sort_keys=True, default=str)

    def state(self) -> dict:
        return {"step": self.step, "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "fingerprint": self.fingerprint(),
                "rng": self.rng.get_state(), "torch_rng": torch.get_rng_state(),
                "caches": [p.cache for p in self.ids], "history_len": len(self.history),
                "contact_caches": [None if p.contact_cache is None else torch.as_tensor(p.contact_cache)
                                   for p in self.ids]}  # fmt: skip

    def load_state(self, st: dict) -> None:
        self.step = int(st["step"])
        self.model.load_state_dict(st["model"])
        self.optimizer.load_state_dict(st["optimizer"])
        self.rng.set_state(st["rng"])
        torch.set_rng_state(st["torch_rng"])
        for p, c in zip(self.ids, st["caches"]):
            p.cache = c
        for p, c in zip(self.ids, st.get("contact_caches") or [None] * len(self.ids)):
            if c is not None:
                p.contact_cache = c.numpy().copy()

    def meta(self) -> dict:
        return {"variant": self.cfg.variant, "identities": [p.data.name for p in self.ids],
                "network": asdict(self.net_config), "config": asdict(replace(self.cfg)), "step": self.step}  # fmt: skip


def load_identity(name, hexmesh, embedding, capture, meta, weights, mapping, mapping_meta) -> IdentityData:
    """An identity's training inputs from its stage outputs (paths), checked for consistency."""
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
    return IdentityData(name=name, hexmesh=mesh, embedding=emb, faces=emb.faces["face"], jaw_frame=m["jaw_frame"],
                        frames_face=cap["face"], frames_jaw=cap["mandible"], weights=w,
                        mapping=load_mapping(mapping, mapping_meta),
                        lip_mask=None if lip is None else np.asarray(lip, bool))  # fmt: skip


def run_training(data: list[IdentityData], cfg: TrainConfig, device, out_model, out_meta, out_log, checkpoint,
                 resume: bool = True, progress: bool = False, init_model=None, init_meta=None) -> Trainer:  # fmt: skip
    """Train to ``cfg.steps`` with checkpoints; resume from ``checkpoint`` when it exists and ``resume``.

    ``init_model`` / ``init_meta``: start from a trained model of the same identities and network (fine-tuning,
    e.g. with contact) instead of a fresh initialization."""
    import json
    from pathlib import Path

    from tqdm.auto import tqdm

    from .io import atomic_path

    trainer = Trainer(data, cfg, device=device)
    if init_model is not None:
        from .io import InputError

        meta = json.loads(Path(init_meta).read_text())
        names = [d.name for d in data]
        if meta.get("identities") != names:
            raise InputError(init_meta, f"model trained on {meta.get('identities')}, given {names}")
        try:
            trainer.model.load_state_dict(torch.load(init_model, map_location=trainer.device, weights_only=True))
        except Exception as exc:
            raise InputError(init_model, f"cannot start this training ({exc})") from exc
        log.info("starting from %s (trained %s steps)", init_model, meta.get("step"))
    ckpt = Path(checkpoint)
    if resume and ckpt.is_file():
        st = torch.load(ckpt, map_location=trainer.device, weights_only=True)
        if st.get("fingerprint") != trainer.fingerprint():
            log.warning("%s was written by a run with other settings or identities; starting afresh", ckpt)
        else:
            trainer.load_state(st)
            log_path = Path(out_log).with_suffix(".partial.json")
            if log_path.is_file():
                trainer.history = json.loads(log_path.read_text())[: st["history_len"]]
            log.info("resumed from %s at step %d", ckpt, trainer.step)

    def save_checkpoint():
        with atomic_path(ckpt, suffix=".pt") as tmp:
            torch.save(trainer.state(), tmp)
        with atomic_path(Path(out_log).with_suffix(".partial.json")) as tmp:
            tmp.write_text(json.dumps(trainer.history))

    bar = tqdm(total=cfg.steps, initial=trainer.step, desc="train", unit="step", disable=not progress)
    while trainer.step < cfg.steps:
        rec = trainer.train_step()
        bar.update(1)
        if trainer.step % cfg.log_every == 0 or trainer.step == cfg.steps:
            log.info("step %d: position %.4f mm, normal %.4g, actuation %.4g, jaw %.4g, lipschitz %.4g, "
                     "PD its %.1f, %.2f s (network %.2f, sim forward %.2f, sim backward %.2f)", trainer.step,
                     rec["position"], rec["normal"], rec["actuation"], rec["jaw"], rec["lipschitz"],
                     rec["pd_iterations"], rec["seconds"], rec["seconds_network"], rec["seconds_sim_forward"],
                     rec["seconds_sim_backward"])  # fmt: skip
        if trainer.step % cfg.checkpoint_every == 0:
            save_checkpoint()
    bar.close()
    with atomic_path(out_model, suffix=".pt") as tmp:
        torch.save(trainer.model.state_dict(), tmp)
    with atomic_path(out_meta, suffix=".json") as tmp:
        tmp.write_text(json.dumps(trainer.meta(), indent=2))
    with atomic_path(out_log, suffix=".json") as tmp:
        tmp.write_text(json.dumps(trainer.history, indent=1))
    return trainer

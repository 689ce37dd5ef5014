"""Per-identity mapping from the identity's material space to the canonical space (section 4.2, Eq. 2).

``phi(x) = x + s * g((x - c) / s)``: ``c`` and ``s`` are the centre and half the largest extent of the identity's
neutral face bounding box [mm] (stored in the model as buffers), ``g`` a small MLP (smooth activations, last
layer zero-initialised so training starts from the identity map) plus, optionally, a linear skip term (zero
initialised) that carries the affine part of the map. The Jacobian is ``grad phi = I + dg/dx_n``.

Loss (Eq. 2 of the paper), with lengths in units of ``s``:

    L = 1/|T| sum_j ||phi(t_M,j) - t_C,j|| / s  +  lambda_e / N_e sum_i min_{R in SO(3)} ||grad phi(x_i) - R||_F

``T`` are all face, skull and mandible vertices (topological correspondence between the identity's neutral
meshes ``T_M`` and the template ``T_C``), ``x_i`` are ``N_e`` points drawn uniformly in the identity's soft tissue
(inside the face, outside the bones, by rejection sampling with generalized winding numbers; without bones:
inside the face and within a shell of configured depth under the skin), redrawn every ``resample_every`` steps.

The minimizing rotation is the polar factor of the Jacobian, ``R = polar(J)``, computed by
:func:`physface.polar.polar_rotation` on the *detached* Jacobian. That gives the exact gradient: by the envelope
theorem, ``d/dJ min_R ||J - R|| = d/dJ ||J - R||`` at the minimizer ``R*`` held fixed, so no differentiable SVD
(whose backward is unstable for repeated singular values, the rigid case J ~ R) is needed. The Jacobians are
carried forward through the MLP's layers with its values (three input directions per layer), so the training's
backward pass is a plain first-order one.

Conventions: millimetres; training in float32 on the given device; figures reported in mm.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from .config import build_config
from .io import InputError, check_surface, load_json

log = logging.getLogger("physface.mapping")

BONES = ("skull", "mandible")
_ACTIVATIONS = {"silu": nn.SiLU, "tanh": nn.Tanh, "softplus": nn.Softplus}


@dataclass(frozen=True)
class MappingConfig:
    """Settings of the mapping pre-training (the ``pretrain_mapping`` section of config.yaml)."""

    width: int = 64
    """Hidden units per layer of the MLP g."""
    depth: int = 3
    """Hidden layers of the MLP g."""
    activation: str = "silu"
    """Hidden activation (smooth, so the Jacobian is differentiable): silu, tanh or softplus."""
    linear_skip: bool = True
    """Add a linear term to g (carries the affine part of the map)."""
    steps: int = 2000
    """Adam steps."""
    lr: float = 3e-3
    """Initial learning rate (cosine decay to lr_final)."""
    lr_final: float = 1e-4
    """Learning rate at the last step."""
    elastic_weight: float = 0.05
    """lambda_e of Eq. 2: weight of the elastic term against the correspondence term (lengths in units of s)."""
    n_samples: int = 2048
    """N_e: interior samples per step."""
    resample_every: int = 100
    """Draw fresh interior samples every this many steps."""
    boneless_shell_depth_mm: float = 15.0
    """Without bones (ICT-FaceKit), interior samples lie inside the face and within this depth of its surface [mm]."""
    winding_threshold: float = 0.5
    """A point is inside a surface when its generalized winding number exceeds this value."""
    eval_samples: int = 20000
    """Fresh interior samples for the report (elastic residual, fold fraction)."""
    log_every: int = 200
    """Write a loss line to the log every this many steps."""

    def __post_init__(self):
        for name in ("width", "depth", "steps", "n_samples", "resample_every", "eval_samples", "log_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v}")
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(_ACTIVATIONS)}, got {self.activation!r}")
        if not isinstance(self.linear_skip, bool):
            raise ValueError(f"linear_skip must be true or false, got {self.linear_skip!r}")
        for name in ("lr", "lr_final", "boneless_shell_depth_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        if not (np.isfinite(self.elastic_weight) and self.elastic_weight >= 0):
            raise ValueError(f"elastic_weight must be >= 0, got {self.elastic_weight}")
        if not 0.0 < self.winding_threshold < 1.0:
            raise ValueError(f"winding_threshold must lie in (0, 1), got {self.winding_threshold}")

    @classmethod
    def from_dict(cls, values: dict | None) -> MappingConfig:
        """Build from a mapping of field names (a stage's JSON); unknown keys are refused with ValueError."""
        return build_config(cls, values, "pretrain_mapping")


class MappingMLP(nn.Module):
    """``phi(x) = x + s * (MLP(x_n) + W x_n)``, ``x_n = (x - c) / s``: (n,3) [mm] -> (n,3) [mm]."""

    def __init__(self, center, scale: float, width: int = 64, depth: int = 3, activation: str = "silu",
                 linear_skip: bool = True):  # fmt: skip
        super().__init__()
        self.register_buffer("center", torch.as_tensor(np.asarray(center, np.float32)).reshape(3))
        self.register_buffer("scale", torch.tensor(float(scale), dtype=torch.float32))
        act = _ACTIVATIONS[activation]
        layers, d_in = [], 3
        for _ in range(depth):
            layers += [nn.Linear(d_in, width), act()]
            d_in = width
        last = nn.Linear(d_in, 3)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.mlp = nn.Sequential(*layers, last)
        self.skip = nn.Linear(3, 3, bias=False) if linear_skip else None
        if self.skip is not None:
            nn.init.zeros_(self.skip.weight)
        self.architecture = {"width": width, "depth": depth, "activation": activation, "linear_skip": linear_skip}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xn = (x - self.center) / self.scale
        g = self.mlp(xn)
        if self.skip is not None:
            g = g + self.skip(xn)
        return x + self.scale * g

    def jacobian(self, x: torch.Tensor) -> torch.Tensor:
        """``d phi / dx`` (n,3,3) at ``x`` (n,3), carried forward through the layers with the values: ``T_l =
        sigma'(z_l) * (T_{l-1} W_l^T)`` for the three input directions at once (one (3n, w) product per layer),
        differentiable with respect to the parameters by plain reverse mode. ``J = I + dg/dx_n`` (the scale
        cancels). Equal to :func:`mapping_jacobian`'s three reverse passes to rounding, at about 0.7x their cost
        in training (no double backward)."""
        h = (x - self.center) / self.scale
        layers = list(self.mlp)
        # (3, n, w): d h / d x_n along each input axis, from d x_n / d x_n = I
        T = torch.eye(3, dtype=h.dtype, device=h.device)[:, None, :].expand(3, len(x), 3)
        for lin, act in zip(layers[:-1:2], layers[1::2]):
            h, slope = _activation_slope(act, lin(h))
            T = slope * (T @ lin.weight.T)
        Jg = T @ layers[-1].weight.T
        if self.skip is not None:
            Jg = Jg + self.skip.weight.T[:, None, :]
        return torch.eye(3, dtype=Jg.dtype, device=Jg.device) + Jg.permute(1, 2, 0)


def _activation_slope(act: nn.Module, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(act(z), act'(z)) for the activations of :data:`_ACTIVATIONS`."""
    if isinstance(act, nn.SiLU):
        s = torch.sigmoid(z)
        return z * s, s * (1 + z * (1 - s))
    if isinstance(act, nn.Tanh):
        t = torch.tanh(z)
        return t, 1 - t * t
    if isinstance(act, nn.Softplus):
        return act(z), torch.sigmoid(act.beta * z)
    raise TypeError(f"no slope for activation {type(act).__name__}")


def mapping_jacobian(phi: nn.Module, x: torch.Tensor, create_graph: bool = False) -> torch.Tensor:
    """Jacobian ``J[i, a, b] = d phi_a / d x_b`` at the points ``x`` (n,3) [mm] -> (n,3,3) (dimensionless).

    A :class:`MappingMLP` carries it forward with the values (:meth:`MappingMLP.jacobian`); any other point-wise
    map gets :func:`reverse_jacobian`'s three reverse passes. With ``create_graph`` the result is differentiable
    with respect to phi's parameters.
    """
    if isinstance(phi, MappingMLP):
        if create_graph:
            return phi.jacobian(x)
        with torch.no_grad():
            return phi.jacobian(x)
    return reverse_jacobian(phi, x, create_graph)


def reverse_jacobian(phi: nn.Module, x: torch.Tensor, create_graph: bool = False) -> torch.Tensor:
    """:func:`mapping_jacobian` by three reverse-mode passes (phi acts on each point independently, so the
    gradient of a column sum is the per-point row); with ``create_graph`` training backpropagates through them
    (a double backward)."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        y = phi(x)
        rows = [
            torch.autograd.grad(y[:, a].sum(), x, create_graph=create_graph, retain_graph=a < 2 or create_graph)[0]
            for a in range(3)
        ]
    return torch.stack(rows, dim=1)


def elastic_residual(J: torch.Tensor) -> torch.Tensor:
    """``min_R ||J - R||_F`` per point for (n,3,3) J: R = polar rotation of the detached J (exact gradient)."""
    from .polar import polar_rotation

    tol = 1e-6 if J.dtype == torch.float32 else 1e-12
    R, _ = polar_rotation(J.detach().permute(1, 2, 0).contiguous(), tol=tol)
    R = R.permute(2, 0, 1)
    return torch.sqrt(((J - R) ** 2).sum(dim=(1, 2)) + 1e-20)


# ----------------------------------------------------------------------------------------------------
# interior samples


class TissueSampler:
    """Uniform random points in the soft tissue of an identity by rejection in the face's bounding box.

    Tissue: winding number of the face above ``threshold`` and of every bone below it; without bones, also
    within ``shell_depth_mm`` of the face surface.
    """

    def __init__(self, face, bones: dict, threshold: float, shell_depth_mm: float | None, rng: np.random.Generator):
        from .voxelize import _orientation

        self.face = face
        self.bones = bones
        self.sign = {"face": _orientation(*face), **{n: _orientation(*b) for n, b in bones.items()}}
        self.thr = threshold
        self.shell = shell_depth_mm if not bones else None
        self.rng = rng
        self.lo, self.hi = face[0].min(axis=0), face[0].max(axis=0)
        self.acceptance = None

    def inside(self, Q: np.ndarray) -> np.ndarray:
        from .voxelize import _unsigned_distance, _winding

        ok = _winding(*self.face, self.sign["face"], Q) > self.thr
        for n, b in self.bones.items():
            idx = np.flatnonzero(ok)
            ok[idx] = ~(_winding(*b, self.sign[n], Q[idx]) > self.thr)
        if self.shell is not None:
            idx = np.flatnonzero(ok)
            ok[idx] = _unsigned_distance(*self.face, Q[idx]) < self.shell
        return ok

    def sample(self, n: int, max_rounds: int = 200) -> np.ndarray:
        """(n,3) float64 points [mm]; raises InputError if the tissue is (nearly) empty."""
        out, got, tried = [], 0, 0
        batch = max(4 * n, 4096)
        for _ in range(max_rounds):
            Q = self.rng.uniform(self.lo, self.hi, size=(batch, 3))
            keep = Q[self.inside(Q)]
            out.append(keep)
            got += len(keep)
            tried += batch
            if got >= n:
                break
        if got < n:
            raise InputError(None, f"found only {got} soft-tissue points in {tried} tries: is the face closed, "
                                   "and are the bones inside it?")  # fmt: skip
        self.acceptance = got / tried
        return np.concatenate(out)[:n]


# ----------------------------------------------------------------------------------------------------
# the stage


def check_mapping_inputs(surfaces: dict, template: dict, paths: dict) -> None:
    """Raise :class:`InputError` unless each surface (V,F) matches its template vertices (V,3), all finite.

    ``surfaces`` maps 'face' and optionally 'skull', 'mandible' to (V,F); ``template`` maps the same names to
    (V,3) canonical vertices; ``paths`` names the files ('face', ..., 'template').
    """
    if "face" not in surfaces:
        raise InputError(None, "a face surface is required")
    for name, (V, F) in surfaces.items():
        check_surface(paths.get(name, name), V, F)
        if name not in template:
            raise InputError(paths.get("template", "template"), f"has no {name}_vertices for the given {name}")
        T = template[name]
        if T.ndim != 2 or T.shape[1] != 3:
            raise InputError(paths.get("template", "template"), f"{name}_vertices has shape {T.shape}, expected (V,3)")
        if len(T) != len(V):
            raise InputError(
                paths.get("template", "template"),
                f"{name}_vertices has {len(T)} vertices but {paths.get(name, name)} has {len(V)} "
                "(the template must share the identity's topology)",
            )
        if not np.isfinite(T).all():
            bad = int((~np.isfinite(T)).any(axis=1).sum())
            raise InputError(paths.get("template", "template"), f"{bad} {name}_vertices are NaN or infinite")


def _cosine_lr(step: int, steps: int, lr: float, lr_final: float) -> float:
    return lr_final + 0.5 * (lr - lr_final) * (1.0 + math.cos(math.pi * step / max(steps - 1, 1)))


@torch.no_grad()
def _positions(phi, X: np.ndarray, device) -> np.ndarray:
    return phi(torch.as_tensor(X, dtype=torch.float32, device=device)).double().cpu().numpy()


def evaluate_mapping(phi: nn.Module, surfaces: dict, template: dict, points: np.ndarray, device="cpu",
                     chunk: int = 8192) -> dict:  # fmt: skip
    """Report figures of a mapping: correspondence errors per surface kind [mm], elastic residual, folds.

    ``points`` (n,3) are fresh interior samples [mm]. Returns a dict with ``face_error_mm`` / ``bone_error_mm``
    (``mean``, ``max``; bone None without bones), ``elastic_residual_mean`` / ``_max`` (min_R ||J - R||_F),
    ``fold_fraction`` (det J <= 0), ``det_min``, ``det_max``.
    """
    err = {n: np.linalg.norm(_positions(phi, surfaces[n][0], device) - template[n], axis=1) for n in surfaces}
    bone = np.concatenate([err[b] for b in BONES if b in err]) if any(b in err for b in BONES) else None
    res, dets = [], []
    for a in range(0, len(points), chunk):
        J = mapping_jacobian(phi, torch.as_tensor(points[a : a + chunk], dtype=torch.float32, device=device))
        res.append(elastic_residual(J).double().cpu().numpy())
        dets.append(torch.linalg.det(J.double()).cpu().numpy())
    res, dets = np.concatenate(res), np.concatenate(dets)
    return {
        "face_error_mm": {"mean": float(err["face"].mean()), "max": float(err["face"].max())},
        "bone_error_mm": None if bone is None else {"mean": float(bone.mean()), "max": float(bone.max())},
        "per_surface_error_mm": {n: {"mean": float(e.mean()), "max": float(e.max())} for n, e in err.items()},
        "elastic_residual_mean": float(res.mean()),
        "elastic_residual_max": float(res.max()),
        "fold_fraction": float(np.mean(dets <= 0)),
        "det_min": float(dets.min()),
        "det_max": float(dets.max()),
        "n_eval_samples": int(len(points)),
    }


def fit_mapping(
    surfaces: dict,
    template: dict,
    config: MappingConfig,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = False,
    paths: dict | None = None,
) -> tuple[MappingMLP, dict, dict]:
    """Pre-train the mapping phi of one identity (Eq. 2) and measure it.

    Parameters
    ----------
    surfaces : 'face' (required), 'skull', 'mandible' (optional) -> (V (n,3) float64 [mm], F (m,3) int64): the
        identity's neutral meshes, the material space
    template : the same names -> (n,3) canonical vertices [mm] in the same topology
    config : MappingConfig
    seed : seeds the initialisation and the interior samples (deterministic on the CPU)
    device : torch device
    progress : show a progress bar
    paths : names -> file, for error messages

    Returns
    -------
    phi : the trained MappingMLP (eval mode, on ``device``)
    meta : JSON-able dict (architecture, normalization, config, surfaces) for the sidecar
    report : JSON-able dict: :func:`evaluate_mapping` figures before and after, seconds, steps, final losses
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    paths = dict(paths or {})
    surfaces = {n: (np.asarray(V, np.float64), np.asarray(F, np.int64)) for n, (V, F) in surfaces.items()}
    template = {n: np.asarray(template[n], np.float64) for n in surfaces if n in template}
    check_mapping_inputs(surfaces, template, paths)
    names = [n for n in ("face", *BONES) if n in surfaces]
    bones = {b: surfaces[b] for b in BONES if b in surfaces}

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    Vf = surfaces["face"][0]
    lo, hi = Vf.min(axis=0), Vf.max(axis=0)
    center, scale = (lo + hi) / 2.0, float((hi - lo).max() / 2.0)
    phi = MappingMLP(center, scale, config.width, config.depth, config.activation, config.linear_skip).to(device)

    sampler = TissueSampler(surfaces["face"], bones, config.winding_threshold, config.boneless_shell_depth_mm, rng)
    try:
        eval_points = sampler.sample(config.eval_samples)
    except InputError as exc:
        raise InputError(paths.get("face", "face"), exc.problem) from exc
    before = evaluate_mapping(phi, surfaces, template, eval_points[: min(2000, len(eval_points))], device)

    f32 = {"dtype": torch.float32, "device": device}
    TM = torch.as_tensor(np.concatenate([surfaces[n][0] for n in names]), **f32)
    TC = torch.as_tensor(np.concatenate([template[n] for n in names]), **f32)
    opt = torch.optim.Adam(phi.parameters(), lr=config.lr)
    bar = tqdm(range(config.steps), desc="pretrain-mapping", disable=not progress, leave=False)
    t_sample = 0.0
    for step in bar:
        if step % config.resample_every == 0:
            ts = time.perf_counter()
            X = torch.as_tensor(sampler.sample(config.n_samples), **f32)
            t_sample += time.perf_counter() - ts
        for g in opt.param_groups:
            g["lr"] = _cosine_lr(step, config.steps, config.lr, config.lr_final)
        opt.zero_grad(set_to_none=True)
        corr = torch.linalg.norm(phi(TM) - TC, dim=1).mean() / phi.scale
        if config.elastic_weight > 0:
            elastic = elastic_residual(mapping_jacobian(phi, X, create_graph=True)).mean()
        else:
            elastic = torch.zeros((), **f32)
        loss = corr + config.elastic_weight * elastic
        loss.backward()
        opt.step()
        if step % config.log_every == 0 or step == config.steps - 1:
            msg = (f"step {step:5d}  loss {loss.item():.4e}  correspondence {corr.item() * scale:.4f} mm  "
                   f"elastic {elastic.item():.4e}")  # fmt: skip
            log.info(msg)
            bar.set_postfix_str(f"corr {corr.item() * scale:.3f} mm, elastic {elastic.item():.3g}")
    bar.close()
    phi.eval()
    t_train = time.perf_counter() - t0
    after = evaluate_mapping(phi, surfaces, template, eval_points, device)
    report = {
        **after,
        "before_training": before,
        "steps": config.steps,
        "seconds": t_train,
        "seconds_sampling": t_sample,
        "sample_acceptance": sampler.acceptance,
        "final_loss": float(loss.item()),
        "final_correspondence_loss_mm": float(corr.item() * scale),
        "final_elastic_loss": float(elastic.item()),
        "n_correspondences": {n: int(len(surfaces[n][0])) for n in names},
        "bones": sorted(bones),
        "device": str(device),
        "seed": int(seed),
    }
    meta = {
        "schema_version": 1,
        "model": "MappingMLP",
        "architecture": phi.architecture,
        "normalization": {"center_mm": [float(c) for c in center], "scale_mm": scale},
        "config": asdict(config),
        "surfaces": {n: int(len(surfaces[n][0])) for n in names},
        "seed": int(seed),
        "dtype": "float32",
    }
    log.info("mapping: face error %.4f mm mean / %.4f max, elastic %.4g, folds %.3g, %.1f s",
             after["face_error_mm"]["mean"], after["face_error_mm"]["max"], after["elastic_residual_mean"],
             after["fold_fraction"], t_train)  # fmt: skip
    return phi, meta, report


def save_mapping(phi: MappingMLP, meta: dict, model_path, meta_path) -> None:
    """Write ``phi``'s state_dict (``.pt``) and the JSON sidecar, each atomically."""
    from .io import atomic_path

    with atomic_path(model_path, suffix=".pt") as tmp:
        torch.save({k: v.detach().cpu() for k, v in phi.state_dict().items()}, tmp)
    with atomic_path(meta_path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(meta, indent=2) + "\n")


def load_mapping(model_path, meta_path, device="cpu") -> MappingMLP:
    """The trained mapping phi from ``mapping.pt`` (state_dict, loaded with weights_only=True) + ``mapping.json``.

    Returns a :class:`MappingMLP` in eval mode on ``device``, float32: (n,3) [mm] material -> canonical.
    """
    from pathlib import Path

    meta_path, model_path = Path(meta_path), Path(model_path)
    if not model_path.is_file():
        raise InputError(model_path, "file not found")
    meta = load_json(meta_path, ("architecture", "normalization"), what="mapping sidecar")
    arch, norm = meta["architecture"], meta["normalization"]
    phi = MappingMLP(norm["center_mm"], norm["scale_mm"], **arch)
    try:
        state = torch.load(model_path, map_location="cpu", weights_only=True)
        phi.load_state_dict(state)
    except Exception as exc:
        raise InputError(model_path, f"cannot be loaded as the mapping described in {meta_path} ({exc})") from exc
    return phi.to(device).eval()

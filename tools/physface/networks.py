"""The learned generator of physical constraints (paper section 4.3, Fig. 2 centre; method.md section 4).

- expression MLP ``MLP_e(b)`` and style MLP ``MLP_s(s_id)``, concatenated to the activation code ``z``;
- modulation code ``m = tanh(MLP_m(z))`` (no tanh in the Yang-2022 variant), split into one shift per hidden
  layer of the actuation network;
- implicit actuation network ``N_A(X; m)``: a SIREN first layer ``sin(omega_0 (W X + b) + m_0)`` (SIREN
  initialization), GeLU layers ``gelu(W h + b + m_l)`` after it (SIREN in every layer for Yang 2022), and 6
  outputs giving the symmetric actuation ``A = I + sym(a)``, order (xx, yy, zz, yz, xz, xy);
- jaw network ``N_B(z)``: a rigid transform in the canonical jaw frame (axis-angle rotation + translation);
- Lipschitz weight normalization (Liu et al. 2022, Eq. 6 of the paper) as a switch: per layer a trainable
  ``c_i`` (initialized to the max abs row sum of the layer's weights at their standard initialization, before
  the output layers are scaled down to start near A = I and the rest jaw), weights rescaled row-wise by
  ``min(1, softplus(c_i) / rowsum|W_i|)``; the loss term is ``prod_i softplus(c_i)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F_

from .config import build_config
from .layer import sym_from6


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes and switches of the constraint generator (config key ``train_actuation.network``)."""

    n_expressions: int = 20
    """K, the blendweight dimension."""
    style_dim: int = 16
    """Size of each identity's learned style code."""
    code_width: int = 64
    """Width of the expression and style MLPs (each half of the activation code z)."""
    width: int = 64
    """Hidden width of the actuation network N_A."""
    depth: int = 4
    """Hidden layers of N_A (the first one SIREN)."""
    omega0: float = 30.0
    """SIREN frequency of the first layer (of every layer for the yang2022 variant)."""
    lipschitz: bool = True
    """Lipschitz weight normalization on every linear layer of the generator."""
    siren_everywhere: bool = False
    """Yang 2022: SIREN in every hidden layer and no tanh on the modulation code."""
    input_scale_mm: float = 100.0
    """Canonical coordinates are divided by this before N_A (so omega0 refers to a ~unit domain)."""
    grid_resolution: int = 0
    """A learned feature grid of this many cells per axis over the canonical box of the training identities,
    sampled trilinearly at every query and added to the first hidden layer of N_A (fine spatial detail that the
    MLP alone does not resolve); 0: no grid (the paper's network)."""
    grid_features: int = 8
    """Features per grid cell."""
    basis_mixing: bool = False
    """With an actuation basis (train_actuation.expression_basis): an MLP of the activation code z gives the
    basis' mixing weights ``c = b + MLP_c(z)`` in place of the blendweights b (each expression's nonlinear,
    style-dependent response and the expressions' interplay, in the span of the basis); N_A adds what lies
    outside it. Without a basis it is unused."""
    basis_components: int = 0
    """With basis_mixing: J more rows of the actuation basis, the J principal components of what the identity's
    static expressions miss in its training frames' inverted actuations (train_actuation.fit_steps > 0), weighed by
    J more outputs of MLP_c that start at 0 (``c = [b, 0] + MLP_c(z)``): the actuations the identity's own
    performances show, in a basis of its own. 0: the static expressions' basis alone."""
    expression_heads: bool = False
    """N_A outputs K + 1 actuation fields (6 numbers each) mixed by the blendweights, ``a = a_0 + sum_k b_k a_k``,
    all from the one modulated network (style and expression still reach every field through m): the field is
    linear in b where the data say so, as a blendshape rig is; False: one field (the paper's network)."""

    @classmethod
    def from_dict(cls, d: dict | None) -> NetworkConfig:
        return build_config(cls, d, "network")


class LipschitzLinear(nn.Module):
    """A linear layer with optional Lipschitz weight normalization (Liu et al. 2022)."""

    def __init__(self, n_in: int, n_out: int, lipschitz: bool):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_out, n_in))
        self.bias = nn.Parameter(torch.zeros(n_out))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        bound = 1.0 / math.sqrt(n_in)
        nn.init.uniform_(self.bias, -bound, bound)
        self.lipschitz = lipschitz
        if lipschitz:
            self.c = nn.Parameter(torch.zeros(()))
            self.reset_bound()

    @torch.no_grad()
    def reset_bound(self) -> None:
        """c = softplus^-1(max abs row sum of W), so the normalization starts as the identity."""
        if self.lipschitz:
            s = self.weight.abs().sum(1).max().clamp_min(1e-6)
            self.c.copy_(s + torch.log(-torch.expm1(-s)))

    def bound(self) -> torch.Tensor:
        return F_.softplus(self.c) if self.lipschitz else torch.ones((), device=self.weight.device)

    def normalized_weight(self) -> torch.Tensor:
        if not self.lipschitz:
            return self.weight
        rowsum = self.weight.abs().sum(1, keepdim=True).clamp_min(1e-12)
        return self.weight * torch.clamp(self.bound() / rowsum, max=1.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F_.linear(x, self.normalized_weight(), self.bias)


def _mlp(sizes, lipschitz, final_act=False):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(LipschitzLinear(a, b, lipschitz))
        if i < len(sizes) - 2 or final_act:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


class ActuationNetwork(nn.Module):
    """N_A(X; m): canonical points X (..., 3) [mm] and shifts m (..., depth*width) -> a (..., 6)."""

    def __init__(self, cfg: NetworkConfig, in_dim: int = 3):
        super().__init__()
        self.cfg = cfg
        w, d = cfg.width, cfg.depth
        self.layers = nn.ModuleList([LipschitzLinear(in_dim if i == 0 else w, w, cfg.lipschitz) for i in range(d)])
        self.n_fields = 1 + (cfg.n_expressions if cfg.expression_heads else 0)
        self.out = LipschitzLinear(w, 6 * self.n_fields, cfg.lipschitz)
        if cfg.grid_resolution:
            r, c = cfg.grid_resolution, cfg.grid_features
            self.grid = nn.Parameter(torch.zeros(1, c, r, r, r))
            self.grid_in = LipschitzLinear(c, w, cfg.lipschitz)
            # the grid's box (canonical mm): set from the training identities' query points (set_grid_box)
            self.register_buffer("grid_center", torch.zeros(3))
            self.register_buffer("grid_half", torch.ones(()))
        with torch.no_grad():  # SIREN initialization (Sitzmann et al. 2020)
            for i, layer in enumerate(self.layers):
                if i == 0:
                    layer.weight.uniform_(-1.0 / in_dim, 1.0 / in_dim)
                elif cfg.siren_everywhere:
                    bound = math.sqrt(6.0 / w) / cfg.omega0
                    layer.weight.uniform_(-bound, bound)
                layer.reset_bound()
            self.out.reset_bound()  # the bound of a standard initialization, not of the scaled-down one below
            self.out.weight.mul_(1e-2)  # start close to A = I
            self.out.bias.zero_()

    @torch.no_grad()
    def set_grid_box(self, X: torch.Tensor, margin: float = 0.05) -> None:
        """Fit the feature grid's cube to canonical points X (n,3) [mm], with a relative margin."""
        lo, hi = X.amin(0), X.amax(0)
        self.grid_center.copy_(0.5 * (lo + hi))
        self.grid_half.copy_(0.5 * (hi - lo).max() * (1.0 + margin))

    def grid_features(self, X: torch.Tensor) -> torch.Tensor:
        """Trilinear samples (..., grid_features) of the feature grid at canonical points X (..., 3) [mm]."""
        u = ((X - self.grid_center) / self.grid_half).reshape(1, 1, 1, -1, 3).to(self.grid.dtype)
        g = F_.grid_sample(self.grid, u, mode="bilinear", padding_mode="border", align_corners=True)
        return g.reshape(self.cfg.grid_features, -1).T.reshape(*X.shape[:-1], self.cfg.grid_features)

    def forward(self, X: torch.Tensor, m: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
        """a (..., 6) at points X (..., 3) [mm] for shifts m (..., depth*width); with expression heads the
        blendweights b (..., K) (broadcast like m) mix the K + 1 fields."""
        out = self._trunk(X, m)
        if self.n_fields == 1:
            return out
        if b is None:
            raise ValueError("expression_heads: N_A needs the blendweights b")
        out = out.reshape(*out.shape[:-1], self.n_fields, 6)
        return out[..., 0, :] + (b.to(out.dtype).unsqueeze(-1) * out[..., 1:, :]).sum(-2)

    def _trunk(self, X: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        h = X / cfg.input_scale_mm
        shifts = m.reshape(*m.shape[:-1], cfg.depth, cfg.width)
        for i, layer in enumerate(self.layers):
            pre = layer(h) + shifts[..., i, :]
            h = torch.sin(cfg.omega0 * pre) if (i == 0 or cfg.siren_everywhere) else F_.gelu(pre)
            if i == 0 and cfg.grid_resolution:
                h = h + self.grid_in(self.grid_features(X))
        return self.out(h)


def axis_angle_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (...,3) -> (...,3,3), differentiable at 0."""
    theta2 = (w * w).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-24)
    K = torch.zeros(*w.shape[:-1], 3, 3, dtype=w.dtype, device=w.device)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K = K - K.transpose(-1, -2)
    small = theta2 < 1e-8
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)[..., None]
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta2 + 1e-24))[..., None]
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def rigid_from6(v: torch.Tensor) -> torch.Tensor:
    """(...,4,4) rigid transforms from N_B's 6 numbers (...,6): axis-angle rotation, translation."""
    T = torch.zeros(*v.shape[:-1], 4, 4, dtype=v.dtype, device=v.device)
    T[..., :3, :3] = axis_angle_to_matrix(v[..., :3])
    T[..., :3, 3] = v[..., 3:]
    T[..., 3, 3] = 1.0
    return T


class ConstraintGenerator(nn.Module):
    """Blendweights b (T,K) + identity index -> modulation m, actuation field and jaw transform."""

    def __init__(self, cfg: NetworkConfig, n_identities: int):
        super().__init__()
        self.cfg = cfg
        c, lip = cfg.code_width, cfg.lipschitz
        self.style_codes = nn.Parameter(0.01 * torch.randn(n_identities, cfg.style_dim))
        self.expression = _mlp([cfg.n_expressions, c, c], lip)
        self.style = _mlp([cfg.style_dim, c, c], lip)
        self.modulation = _mlp([2 * c, 2 * c, cfg.depth * cfg.width], lip)
        self.actuation = ActuationNetwork(cfg)
        self.jaw = _mlp([2 * c, c, 6], lip)
        n_mix = cfg.n_expressions + cfg.basis_components
        self.mixing = _mlp([2 * c, 2 * c, n_mix], lip) if cfg.basis_mixing else None
        with torch.no_grad():
            if self.mixing is not None:  # start at c = b
                self.mixing[-1].weight.mul_(1e-2)
                self.mixing[-1].bias.zero_()
            self.jaw[-1].weight.mul_(1e-2)  # start close to the rest jaw (bound kept from the standard init)
            self.jaw[-1].bias.zero_()

    def code(self, b: torch.Tensor, style: torch.Tensor) -> torch.Tensor:
        """Activation code z (T, 2*code_width) from blendweights (T,K) and style codes (T,style_dim)."""
        return torch.cat([self.expression(b), self.style(style)], dim=-1)

    def mixing_weights(self, z: torch.Tensor, b: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """The actuation basis' mixing weights (T,K+J): ``prior + MLP_c(z)`` with basis_mixing (J =
        basis_components), else the prior; the prior is a closed-form map's weights (T,K+J) (kernel_mixing) or by
        default ``[b, 0]``."""
        if prior is None:
            prior = F_.pad(b, (0, self.cfg.basis_components)) if self.cfg.basis_components else b
        return prior if self.mixing is None else prior + self.mixing(z)

    def modulation_code(self, z: torch.Tensor) -> torch.Tensor:
        m = self.modulation(z)
        return m if self.cfg.siren_everywhere else torch.tanh(m)

    def actuation_field(self, X: torch.Tensor, m: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
        """Symmetric A (T,n,3,3) at canonical points X (n,3) or (T,n,3) for modulation codes m (T,M) (and the
        blendweights b (T,K) with expression heads)."""
        return torch.eye(3, device=m.device) + sym_from6(self.field(X, m, b))

    def field(self, X: torch.Tensor, m: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
        """N_A's raw output (T,n,6) at canonical points X (n,3) or (T,n,3) for codes m (T,M), blendweights b (T,K)."""
        if X.dim() == 2:
            X = X.expand(m.shape[0], -1, -1)
        # m and b broadcast over the points (not expanded: the gradient of an expanded code would be a (T,n,...)
        # tensor filled and summed per layer)
        return self.actuation(X, m[:, None, :], None if b is None else b[:, None])

    def jaw_transform(self, z: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
        """(T,4,4) rigid transform in the canonical jaw frame; ``offset`` (T,6) is added to N_B's output (axis-angle
        rotation, translation) first (a linear jaw rig the network corrects)."""
        out = self.jaw(z)
        if offset is not None:
            out = out + offset.to(out)
        return rigid_from6(out)

    def lipschitz_loss(self) -> torch.Tensor:
        """Eq. 6 per sub-network, summed: sum over {expression, style, modulation, actuation, jaw} of
        prod_i softplus(c_i) over its normalized layers (each product bounds that network's Lipschitz
        constant). 0 when the switch is off."""
        total = torch.zeros((), device=self.style_codes.device)
        for net in (self.expression, self.style, self.modulation, self.actuation, self.jaw, self.mixing):
            if net is None:
                continue
            bounds = [m.bound() for m in net.modules() if isinstance(m, LipschitzLinear) and m.lipschitz]
            if bounds:
                total = total + torch.stack(bounds).prod()
        return total


def jaw_to_identity(T_local: torch.Tensor, jaw_frame: torch.Tensor) -> torch.Tensor:
    """A jaw transform expressed in a jaw frame (4x4, frame -> world) as a world transform: F T F^-1."""
    return jaw_frame @ T_local @ torch.linalg.inv(jaw_frame)

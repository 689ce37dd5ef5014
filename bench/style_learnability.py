"""How many training frames a learned mixing needs: the synthetic styles in their own channel space, no physics.

    python bench/style_learnability.py [id1 id3 ...]
    python bench/style_learnability.py --kernel [id1 id3 ...]
    python bench/style_learnability.py --anova [id1 id3 ...]

Per identity: the generator's style map b -> channels (16 muscle activations, jaw angle / 0.3, protrusion / 3)
is exact; the K static expressions' channels are the basis (their span holds every frame). An MLP learns the
residual of ``c = b`` from n training frames sampled at a frame rate, and is scored on 1000 frames of new
sequences (the test curves): squared channel error per frame relative to ``c = b``. The synthetic settings are
config.yaml's synth section, with n_train_frames and fps varied.

``--kernel``: the RBF kernel ridge map of the blendweights to the channels instead (the map the model's
kernel_mixing fits; its width and ridge weight chosen on the last training sequence, then refitted on all),
scored the same way, for the frame counts and rates of ``KERNEL_RUNS``: at a fixed number of frames, how much a
lower frame rate (the same expression statistics per frame, less correlation between neighbours) buys.

``--anova``: at config.yaml's frame rate, 600 and 1200 training frames, the RBF kernel ridge of the residual of
``c = b`` against additive (ANOVA) kernels of orders 2 and 3: ``1 + e_1 / K + w_2 e_2 / C(K,2) [+ w_3 e_3 /
C(K,3)]``, ``e_n`` the elementary symmetric polynomials of the per-weight RBFs ``exp(-g (b_i - b'_i)^2)`` (sums
over every set of n weights, of the products of their RBFs). The generator's style is a sum of per-expression
power laws and pairwise products under a saturation; does a kernel of that shape learn it from fewer frames?
Widths, orders' weights and ridge weights chosen on the last training sequence, then refitted on all.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch
import yaml
from physface.synth.generate import SynthConfig, sample_curves, sample_style
from style_floor import fit_kernel

ROOT = Path(__file__).resolve().parents[1]
RUNS = [(250, 30.0), (250, 10.0), (250, 5.0), (500, 5.0), (1000, 5.0), (1000, 30.0), (4000, 30.0)]
KERNEL_RUNS = [(600, 5.0), (600, 2.5), (600, 1.25), (1200, 5.0), (1200, 2.5)]


def channels(style, b: np.ndarray) -> np.ndarray:
    a, ang, pro = style(b)
    return np.concatenate([a, ang[:, None] / 0.3, pro[:, None] / 3.0], 1)


def fit_mlp(X: np.ndarray, Y: np.ndarray, steps: int = 3000, width: int = 64, seed: int = 0):
    torch.manual_seed(seed)
    Xt, Yt = torch.tensor(X, dtype=torch.float32), torch.tensor(Y, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], width), torch.nn.SiLU(), torch.nn.Linear(width, width),
                              torch.nn.SiLU(), torch.nn.Linear(width, Y.shape[1]))  # fmt: skip
    opt = torch.optim.AdamW(net.parameters(), 3e-3, weight_decay=1e-4)
    for _ in range(steps):
        idx = torch.randint(len(Xt), (min(256, len(Xt)),))
        loss = ((net(Xt[idx]) - Yt[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return lambda Z: net(torch.tensor(Z, dtype=torch.float32)).detach().numpy()


def scored_style(base: SynthConfig, name: str):
    """An identity's style, its static expressions' channels C (K,C), 1000 test frames' blendweights and channels,
    and the rig's (``c = b``) squared channel error per frame on them."""
    style = sample_style(base, name)
    C = channels(style, np.eye(base.n_expressions))
    bv, _ = sample_curves(dataclasses.replace(base, n_test_frames=1000), name, "test")
    av = channels(style, bv)
    return style, C, bv, av, ((bv @ C - av) ** 2).sum(1).mean()


def rbf(X: np.ndarray, Y: np.ndarray, g: float) -> np.ndarray:
    return np.exp(-g / 20 * ((X[:, None] - Y[None]) ** 2).sum(-1))


def anova(X: np.ndarray, Y: np.ndarray, g: float, w2: float, w3: float = 0.0) -> np.ndarray:
    """The additive kernel of orders 1-3 (Newton's identities on the per-weight RBFs' power sums)."""
    K = X.shape[1]
    k = np.exp(-g * (X[:, None] - Y[None]) ** 2)
    p1, p2, p3 = k.sum(-1), (k**2).sum(-1), (k**3).sum(-1)
    e2, e3 = (p1**2 - p2) / 2, (p1**3 - 3 * p1 * p2 + 2 * p3) / 6
    return 1 + p1 / K + w2 * e2 / (K * (K - 1) / 2) + w3 * e3 / (K * (K - 1) * (K - 2) / 6)


def fit_ridge(kernel, params, b: np.ndarray, r: np.ndarray, hold: np.ndarray, ridges=(1e-4, 1e-3, 1e-2, 1e-1)):
    """Kernel ridge of r on b, its kernel parameters and ridge weight chosen on the frames ``hold``."""
    best = None
    for p in params:
        Kf, Kh = kernel(b[~hold], b[~hold], *p), kernel(b[hold], b[~hold], *p)
        for lam in ridges:
            e = ((Kh @ np.linalg.solve(Kf + lam * np.eye(len(Kf)), r[~hold]) - r[hold]) ** 2).sum(1).mean()
            best = min(best or (np.inf,), (e, p, lam))
    _, p, lam = best
    alpha = np.linalg.solve(kernel(b, b, *p) + lam * np.eye(len(b)), r)
    return lambda Z: kernel(Z, b, *p) @ alpha


def anova_runs(base: SynthConfig, names: list[str]) -> None:
    kernels = [("RBF", rbf, [(g,) for g in (0.25, 0.5, 1, 2, 4, 8)]),
               ("order 2", anova, [(g, w2) for g in (0.5, 1, 2, 4, 8) for w2 in (0.3, 1, 3, 10)]),
               ("order 3", anova, [(g, w2, w3) for g in (1, 2, 4, 8) for w2 in (1, 3, 10) for w3 in (0.3, 1, 3)])]
    for name in names:
        style, C, bv, av, e_lin = scored_style(base, name)
        for n in (600, 1200):
            bt, seq = sample_curves(dataclasses.replace(base, n_train_frames=n), name, "train")
            r = channels(style, bt) - bt @ C
            out = []
            for label, kernel, params in kernels:
                f = fit_ridge(kernel, params, bt, r, seq == seq[-1])
                out.append(f"{label} {((bv @ C + f(bv) - av) ** 2).sum(1).mean():.4f}")
            print(f"{name}, {n} frames at {base.fps:g} fps: c = b {e_lin:.4f}, " + ", ".join(out), flush=True)


def main(names: list[str]) -> None:
    torch.set_num_threads(1)
    kernel = bool(names) and names[0] == "--kernel"
    additive = bool(names) and names[0] == "--anova"
    names = (names[1:] if kernel or additive else names) or ["id1", "id3"]
    base = SynthConfig.from_dict(yaml.safe_load((ROOT / "config.yaml").read_text())["synth"])
    if additive:
        anova_runs(base, names)
        return
    for name in names:
        style, C, bv, av, e_lin = scored_style(base, name)
        print(f"{name}: c = b {e_lin:.4f} (squared channel error per frame)")
        for n, fps in KERNEL_RUNS if kernel else RUNS:
            bt, seq = sample_curves(dataclasses.replace(base, n_train_frames=n, fps=fps), name, "train")
            if kernel:
                last = seq == seq[-1]
                m = fit_kernel(bt, channels(style, bt), np.ones(len(bt), bool), last, gammas=(0.25, 0.5, 1, 2, 4))
                e = ((m.predict(bv) - av) ** 2).sum(1).mean()
            else:
                f = fit_mlp(bt, channels(style, bt) - bt @ C)
                e = ((bv @ C + f(bv) - av) ** 2).sum(1).mean()
            print(f"  {n} frames at {fps:g} fps: {e:.4f} ({e / e_lin:.2f} of c = b)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

"""How many training frames a learned mixing needs: the synthetic styles in their own channel space, no physics.

    python bench/style_learnability.py [id1 id3 ...]
    python bench/style_learnability.py --kernel [id1 id3 ...]

Per identity: the generator's style map b -> channels (16 muscle activations, jaw angle / 0.3, protrusion / 3)
is exact; the K static expressions' channels are the basis (their span holds every frame). An MLP learns the
residual of ``c = b`` from n training frames sampled at a frame rate, and is scored on 1000 frames of new
sequences (the test curves): squared channel error per frame relative to ``c = b``. The synthetic settings are
config.yaml's synth section, with n_train_frames and fps varied.

``--kernel``: the RBF kernel ridge map of the blendweights to the channels instead (the map the model's
kernel_mixing fits; its width and ridge weight chosen on the last training sequence, then refitted on all),
scored the same way, for the frame counts and rates of ``KERNEL_RUNS``: at a fixed number of frames, how much a
lower frame rate (the same expression statistics per frame, less correlation between neighbours) buys.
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


def main(names: list[str]) -> None:
    torch.set_num_threads(1)
    kernel = bool(names) and names[0] == "--kernel"
    names = (names[1:] if kernel else names) or ["id1", "id3"]
    base = SynthConfig.from_dict(yaml.safe_load((ROOT / "config.yaml").read_text())["synth"])
    K = base.n_expressions
    for name in names:
        style = sample_style(base, name)
        C = channels(style, np.eye(K))
        bv, _ = sample_curves(dataclasses.replace(base, n_test_frames=1000), name, "test")
        av = channels(style, bv)
        e_lin = ((bv @ C - av) ** 2).sum(1).mean()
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

"""What one identity's capture can teach about another's style: the synthetic styles' shared nonlinearity.

    python bench/style_sharing.py

The paper's ordering (a model of several identities below one trained on a single identity) needs the styles
to share something a model can learn from the other identities' frames. Here, in the generator's channel space
(as bench/style_learnability.py: 16 muscle activations, jaw angle / 0.3, protrusion / 3; no physics), for the
identities of config.yaml's synth section:

1. How much the styles share: each identity's residual of the linear rig, ``r_s(b) = c_s(b) - b C_s``, on the
   same 1000 blendweight frames (id0's test curves); their cosine similarities, and the share of their energy
   in the mean over identities (1 / S for styles that share nothing, 1 for one style).
2. What sharing buys: a multi-task RBF kernel ridge of the training identities' residuals,
   ``k((b, s), (b', s')) = exp(-g |b - b'|^2 / 20) (rho + [s = s'])`` (rho = 0: every identity alone; rho > 0:
   a shared part fitted to every identity's frames), its width and ridge weight chosen on each identity's last
   training sequence, then refitted on all; scored on each identity's own 1000 test frames as the squared
   channel error relative to the linear rig's (``c = b``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml
from physface.synth.generate import SynthConfig, sample_curves, sample_style
from style_learnability import channels, rbf, scored_style

ROOT = Path(__file__).resolve().parents[1]
RHOS = (0.0, 0.1, 0.3, 1.0)
GAMMAS = (1.0, 2.0, 4.0)
RIDGES = (1e-3, 1e-2)


def multitask(data: list[dict], rho: float, g: float, lam: float, part: str):
    """The multi-task kernel ridge fitted to each identity's frames ``part`` ('fit': all but the last training
    sequence; 'all'); returns predict(b, identity index)."""
    masks = [np.ones(len(d["b"]), bool) if part == "all" else ~d["hold"] for d in data]
    X = np.concatenate([d["b"][m] for d, m in zip(data, masks)])
    Y = np.concatenate([d["r"][m] for d, m in zip(data, masks)])
    S = np.concatenate([np.full(int(m.sum()), i) for i, m in enumerate(masks)])
    alpha = np.linalg.solve(rbf(X, X, g) * (rho + (S[:, None] == S[None])) + lam * np.eye(len(X)), Y)
    return lambda Z, i: (rbf(Z, X, g) * (rho + (S[None] == i))) @ alpha


def main() -> None:
    cfg = SynthConfig.from_dict(yaml.safe_load((ROOT / "config.yaml").read_text())["synth"])
    K = cfg.n_expressions
    test_cfg = dataclasses.replace(cfg, n_test_frames=1000)
    train = list(cfg.identities["train"])
    names = train + list(cfg.identities["heldout"])
    styles = {n: sample_style(cfg, n) for n in names}
    basis = {n: channels(styles[n], np.eye(K)) for n in names}

    b0, _ = sample_curves(test_cfg, names[0], "test")
    R = np.stack([(channels(styles[n], b0) - b0 @ basis[n]).ravel() for n in names])
    U = R / np.linalg.norm(R, axis=1, keepdims=True)
    cos = U @ U.T
    off = cos[~np.eye(len(names), dtype=bool)]
    mean = R.mean(0)
    print(f"residuals of c = b on {names[0]}'s test curves, {len(names)} styles: cosine similarity "
          f"{off.min():.2f}-{off.max():.2f} (mean {off.mean():.2f}); the mean over styles holds "
          f"{len(R) * (mean @ mean) / (R * R).sum():.2f} of their energy ({1 / len(R):.2f} for styles that share "
          "nothing)")  # fmt: skip
    for n, row in zip(names, cos):
        print(f"  {n}: " + " ".join(f"{v:.2f}" for v in row))

    data = []
    for n in train:
        b, seq = sample_curves(cfg, n, "train")
        style, C, bv, cv, rig = scored_style(cfg, n)
        data.append({"b": b, "hold": seq == seq[-1], "r": channels(style, b) - b @ C, "bv": bv, "rv": cv - bv @ C,
                     "rig": float(rig)})  # fmt: skip
    for rho in RHOS:
        scores = {}
        for g in GAMMAS:
            for lam in RIDGES:
                f = multitask(data, rho, g, lam, "fit")
                scores[g, lam] = np.mean([((f(d["b"][d["hold"]], i) - d["r"][d["hold"]]) ** 2).sum(1).mean()
                                          for i, d in enumerate(data)])  # fmt: skip
        g, lam = min(scores, key=scores.get)
        f = multitask(data, rho, g, lam, "all")
        rel = [float(((f(d["bv"], i) - d["rv"]) ** 2).sum(1).mean()) / d["rig"] for i, d in enumerate(data)]
        print(f"multi-task kernel ridge, rho {rho:g} (width {g:g}, ridge {lam:g}): test channel error / the rig's "
              + " ".join(f"{e:.3f}" for e in rel) + f", mean {np.mean(rel):.3f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()

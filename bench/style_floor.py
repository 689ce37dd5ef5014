"""What bounds any model fed the projected blendweights: the generator's own physics driven by learned activations.

    python bench/style_floor.py RUN_DIR [id1 id3 ...]
    python bench/style_floor.py RUN_DIR --transfer id0:id1 [id1:id0 ...]
    python bench/style_floor.py RUN_DIR --frames HELD N1,N2,... [id1 id3 ...]

Per synthetic identity, on its training capture (the last sequence held out: the training's validation frames;
the test split is not read): the truth's channels (16 muscle activations, jaw angle and protrusion, truth/train.npz)
as a map of the blendweights, in channel space (held-out squared error of a ridge map of the true and of the
projected weights; of an RBF kernel ridge, its width and ridge weight chosen on the sequence before; of 2 x 64 and
2 x 256 MLPs with early stopping), then in mm: 10 validation frames (evenly strided, as the training validates)
solved with the generator's own lattice, muscles and solver (``physface.synth``) from the true channels, from the
ridge and kernel maps of the projected weights, and from the truth's style map applied to the projected weights;
mean per-vertex distance to the capture and to the clean truth.

``--transfer TARGET:SOURCE``: the same bound for style transfer. The truth is the target's geometry driven by the
source's style map of the target's true test blendweights; a model gets the target's projected test blendweights
(shaped by the target's own style) and the source's learned style. Solved with the target's physics on the pair
frames (truth/transfer.npz): the source's true style of the projected weights, the source's kernel map (fitted to
the source's training frames, as above) of them, and the target's own kernel map (the own-style baseline); mean
per-vertex distance to the transfer truth.

``--frames HELD N1,N2,...``: the same bound against the number of training frames, on one held-out sequence. For
a capture generated with more sequences than the default (its first sequences equal the default's), sequence
HELD is held out (the default data's validation sequence: 11 of 12) and the maps are fitted on the first N
sequences other than it (the kernel's width and ridge weight chosen on the last of them), then scored on the
held sequence: channel error on all its frames, face error on its 10 evenly strided frames (as the training
validates), with the linear rig's error on the same frames.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
import torch
import yaml
from physface.synth import physics as ph
from physface.synth.generate import SynthConfig, identity_physics
from sklearn.kernel_ridge import KernelRidge
from sklearn.linear_model import Ridge
from sklearn.neural_network import MLPRegressor

SCALE = np.r_[np.ones(16), 3.0, 1.0 / 3.0]  # activations, jaw angle [rad] x 3, protrusion [mm] / 3


def main(run: str, names: list[str]) -> None:
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    cfg = SynthConfig.from_dict(yaml.safe_load(open(f"{run}/config.yaml"))["synth"])
    if names and names[0] == "--transfer":
        for pair in names[1:]:
            transfer_floor(run, cfg, *pair.split(":"))
        return
    if names and names[0] == "--frames":
        held, counts = int(names[1]), [int(n) for n in names[2].split(",")]
        for name in names[3:] or ["id1", "id3"]:
            frames_floor(run, cfg, name, held, counts)
        return
    for name in names:
        identity_floor(run, cfg, name)


def channels(t) -> np.ndarray:
    """The truth's channels (T,18) of a truth npz, scaled: activations, jaw angle, protrusion."""
    return np.concatenate([t["activations"], t["jaw_angle"][:, None], t["jaw_protrusion"][:, None]], 1) * SCALE


def styled(style, b) -> np.ndarray:
    """A style map's channels (T,18) of blendweights b, scaled as ``channels``."""
    a, ang, pro = style(b)
    return np.c_[a, ang, pro] * SCALE


def solve_face(phys, ch: np.ndarray) -> np.ndarray:
    """The generator's face (T,V,3) from scaled channels (T,18)."""
    ch = ch / SCALE
    jaw = ph.jaw_transforms(phys.frame, np.maximum(ch[:, 16], 0), ch[:, 17])
    return phys.solve(np.maximum(ch[:, :16], 0), jaw)[0]


def validation_frames(held: np.ndarray) -> np.ndarray:
    """The 10 evenly strided frames of a held-out sequence (mask (T,)), as the training validates."""
    idx = np.flatnonzero(held)
    return idx[np.unique(np.linspace(0, len(idx) - 1, 10).round().astype(int))]


def face_error(phys, capture: np.ndarray, clean: np.ndarray):
    """A function of scaled channels (T,18): the mean distance (mm) of their solved face to the capture and to the
    clean truth of the same frames."""

    def err(ch):
        f = solve_face(phys, ch)
        return np.linalg.norm(f - capture, axis=-1).mean(), np.linalg.norm(f - clean, axis=-1).mean()

    return err


def kernel_map(run: str, name: str):
    """An identity's kernel ridge from its projected training blendweights to its true channels (width and ridge
    weight chosen on the sequence before the last, then refitted on all but the last sequence)."""
    r = f"{run}/results/{name}"
    t, w = np.load(f"{r}/truth/train.npz"), np.load(f"{r}/project_blendshapes/weights.npz")
    seq = t["sequence"]
    last = seq == seq[-1]
    return fit_kernel(w["train_weights"], channels(t), ~last, seq == seq[~last][-1])


def fit_kernel(bp: np.ndarray, y: np.ndarray, train: np.ndarray, select: np.ndarray, gammas=(0.5, 1, 2, 4)):
    """A kernel ridge from projected weights to channels: width (``gammas`` per 20 squared weight units) and ridge
    weight chosen on the frames ``select`` (fitted on ``train`` without them), then refitted on all of ``train``."""
    fit = train & ~select
    best = min(((g, a) for g in gammas for a in (1e-3, 1e-2, 1e-1)),
               key=lambda ga: float(((KernelRidge(kernel="rbf", gamma=ga[0] / 20, alpha=ga[1]).fit(bp[fit], y[fit])
                                      .predict(bp[select]) - y[select]) ** 2).mean()))  # fmt: skip
    return KernelRidge(kernel="rbf", gamma=best[0] / 20, alpha=best[1]).fit(bp[train], y[train])


def transfer_floor(run: str, cfg: SynthConfig, target: str, source: str) -> None:
    r = f"{run}/results/{target}"
    tr = np.load(f"{r}/truth/transfer.npz")
    n = list(tr["sources"].astype(str)).index(source)
    gt, bt = tr["face"][n], tr["blendweights"][n]
    T = len(gt)
    bp = np.load(f"{r}/project_blendshapes/weights.npz")["test_weights"][:T]
    phys = identity_physics(cfg, target)
    style_s = ph.StyleParams.from_arrays(np.load(f"{run}/results/{source}/truth/style.npz"))

    def err(ch):
        return float(np.linalg.norm(solve_face(phys, ch) - gt, axis=-1).mean())

    # an oracle no model has: the target's true weights recovered from its projected ones by a kernel ridge fitted
    # to the target's training truth (is what the transfer needs still in the projected weights?)
    tt = np.load(f"{r}/truth/train.npz")
    bp_train, bt_train = np.load(f"{r}/project_blendshapes/weights.npz")["train_weights"], tt["blendweights"]
    last = tt["sequence"] == tt["sequence"][-1]
    best = min(((g, a) for g in (0.25, 0.5, 1, 2, 4) for a in (1e-3, 1e-2, 1e-1)),
               key=lambda ga: float(((KernelRidge(kernel="rbf", gamma=ga[0] / 20, alpha=ga[1])
                                      .fit(bp_train[~last], bt_train[~last]).predict(bp_train[last])
                                      - bt_train[last]) ** 2).mean()))  # fmt: skip
    b_rec = KernelRidge(kernel="rbf", gamma=best[0] / 20, alpha=best[1]).fit(bp_train, bt_train).predict(bp)
    runs = {"source style(true b)": styled(style_s, bt), "source style(projected b)": styled(style_s, bp),
            "source style(true b recovered, oracle)": styled(style_s, np.clip(b_rec, 0, None)),
            "source kernel(projected b)": kernel_map(run, source).predict(bp),
            "own kernel(projected b) (own-style baseline)": kernel_map(run, target).predict(bp)}  # fmt: skip
    print(f"transfer {target} <- {source} ({T} frames): error against the truth (mm) "
          + ", ".join(f"{k} {err(v):.4f}" for k, v in runs.items()), flush=True)  # fmt: skip


def identity_floor(run: str, cfg: SynthConfig, name: str) -> None:
    r = f"{run}/results/{name}"
    t, w = np.load(f"{r}/truth/train.npz"), np.load(f"{r}/project_blendshapes/weights.npz")
    face = np.load(f"{r}/capture/train.npz")["face"]
    seq = t["sequence"]
    last = seq == seq[-1]
    y = channels(t)
    bt, bp = t["blendweights"], w["train_weights"]

    def mse(m, b):
        return float(((m.predict(b[last]) - y[last]) ** 2).mean())

    krr = kernel_map(run, name)
    ridge_p = Ridge(alpha=0.1).fit(bp[~last], y[~last])
    channel = {"ridge(true b)": mse(Ridge(alpha=0.1).fit(bt[~last], y[~last]), bt),
               "ridge(projected b)": mse(ridge_p, bp), "kernel(projected b)": mse(krr, bp)}  # fmt: skip
    for h in (64, 256):
        mlp = MLPRegressor(hidden_layer_sizes=(h, h), alpha=1e-4, max_iter=3000, early_stopping=True,
                           random_state=0).fit(bp[~last], y[~last])  # fmt: skip
        channel[f"mlp{h}(projected b)"] = mse(mlp, bp)
    print(f"{name}: held-out channel error " + ", ".join(f"{k} {v:.5f}" for k, v in channel.items()), flush=True)

    sel = validation_frames(last)
    phys = identity_physics(cfg, name)
    style = ph.StyleParams.from_arrays(np.load(f"{r}/truth/style.npz"))
    err = face_error(phys, face[sel], t["face_clean"][sel])

    runs = {"true channels": y[sel], "ridge(projected b)": ridge_p.predict(bp[sel]),
            "kernel(projected b)": krr.predict(bp[sel]), "style(projected b)": styled(style, bp[sel])}  # fmt: skip
    print(f"{name}: face error (capture / clean truth, mm) "
          + ", ".join(f"{k} {e[0]:.4f} / {e[1]:.4f}" for k, e in ((k, err(v)) for k, v in runs.items())),
          flush=True)  # fmt: skip


def frames_floor(run: str, cfg: SynthConfig, name: str, held: int, counts: list[int]) -> None:
    r = f"{run}/results/{name}"
    t, w = np.load(f"{r}/truth/train.npz"), np.load(f"{r}/project_blendshapes/weights.npz")
    face = np.load(f"{r}/capture/train.npz")["face"]
    seq, y, bp = t["sequence"], channels(t), w["train_weights"]
    others = [s for s in np.unique(seq) if s != held]
    if max(counts) > len(others):
        raise SystemExit(f"{r}/truth/train.npz: {len(others) + 1} sequences, {max(counts)} asked for beside {held}")
    last = seq == held
    sel = validation_frames(last)
    rig = float(w["train_residual_mm"][sel].mean())
    err = face_error(identity_physics(cfg, name), face[sel], t["face_clean"][sel])

    cap, clean = err(y[sel])
    print(
        f"{name}: held sequence {held}, linear rig {rig:.4f} mm (capture) on its 10 frames; "
        f"true channels {cap:.4f} / {clean:.4f} (capture / clean truth)",
        flush=True,
    )
    for n in counts:
        train = np.isin(seq, others[:n])
        krr = fit_kernel(bp, y, train, seq == others[n - 1])
        ridge = Ridge(alpha=0.1).fit(bp[train], y[train])
        mse = {k: float(((m.predict(bp[last]) - y[last]) ** 2).mean()) for k, m in (("ridge", ridge), ("kernel", krr))}
        e_r, e_k = err(ridge.predict(bp[sel])), err(krr.predict(bp[sel]))
        print(f"{name}: {n} sequences ({int(train.sum())} frames): channel error ridge {mse['ridge']:.5f}, kernel "
              f"{mse['kernel']:.5f}; face error (capture / clean truth, mm) ridge {e_r[0]:.4f} / {e_r[1]:.4f}, "
              f"kernel {e_k[0]:.4f} / {e_k[1]:.4f} ({e_k[0] / rig:.3f}x the rig)", flush=True)  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:] or ["id1", "id3"])

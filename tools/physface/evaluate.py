"""Evaluation (paper section 5.1, Table 1, Fig. 4 and 6; method.md section 5).

- Reconstruction: mean per-vertex Euclidean error [mm] on the held-out test sequences of the training
  identities, for every trained variant and for the linear blendshape rig (from project_blendshapes).
- Disentanglement: the modulation codes m of (all training blendweight vectors) x (each style code), embedded
  with openTSNE and scored in m-space by kNN style-classification accuracy and the silhouette score
  (scikit-learn), for each variant (with vs. without Lipschitz).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import torch

from .train import IdentityData, TrainConfig, Trainer

log = logging.getLogger("physface.evaluate")


def load_model(model_path, meta_path, identities: list[IdentityData], device="cpu") -> Trainer:
    """A trained model, wrapped in a Trainer over ``identities`` (the training identities, in training order)."""
    import json
    from pathlib import Path

    from .io import InputError

    meta = json.loads(Path(meta_path).read_text())
    names = [d.name for d in identities]
    if names != meta["identities"]:
        raise InputError(meta_path, f"model trained on {meta['identities']}, evaluation given {names}")
    cfg = TrainConfig.from_dict(meta["config"])
    tr = Trainer(identities, replace(cfg, steps=0), device=device)
    try:
        tr.model.load_state_dict(torch.load(model_path, map_location=tr.device, weights_only=True))
    except Exception as exc:
        raise InputError(model_path, f"cannot be loaded as the model of {meta_path} ({exc})") from exc
    tr.model.eval()
    return tr


@torch.no_grad()
def reconstruct(trainer: Trainer, k: int, weights: np.ndarray, batch: int = 8) -> np.ndarray:
    """Faces (T,V,3) [mm] of identity k driven by blendweights (T,K) in its own style, frames in order."""
    out = []
    p = trainer.ids[k]
    T = len(weights)
    if p.cache is not None and p.cache.shape[0] < T:
        p.cache = p.sim.rest.expand(T, -1, -1).clone()
    for s in range(0, T, batch):
        frames = torch.arange(s, min(T, s + batch))
        if p.cache is not None and s > 0:  # warm start every frame of the batch from the last solved frame
            p.cache[frames] = p.cache[s - 1].clone()
        face, _, _ = trainer.predict(k, frames, weights=torch.as_tensor(weights[frames.numpy()]))
        out.append(face.cpu().numpy())
    return np.concatenate(out)


def vertex_errors(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame mean per-vertex Euclidean distance [mm] of (T,V,3) arrays."""
    return np.linalg.norm(pred - target, axis=-1).mean(axis=1)


@torch.no_grad()
def modulation_codes(trainer: Trainer, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """m for every blendweight vector (n,K) paired with every style code: (n*S, M) codes and (n*S,) style labels."""
    model = trainer.model
    b = torch.as_tensor(weights, dtype=torch.float32, device=trainer.device)
    codes, labels = [], []
    for s in range(model.style_codes.shape[0]):
        z = model.code(b, model.style_codes[s].expand(len(b), -1))
        codes.append(model.modulation_code(z).cpu().numpy())
        labels.append(np.full(len(b), s))
    return np.concatenate(codes), np.concatenate(labels)


def disentanglement(codes: np.ndarray, labels: np.ndarray, seed: int = 0, neighbours: int = 10) -> dict:
    """kNN style-classification accuracy (5-fold) and silhouette score of modulation codes by style."""
    from sklearn.metrics import silhouette_score
    from sklearn.model_selection import cross_val_score
    from sklearn.neighbors import KNeighborsClassifier

    folds = int(min(5, np.bincount(labels).min()))
    knn = KNeighborsClassifier(n_neighbors=min(neighbours, max(1, len(labels) // (2 * folds))))
    acc = float(cross_val_score(knn, codes, labels, cv=folds).mean()) if folds >= 2 else float("nan")
    sil = float(silhouette_score(codes, labels)) if len(np.unique(labels)) > 1 else float("nan")
    return {"knn_accuracy": acc, "silhouette": sil, "n_points": int(len(labels))}


def tsne(codes: np.ndarray, seed: int = 0) -> np.ndarray:
    """2-D openTSNE embedding of the codes (single-threaded, deterministic for a seed)."""
    from openTSNE import TSNE

    perplexity = float(min(30.0, max(2.0, (len(codes) - 1) / 3.0)))
    return np.asarray(TSNE(n_components=2, perplexity=perplexity, n_jobs=1, random_state=seed).fit(codes))


def test_identity(train_data: IdentityData, test_capture: dict, test_weights: np.ndarray) -> IdentityData:
    """The same identity with its test frames in place of the training frames."""
    return replace(train_data, frames_face=test_capture["face"], frames_jaw=test_capture["mandible"],
                   weights=test_weights)  # fmt: skip


def run_evaluation(models: list[tuple[str, str, str]], identities: dict[str, tuple[IdentityData, dict, dict]],
                   out_dir, device="cpu", seed: int = 0, progress: bool = False) -> dict:  # fmt: skip
    """Table 1, per-frame errors, T-SNE and style scores.

    models : (name, model.pt, model.json) per trained model; identities : name -> (training IdentityData,
    test capture dict, weights dict of project_blendshapes). Writes into ``out_dir``: table1.csv, table1.md,
    errors.npz, scatter.png, tsne.png, disentanglement.json.
    """
    import json
    from pathlib import Path

    from tqdm.auto import tqdm

    from .io import atomic_path, save_npz

    out_dir = Path(out_dir)
    rows, per_frame = [], {}
    rig_frames = np.concatenate([w["test_residual_mm"] for _, _, w in identities.values()])
    rows.append(("Linear Blendshape Rig", float(rig_frames.mean())))
    per_frame["rig"] = rig_frames
    scores, embeddings = {}, {}
    for name, model_path, meta_path in tqdm(models, desc="evaluate", disable=not progress):
        meta = json.loads(Path(meta_path).read_text())
        trained_on = meta["identities"]
        test_data = [test_identity(identities[n][0], identities[n][1], identities[n][2]["test_weights"])
                     for n in trained_on]  # fmt: skip
        ev = load_model(model_path, meta_path, test_data, device=device)
        errs = []
        for k, d in enumerate(test_data):
            pred = reconstruct(ev, k, d.weights)
            errs.append(vertex_errors(pred, d.frames_face))
        e = np.concatenate(errs)
        per_frame[name] = e
        rows.append((name, float(e.mean())))
        log.info("%s: %.4f mm over %d test frames", name, e.mean(), len(e))
        if len(trained_on) > 1:
            train_w = np.concatenate([identities[n][2]["train_weights"] for n in trained_on])
            codes, labels = modulation_codes(ev, train_w)
            scores[name] = disentanglement(codes, labels, seed=seed)
            embeddings[name] = (tsne(codes, seed=seed), labels)
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / "table1.csv") as tmp:
        tmp.write_text("method,vertex_error_mm\n" + "".join(f"{n},{v:.6f}\n" for n, v in rows))
    with atomic_path(out_dir / "table1.md") as tmp:
        tmp.write_text(
            "| Methods | Vertex Error (mm) |\n|---|---|\n" + "".join(f"| {n} | {v:.4f} |\n" for n, v in rows)
        )
    save_npz(out_dir / "errors.npz", {f"frames_{k}": v for k, v in per_frame.items()})
    with atomic_path(out_dir / "disentanglement.json") as tmp:
        tmp.write_text(json.dumps(scores, indent=2))
    _plots(per_frame, embeddings, out_dir)
    return {"table": rows, "disentanglement": scores}


def _plots(per_frame: dict, embeddings: dict, out_dir) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_path

    singles = sorted(k for k in per_frame if k.startswith("single"))
    fig, ax = plt.subplots(figsize=(4, 4))
    if "CSWL" in per_frame and singles:
        s = np.concatenate([per_frame[k] for k in singles])
        m = per_frame["CSWL"][: len(s)]
        ax.scatter(m, s, s=6)
        lim = float(max(s.max(), m.max()) * 1.05)
        ax.plot([0, lim], [0, lim], "k:")
    ax.set_xlabel("multi-identity (CSWL) error [mm]")
    ax.set_ylabel("single-identity error [mm]")
    fig.tight_layout()
    with atomic_path(out_dir / "scatter.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    n = max(1, len(embeddings))
    fig, axes = plt.subplots(1, n, figsize=(4 * n, 4), squeeze=False)
    for ax, (name, (emb, labels)) in zip(axes[0], embeddings.items()):
        ax.scatter(emb[:, 0], emb[:, 1], c=labels, s=3, cmap="tab10")
        ax.set_title(f"modulation codes, {name}")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    with atomic_path(out_dir / "tsne.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)

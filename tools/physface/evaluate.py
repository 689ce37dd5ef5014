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
            p.cache[frames] = p.cache[s - 1]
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

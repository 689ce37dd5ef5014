"""Evaluation (paper section 5.1, Table 1, Fig. 4 and 6; method.md section 5).

- Reconstruction: mean per-vertex Euclidean error [mm] on the held-out test sequences of the training
  identities, for every trained variant and for the linear blendshape rig (from project_blendshapes).
- Disentanglement: the modulation codes m of (all training blendweight vectors) x (each style code), embedded
  with openTSNE and scored in m-space by kNN style-classification accuracy and the silhouette score
  (scikit-learn), for each variant (with vs. without Lipschitz).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from .blendshapes import linear_rig
from .config import split_seed
from .train import IdentityData, Inference, ModelDriver, Trainer

log = logging.getLogger("physface.evaluate")


def load_model(model_path, meta_path, identities: list[IdentityData], device="cpu", bases_path=None) -> Trainer:
    """A trained model, wrapped in a Trainer over ``identities`` (the training identities, in training order);
    ``bases_path``: its bases.npz (default: beside ``model_path``), read for the network's basis_components."""

    from .io import InputError
    from .train import _model_config, load_model_meta, load_weights

    meta = load_model_meta(meta_path)
    names = [d.name for d in identities]
    if names != meta["identities"]:
        raise InputError(meta_path, f"model trained on {meta['identities']}, evaluation given {names}")
    cfg = _model_config(meta, meta_path)
    tr = Trainer(identities, cfg.for_evaluation(), device=device)
    load_weights(tr.model, model_path, meta_path)
    tr.use_stored_components(Path(model_path).with_name("bases.npz") if bases_path is None else bases_path)
    return tr


@torch.no_grad()
def reconstruct(trainer: ModelDriver, k: int, weights: np.ndarray, batch: int = 8, style: torch.Tensor | None = None
                ) -> np.ndarray:  # fmt: skip
    """Faces (T,V,3) [mm] of identity k driven by blendweights (T,K), frames in order, in its own style or in
    the style code ``style`` (style_dim,) (style transfer). The first frame starts from the rest shape, every
    later batch from the last solved frame: the result does not depend on earlier calls."""
    out = []
    p = trainer.ids[k]
    T = len(weights)
    if p.cache is not None and p.cache.shape[0] < T:
        p.cache = p.sim.rest.expand(T, -1, -1).clone()
    for s in range(0, T, batch):
        frames = torch.arange(s, min(T, s + batch))
        if p.cache is not None:  # warm start every frame of the batch from the last solved frame (the first: rest)
            p.cache[frames] = p.cache[s - 1].clone() if s > 0 else p.sim.rest
        codes = None if style is None else style.to(trainer.device).expand(len(frames), -1)
        face, _, _ = trainer.predict(k, frames, weights=torch.as_tensor(weights[frames.numpy()]), style=codes)
        out.append(face.cpu().numpy())
    return np.concatenate(out)


def vertex_errors(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame mean per-vertex Euclidean distance [mm] of (T,V,3) arrays."""
    return np.linalg.norm(pred - target, axis=-1).mean(axis=1)


@torch.no_grad()
def modulation_codes(model, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """m for every blendweight vector (n,K) paired with every style code of ``model`` (a ConstraintGenerator):
    (n*S, M) codes and (n*S,) style labels."""
    b = torch.as_tensor(weights, dtype=torch.float32, device=model.style_codes.device)
    codes, labels = [], []
    for s in range(model.style_codes.shape[0]):
        z = model.code(b, model.style_codes[s].expand(len(b), -1))
        codes.append(model.modulation_code(z).cpu().numpy())
        labels.append(np.full(len(b), s))
    return np.concatenate(codes), np.concatenate(labels)


def load_generator(model_path, meta_path, device="cpu"):
    """A trained model's constraint generator alone (no identity prepared, no simulator): what its modulation
    codes need. Returns (ConstraintGenerator in eval mode, its sidecar dict)."""
    from .networks import ConstraintGenerator, NetworkConfig
    from .train import _model_config, load_model_meta, load_weights

    meta = load_model_meta(meta_path)
    _model_config(meta, meta_path)  # its settings readable by this version (InputError naming the file)
    model = ConstraintGenerator(NetworkConfig.from_dict(meta["network"]), len(meta["identities"]))
    model = model.to(device=device, dtype=torch.float32)
    load_weights(model, model_path, meta_path)
    return model, meta


#: codes in a model's T-SNE panel (an equal sample of every style; the style scores use every code): the T-SNE of
#: all 21,600 codes of the default data takes about 7 min on one core, of 6,000 about 45 s
TSNE_POINTS = 6000


def tsne_sample(labels: np.ndarray, n: int = TSNE_POINTS, seed: int = 0) -> np.ndarray:
    """Sorted indices of the codes in a T-SNE panel: ``n // S`` drawn from each of the S styles (all of a style's
    codes where it has fewer; every code when ``n`` is 0 or at least their count), deterministic in ``seed``."""
    labels = np.asarray(labels)
    if not n or n >= len(labels):
        return np.arange(len(labels))
    rng = np.random.default_rng(seed)
    styles = np.unique(labels)
    per = max(1, n // len(styles))
    picks = [rng.permutation(np.flatnonzero(labels == s))[:per] for s in styles]
    return np.sort(np.concatenate(picks))


def embed(codes: np.ndarray, labels: np.ndarray, seed: int = 0, points: int = TSNE_POINTS) -> tuple:
    """(T-SNE (n,2) of the :func:`tsne_sample` of the codes, the sample's indices (n,))."""
    index = tsne_sample(labels, points, seed)
    return tsne(codes[index], seed=seed), index


def style_scores(name: str, model, train_weights: list[np.ndarray], seed: int = 0, tsne_points: int = TSNE_POINTS
                 ) -> dict:  # fmt: skip
    """The modulation codes of a multi-identity model's every training blendweight vector (its identities'
    ``train_weights`` in training order, concatenated) with each style code, their kNN accuracy and silhouette by
    style, and for a model name without a -seedN suffix (the report's panel) the T-SNE of ``tsne_points`` of them
    (:func:`embed`): {codes, labels, disentanglement, embedding, embedding_index (both None for a later seed)}."""
    codes, labels = modulation_codes(model, np.concatenate(train_weights))
    scores = disentanglement(codes, labels, seed=seed)
    log.info("%s codes: kNN %.3f, silhouette %.3f", name, scores["knn_accuracy"], scores["silhouette"])
    embedding = index = None
    if seed_base(name) == name:  # one panel per model (its first seed)
        embedding, index = embed(codes, labels, seed=seed, points=tsne_points)
    return {"codes": codes, "labels": labels, "disentanglement": scores, "embedding": embedding,
            "embedding_index": index}  # fmt: skip


def evaluate_codes(name: str, model_path, meta_path, train_weights: dict[str, np.ndarray], device="cpu",
                   seed: int = 0, sources: dict | None = None, tsne_points: int = TSNE_POINTS) -> dict:  # fmt: skip
    """:func:`style_scores` of a trained multi-identity model from its files and the training blendweights
    (name -> (n_i,K) ``train_weights`` of project_blendshapes) of the identities it was trained on: {name,
    identities, codes, labels, disentanglement, embedding, embedding_index}. Needs no lattice, capture or
    simulation, so it runs beside the model's test-frame evaluation (:func:`evaluate_model` with ``codes=False``).
    ``sources``: name -> the file each identity's blendweights came from (named by the errors)."""
    from .io import InputError

    model, meta = load_generator(model_path, meta_path, device=device)
    trained_on = meta["identities"]
    if len(trained_on) < 2:
        raise InputError(meta_path, f"model {name} is trained on one identity ({trained_on}): it has no styles to "
                                    "score")  # fmt: skip
    missing = [n for n in trained_on if n not in train_weights]
    if missing:
        raise InputError(meta_path, f"trained on {missing}, whose blendweights were not given")
    K = model.cfg.n_expressions
    for n in trained_on:
        if train_weights[n].ndim != 2 or train_weights[n].shape[1] != K:
            shape = train_weights[n].shape
            raise InputError((sources or {}).get(n), f"identity {n}: train_weights has shape {shape}, the model "
                                                     f"takes {K} blendweights")  # fmt: skip
    return {"name": name, "identities": list(trained_on),
            **style_scores(name, model, [train_weights[n] for n in trained_on], seed=seed,
                           tsne_points=tsne_points)}  # fmt: skip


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


@contextmanager
def in_style(trainer: ModelDriver, k: int, source: str):
    """Identity k of ``trainer`` in training identity ``source``'s style while inside: yields the source's style
    code (style_dim,); with expression_basis the source's actuation and jaw bases (``Trainer.styled_basis``,
    resampled in canonical space) and with kernel_mixing its mixing replace k's own, which come back on leaving."""
    p = trainer.ids[k]
    own = p.basis, p.jaw_basis, p.kernel
    if p.basis is not None:
        p.basis, p.jaw_basis = trainer.styled_basis(k, {source: 1.0})
        p.kernel = trainer.styled_mixing(k, {source: 1.0}) or p.kernel
    try:
        yield trainer.style_code({source: 1.0}).detach()
    finally:
        p.basis, p.jaw_basis, p.kernel = own


def cross_identity(trainer: Trainer, trained_on: list[str], identities: dict, truth: dict, rigs: dict,
                   unseen: Callable[[str], ModelDriver] | None = None) -> list[dict]:  # fmt: skip
    """Style-transfer and retargeting errors [mm] of one multi-identity model against the generator's truth.

    truth : {"transfer" | "retarget": {target: truth npz dict}} (keys ``sources``, ``face`` (S,T,V,3));
    identities : name -> (IdentityData, test capture, weights dict), the training identities and any held-out
    ones (not in ``trained_on``); rigs : name -> (neutral (V,3), expressions (K,V,3)) for the linear-rig baselines
    (may be empty); unseen : name -> the model driving that held-out identity through its own lattice and mapping
    (``Inference``; None: no unseen targets).

    - transfer (target t, source s): t driven by its own projected test blendweights in s's learned style code
      (and s's actuation basis, resampled in canonical space, for a model with expression_basis);
      beside it the same model in t's own style and the capture of t itself (the style gap), both against the
      same truth.
    - transfer onto a held-out t (``heldout`` "target"): the same through ``unseen(t)``; t has no style code, so
      beside it t's linear rig driven by its own weights (``rig_error_mm``) and its capture (the style gap).
    - retarget (t, s): t in its own style driven by s's projected test blendweights, s a training or a held-out
      identity (``heldout`` "source"); beside it t's linear rig driven by the same weights.
    Pairs the model cannot score (a held-out style source, a held-out retargeting target) or whose identities
    were not given are skipped. Every row has ``heldout``: None, "source" or "target".
    """
    rows, drivers = [], {}
    for task in ("transfer", "retarget"):
        for target, tr in truth.get(task, {}).items():
            seen = target in trained_on
            if not seen and (task == "retarget" or unseen is None or target not in identities):
                continue
            for n, source in enumerate(np.asarray(tr["sources"]).astype(str)):
                gt = tr["face"][n]
                T = len(gt)
                row = {"task": task, "target": target, "source": source, "frames": int(T),
                       "heldout": None if seen else "target"}  # fmt: skip
                if task == "transfer":
                    if source not in trained_on:
                        continue
                    b = identities[target][2]["test_weights"][:T]
                    if seen:
                        model, k = trainer, trained_on.index(target)
                    else:  # the model through the held-out identity's own lattice and mapping, built once
                        if target not in drivers:
                            drivers[target] = unseen(target)
                        model, k = drivers[target], 0
                    with in_style(model, k, source) as style:
                        row["error_mm"] = float(vertex_errors(reconstruct(model, k, b, style=style), gt).mean())
                    if seen:
                        row["own_style_error_mm"] = float(vertex_errors(reconstruct(model, k, b), gt).mean())
                    elif target in rigs:
                        row["rig_error_mm"] = float(vertex_errors(linear_rig(*rigs[target], b), gt).mean())
                    row["style_gap_mm"] = float(vertex_errors(identities[target][1]["face"][:T], gt).mean())
                else:
                    if source not in identities:
                        continue
                    if source not in trained_on:
                        row["heldout"] = "source"
                    k = trained_on.index(target)
                    b = identities[source][2]["test_weights"][:T]
                    row["error_mm"] = float(vertex_errors(reconstruct(trainer, k, b), gt).mean())
                    if target in rigs:
                        row["rig_error_mm"] = float(vertex_errors(linear_rig(*rigs[target], b), gt).mean())
                rows.append(row)
    return rows


def held_out_frames(train_data: IdentityData, test_capture: dict, test_weights: np.ndarray) -> IdentityData:
    """The same identity with its test frames in place of the training frames."""
    return replace(train_data, frames_face=test_capture["face"], frames_jaw=test_capture["mandible"],
                   weights=test_weights, sequence=test_capture.get("sequence"), lattice_fit=None)  # fmt: skip


def evaluate_model(name: str, model_path, meta_path, identities: dict, device="cpu", truth: dict | None = None,
                   rigs: dict | None = None, bases_path=None, seed: int = 0, codes: bool = True, cross: bool = True,
                   tsne_points: int = TSNE_POINTS) -> dict:  # fmt: skip
    """One trained model on the held-out test sequences of its training identities.

    identities : name -> (training IdentityData, test capture dict, weights dict of project_blendshapes), its
    training identities and any held-out ones (cross-identity scores only); truth, rigs : see
    :func:`cross_identity`; bases_path : the model's bases.npz (default: beside ``model_path``), the training
    styles' bases that drive a held-out identity; seed : the T-SNE's. Returns {name, identities (trained on),
    frame_errors (T_all,) [mm], codes (n*S, M) and labels (n*S,), disentanglement (:func:`disentanglement` of
    the codes), embedding and embedding_index (the T-SNE of ``tsne_points`` codes and their rows, the first seed's
    model only: the report's panel) (multi-identity models with ``codes``; else None), cross (list of
    cross-identity rows)}. The style scores and the T-SNE are made here, per model, so that models evaluated side
    by side share that work; with ``codes`` False they are left to :func:`evaluate_codes`, with ``cross`` False
    the cross-identity rows to :func:`evaluate_cross` (the workflow's jobs beside this one).
    """
    trained_on = _trained_on(meta_path, identities)
    ev, test_data = _test_trainer(model_path, meta_path, identities, trained_on, device, bases_path)
    errs = [vertex_errors(reconstruct(ev, k, d.weights), d.frames_face) for k, d in enumerate(test_data)]
    e = np.concatenate(errs)
    log.info("%s: %.4f mm over %d test frames", name, e.mean(), len(e))
    out = {"name": name, "identities": list(trained_on), "frame_errors": e, "codes": None, "labels": None,
           "disentanglement": None, "embedding": None, "embedding_index": None, "cross": []}  # fmt: skip
    if len(trained_on) > 1:
        if codes:
            train_w = [identities[n][2]["train_weights"] for n in trained_on]
            out.update(style_scores(name, ev.model, train_w, seed, tsne_points=tsne_points))
        if cross:
            out["cross"] = _cross_rows(name, ev, trained_on, identities, truth, rigs, model_path, meta_path, device,
                                       bases_path)  # fmt: skip
    return out


def evaluate_cross(name: str, model_path, meta_path, identities: dict, truth: dict, rigs: dict | None = None,
                   bases_path=None, device="cpu") -> dict:
    """The cross-identity rows of :func:`evaluate_model` alone (style transfer and retargeting against the truth,
    arguments as there), without the test frames' reconstruction: the workflow's job beside the model's
    evaluation. Returns {name, identities (trained on), cross}; a single-identity model has no styles to score
    (InputError naming its model.json)."""
    from .io import InputError

    trained_on = _trained_on(meta_path, identities)
    if len(trained_on) < 2:
        raise InputError(meta_path, f"model {name} is trained on one identity ({trained_on}): it has no styles to "
                                    "transfer")  # fmt: skip
    ev, _ = _test_trainer(model_path, meta_path, identities, trained_on, device, bases_path)
    rows = _cross_rows(name, ev, trained_on, identities, truth, rigs, model_path, meta_path, device, bases_path)
    return {"name": name, "identities": list(trained_on), "cross": rows}


def _trained_on(meta_path, identities: dict) -> list[str]:
    """The model's training identities (its model.json), every one of them among ``identities``."""
    from .train import load_model_meta

    trained_on = load_model_meta(meta_path)["identities"]
    missing = [n for n in trained_on if n not in identities]
    if missing:
        from .io import InputError

        raise InputError(meta_path, f"trained on {missing}, which the evaluation was not given")
    return trained_on


def _test_trainer(model_path, meta_path, identities: dict, trained_on: list[str], device, bases_path
                  ) -> tuple[Trainer, list[IdentityData]]:  # fmt: skip
    """The model over its training identities with their test frames in place of the training frames, and those
    identities' data (:func:`held_out_frames`)."""
    test_data = [held_out_frames(identities[n][0], identities[n][1], identities[n][2]["test_weights"])
                 for n in trained_on]  # fmt: skip
    return load_model(model_path, meta_path, test_data, device=device, bases_path=bases_path), test_data


def _cross_rows(name, ev, trained_on, identities, truth, rigs, model_path, meta_path, device, bases_path) -> list:
    """:func:`cross_identity`'s rows of model ``name`` (``ev``: its :func:`_test_trainer`), each logged."""

    def unseen(target: str) -> Inference:
        d, test, w = identities[target]
        return Inference(model_path, meta_path, held_out_frames(d, test, w["test_weights"]), device=device,
                         bases_path=bases_path)  # fmt: skip

    rows = []
    for row in cross_identity(ev, trained_on, identities, truth or {}, rigs or {}, unseen=unseen):
        rows.append({"model": name, **row})
        log.info("%s %s %s<-%s%s: %.4f mm", name, row["task"], row["target"], row["source"],
                 f" (held-out {row['heldout']})" if row["heldout"] else "", row["error_mm"])  # fmt: skip
    return rows


def save_model_evaluation(result: dict, out_dir) -> None:
    """``out_dir``/evaluation.npz (frame_errors, codes, labels, embedding) + evaluation.json (name, identities,
    cross, disentanglement)."""
    from pathlib import Path

    arrays = {"frame_errors": result["frame_errors"]}
    if result["codes"] is not None:
        arrays.update(codes=result["codes"], labels=result["labels"])
    arrays.update(_embedding_arrays(result))
    meta = {k: result[k] for k in ("name", "identities", "cross")}
    if result.get("disentanglement") is not None:
        meta["disentanglement"] = result["disentanglement"]
    _save_pair(Path(out_dir), "evaluation", arrays, meta)


def save_model_codes(result: dict, out_dir) -> None:
    """``out_dir``/codes.npz (codes, labels, embedding) + codes.json (name, identities, disentanglement): the result
    of :func:`evaluate_codes`, beside the model's evaluation.{npz,json}."""
    from pathlib import Path

    arrays = {"codes": result["codes"], "labels": result["labels"], **_embedding_arrays(result)}
    _save_pair(Path(out_dir), "codes", arrays, {k: result[k] for k in ("name", "identities", "disentanglement")})


def _embedding_arrays(result: dict) -> dict:
    """The T-SNE panel's arrays of a result: embedding (n,2) and embedding_index (n,), or none."""
    if result.get("embedding") is None:
        return {}
    index = result.get("embedding_index")
    return {"embedding": result["embedding"],
            "embedding_index": np.arange(len(result["embedding"])) if index is None else index}  # fmt: skip


def save_model_cross(result: dict, out_dir) -> None:
    """``out_dir``/cross.json (name, identities, cross): the result of :func:`evaluate_cross`, beside the model's
    evaluation.{npz,json}."""
    import json
    from pathlib import Path

    from .io import atomic_path

    with atomic_path(Path(out_dir) / "cross.json") as tmp:
        tmp.write_text(json.dumps({k: result[k] for k in ("name", "identities", "cross")}, indent=1))


def _save_pair(out_dir, stem: str, arrays: dict, meta: dict) -> None:
    """``out_dir``/``stem``.npz of ``arrays`` and ``stem``.json of ``meta``, written together (both or neither)."""
    import json

    from .io import atomic_path, outputs_together, save_npz

    with outputs_together():
        save_npz(out_dir / f"{stem}.npz", arrays)
        with atomic_path(out_dir / f"{stem}.json") as tmp:
            tmp.write_text(json.dumps(meta, indent=1))


def load_model_evaluation(folder) -> dict:
    """The result of :func:`save_model_evaluation`, with the codes, style scores and embedding of the folder's
    codes.{npz,json} (:func:`save_model_codes`) and the cross-identity rows of its cross.json
    (:func:`save_model_cross`, in place of evaluation.json's) where it has them (disentanglement and embedding
    None where the folder has neither: a single-identity model, a later seed's model or an older evaluation)."""
    from pathlib import Path

    from .io import InputError, load_json, load_npz

    folder = Path(folder)
    if not (folder / "evaluation.json").is_file():
        raise InputError(folder / "evaluation.json", "file not found (not an evaluate-model output folder)")
    meta = load_json(folder / "evaluation.json", ("name", "identities", "cross"), what="evaluation.json")
    arr = load_npz(folder / "evaluation.npz", required=("frame_errors",))
    out = {**meta, "frame_errors": arr["frame_errors"], "codes": arr.get("codes"), "labels": arr.get("labels"),
           "disentanglement": meta.get("disentanglement"),
           **_embedding_of(arr, arr.get("labels"), folder / "evaluation.npz")}  # fmt: skip

    def same_model(path, what):
        other = load_json(path, ("name", "identities", what), what=path.name)
        if (other["name"], other["identities"]) != (meta["name"], meta["identities"]):
            theirs, ours = f"{other['name']} ({other['identities']})", f"{meta['name']} ({meta['identities']})"
            raise InputError(path, f"holds the {what} of model {theirs}, not of {ours} as evaluation.json")
        return other

    if (folder / "codes.json").is_file():
        cm = same_model(folder / "codes.json", "disentanglement")
        ca = load_npz(folder / "codes.npz", required=("codes", "labels"))
        out.update(codes=ca["codes"], labels=ca["labels"], disentanglement=cm["disentanglement"],
                   **_embedding_of(ca, ca["labels"], folder / "codes.npz"))  # fmt: skip
    if (folder / "cross.json").is_file():
        out["cross"] = same_model(folder / "cross.json", "cross")["cross"]
    return out


def _embedding_of(arrays: dict, labels, path) -> dict:
    """{embedding, embedding_index} of a loaded evaluation.npz / codes.npz (None where it has no embedding; the
    index of every code where an older file has the embedding alone), checked against the codes' labels."""
    from .io import InputError

    emb = arrays.get("embedding")
    if emb is None:
        return {"embedding": None, "embedding_index": None}
    index = arrays.get("embedding_index")
    n = 0 if labels is None else len(labels)
    if index is None and len(emb) == n:
        index = np.arange(n)
    if index is None or len(index) != len(emb) or (len(index) and (index.min() < 0 or index.max() >= n)):
        raise InputError(path, f"embedding has {len(emb)} points, embedding_index does not pick as many of its {n} "
                               "codes")  # fmt: skip
    return {"embedding": emb, "embedding_index": index}


def seed_base(name: str) -> str:
    """A model's name without its seed suffix: 'CSWL-seed1' -> 'CSWL' (the workflow's names of other seeds)."""
    return split_seed(name)[0]


def seed_rows(results: list[dict]) -> list[tuple[str, float, float | None, int]]:
    """Table 1's model rows: per model (its seeds together, in order of first appearance) the mean over seeds of
    the mean frame error, the standard deviation over seeds (None for one seed) and the number of seeds."""
    groups: dict[str, list[float]] = {}
    for r in results:
        groups.setdefault(seed_base(r["name"]), []).append(float(np.mean(r["frame_errors"])))
    return [(n, float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else None, len(v))
            for n, v in groups.items()]  # fmt: skip


def write_report(results: list[dict], rig_residuals: dict[str, np.ndarray], out_dir, seed: int = 0,
                 tsne_points: int = TSNE_POINTS) -> dict:  # fmt: skip
    """Table 1 (the rig row from the identities' test residuals, in training order; a model trained with several
    seeds as one row: the mean over seeds and their spread), per-frame errors, T-SNE and style scores and the
    cross-identity table from the per-model results; writes table1.csv, table1.md, errors.npz, scatter.png,
    tsne.png, disentanglement.json, cross_identity.csv into ``out_dir``. A result's stored T-SNE is drawn as it is;
    for one without, ``tsne_points`` of its codes are embedded here."""
    import json
    from pathlib import Path

    from .io import atomic_path, outputs_together, save_npz

    out_dir = Path(out_dir)
    rig_frames = np.concatenate(list(rig_residuals.values()))
    rows = [("Linear Blendshape Rig", float(rig_frames.mean()), None, 0)] + seed_rows(results)
    per_frame = {"rig": rig_frames}
    scores, embeddings, cross = {}, {}, []
    for r in results:
        per_frame[r["name"]] = r["frame_errors"]
        if r["codes"] is not None:  # the scores and T-SNE of evaluate_model; made here for a result without them
            scores[r["name"]] = r.get("disentanglement") or disentanglement(r["codes"], r["labels"], seed=seed)
            if seed_base(r["name"]) == r["name"]:  # one T-SNE panel per model (its first seed)
                emb, index = r.get("embedding"), r.get("embedding_index")
                if emb is None:
                    emb, index = embed(r["codes"], r["labels"], seed=seed, points=tsne_points)
                elif index is None:
                    index = np.arange(len(emb))
                embeddings[r["name"]] = (emb, np.asarray(r["labels"])[index])
        cross += r["cross"]
    fmt_std = lambda v: "" if v is None else f"{v:.6f}"  # noqa: E731
    with outputs_together():  # every report file or none
        with atomic_path(out_dir / "table1.csv") as tmp:
            tmp.write_text("method,vertex_error_mm,seed_std_mm,seeds\n"
                           + "".join(f"{n},{v:.6f},{fmt_std(sd)},{k or ''}\n" for n, v, sd, k in rows))  # fmt: skip
        with atomic_path(out_dir / "table1.md") as tmp:
            tmp.write_text(
                "| Methods | Vertex Error (mm) | Spread over seeds (std, mm) | Seeds |\n|---|---|---|---|\n"
                + "".join(f"| {n} | {v:.4f} | {'-' if sd is None else f'{sd:.4f}'} | {k or '-'} |\n"
                          for n, v, sd, k in rows)
                + _cross_markdown(cross)
            )  # fmt: skip
        cols = ["model", "task", "target", "source", "heldout", "frames", "error_mm", "own_style_error_mm",
                "style_gap_mm", "rig_error_mm"]  # fmt: skip
        with atomic_path(out_dir / "cross_identity.csv") as tmp:
            fmt = lambda v: "" if v is None else (f"{v:.6f}" if isinstance(v, float) else str(v))  # noqa: E731
            tmp.write_text(",".join(cols) + "\n" + "".join(",".join(fmt(r.get(c)) for c in cols) + "\n" for r in cross))
        save_npz(out_dir / "errors.npz", {f"frames_{k}": v for k, v in per_frame.items()})
        with atomic_path(out_dir / "disentanglement.json") as tmp:
            tmp.write_text(json.dumps(scores, indent=2))
        _plots(per_frame, embeddings, out_dir, scatter_pairs(results, rig_residuals))
    return {"table": [r[:2] for r in rows], "table_seeds": rows, "disentanglement": scores, "cross_identity": cross}


def run_evaluation(models: list[tuple[str, str, str]], identities: dict[str, tuple[IdentityData, dict, dict]],
                   out_dir, device="cpu", seed: int = 0, progress: bool = False, truth: dict | None = None,
                   rigs: dict | None = None, tsne_points: int = TSNE_POINTS) -> dict:  # fmt: skip
    """Table 1, per-frame errors, T-SNE and style scores, and cross-identity errors where truth is given, for
    several models in one go (:func:`evaluate_model` per model, then :func:`write_report`).

    models : (name, model.pt, model.json) per trained model (its bases.npz beside model.pt); identities : name ->
    (training IdentityData, test capture dict, weights dict of project_blendshapes), held-out ones too (their
    cross-identity scores; the rig row takes the identities some model was trained on); truth, rigs : see
    :func:`cross_identity`.
    """
    from tqdm.auto import tqdm

    results = [evaluate_model(name, mp, mm, identities, device=device, truth=truth, rigs=rigs, seed=seed,
                              tsne_points=tsne_points)
               for name, mp, mm in tqdm(models, desc="evaluate", disable=not progress)]  # fmt: skip
    trained = {n for r in results for n in r["identities"]}
    rig = {n: w["test_residual_mm"] for n, (_, _, w) in identities.items() if n in trained}
    return write_report(results, rig, out_dir, seed, tsne_points=tsne_points)


#: the cross-identity table's row groups: (task, held-out side, baseline key, baseline label, task label)
CROSS_GROUPS = (("transfer", None, "own_style_error_mm", "own style", "transfer"),
                ("transfer", "target", "rig_error_mm", "linear rig", "transfer, held-out target"),
                ("retarget", None, "rig_error_mm", "linear rig", "retarget"),
                ("retarget", "source", "rig_error_mm", "linear rig", "retarget, held-out source"))  # fmt: skip


def _cross_markdown(cross: list[dict]) -> str:
    """Mean error per model and task (pairs of training identities, a held-out target, a held-out source) of the
    cross-identity rows, with the baselines, as a markdown table."""
    if not cross:
        return ""
    out = "\n| Model | Task | Pairs | Error (mm) | Baseline (mm) |\n|---|---|---|---|---|\n"
    for model in dict.fromkeys(r["model"] for r in cross):
        for task, side, base, label, title in CROSS_GROUPS:
            rs = [r for r in cross if r["model"] == model and r["task"] == task and r.get("heldout") == side]
            if not rs:
                continue
            err = np.mean([r["error_mm"] for r in rs])
            b = [r[base] for r in rs if base in r]
            btxt = f"{np.mean(b):.4f} ({label})" if b else "-"
            out += f"| {model} | {title} | {len(rs)} | {err:.4f} | {btxt} |\n"
    return out


def scatter_pairs(results: list[dict], rig_residuals: dict[str, np.ndarray], multi: str = "CSWL") -> list:
    """(multi-identity frame errors, single-identity frame errors) per single-identity model, the same test frames
    of the same identity: the multi-identity model's frames are concatenated in training order (the order of
    ``rig_residuals``), a single model's are its identity's."""
    by_name = {r["name"]: r for r in results if seed_base(r["name"]) == r["name"]}  # the first seed's models
    if multi not in by_name:
        return []
    start, offsets = 0, {}
    for name, res in rig_residuals.items():
        offsets[name] = (start, start + len(res))
        start += len(res)
    pairs = []
    for r in by_name.values():
        if r["name"].startswith("single") and len(r["identities"]) == 1 and r["identities"][0] in offsets:
            a, b = offsets[r["identities"][0]]
            pairs.append((np.asarray(by_name[multi]["frame_errors"][a:b]), np.asarray(r["frame_errors"])))
    return pairs


def _plots(per_frame: dict, embeddings: dict, out_dir, pairs: list) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_path

    fig, ax = plt.subplots(figsize=(4, 4))
    if pairs:
        m, s = (np.concatenate(v) for v in zip(*pairs))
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

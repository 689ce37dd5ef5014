"""``physface evaluate-codes``: one multi-identity model's modulation codes, their style scores and T-SNE."""

from __future__ import annotations

import click

from .evaluate import model_options, tsne_option
from .options import IN_FILE, OUT_DIR, check_per_identity, common_options, say, threads_option


@click.command("evaluate-codes")
@click.option("--identity", "identities", multiple=True, required=True,
              help="Training identity of the model (repeat; every one it was trained on).")  # fmt: skip
@click.option("--weights", multiple=True, required=True, type=IN_FILE,
              help="project_blendshapes/train_weights.npz (or weights.npz) per identity: its train_weights "
                   "are the codes' blendweights.")  # fmt: skip
@model_options("CSWL, CSWL-seed1")
@tsne_option
@click.option("--out-dir", required=True, type=OUT_DIR, help="Output folder (the model's evaluate-model folder).")
@threads_option()
@common_options
def command(identities, weights, model_spec, model_meta, tsne_points, out_dir, threads, device, seed, progress):
    """Score how a multi-identity model separates its styles (paper Fig. 4), for `physface evaluate-report`.

    Writes codes.npz (codes: the modulation codes of every training blendweight vector with each style code;
    labels: their style index; embedding, embedding_index: the T-SNE (--seed) of --tsne-points of them and
    their rows, for a model name without a -seedN suffix) and
    codes.json (name, identities, disentanglement: the codes' kNN style accuracy, silhouette and point count).
    It reads no lattice, capture or test frame, so it runs beside `physface evaluate-model --no-codes`, which
    writes the rest of the model's evaluation into the same folder; evaluate-report reads both.

    Example:

    \b
        args=(); for i in id0 id1 id2; do
            args+=(--identity $i --weights results/$i/project_blendshapes/train_weights.npz); done
        physface evaluate-codes "${args[@]}" --model CSWL=results/all/train_actuation/CSWL/model.pt \\
            --model-meta results/all/train_actuation/CSWL/model.json --out-dir results/all/evaluate/models/CSWL
    """
    import torch

    from ..evaluate import evaluate_codes, save_model_codes
    from ..io import load_npz
    from .evaluate import parse_model

    name, model = parse_model(model_spec)
    check_per_identity(identities, weights=weights)
    torch.set_num_threads(threads)
    train_w = {n: load_npz(w, required=("train_weights",))["train_weights"] for n, w in zip(identities, weights)}
    result = evaluate_codes(name, model, model_meta, train_w, device=device, seed=seed,
                            sources=dict(zip(identities, weights)), tsne_points=tsne_points)  # fmt: skip
    save_model_codes(result, out_dir)
    d = result["disentanglement"]
    say(f"{name}: {d['n_points']} codes, kNN {d['knn_accuracy']:.3f}, silhouette {d['silhouette']:.3f}")

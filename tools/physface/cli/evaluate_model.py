"""``physface evaluate-model``: one trained model's test errors, modulation codes and cross-identity errors."""

from __future__ import annotations

import click

from .evaluate import identity_options, load_inputs, model_options, tsne_option
from .options import OUT_DIR, common_options, threads_option


@click.command("evaluate-model")
@identity_options
@model_options("CSWL, single-id0", bases=True)
@click.option("--codes/--no-codes", default=True,
              help="Also the modulation codes, their style scores and T-SNE (multi-identity models); --no-codes "
                   "leaves them to `physface evaluate-codes`, which runs beside this.")  # fmt: skip
@click.option("--cross/--no-cross", default=True,
              help="Also the cross-identity rows (style transfer and retargeting against the given truth); "
                   "--no-cross leaves them to `physface evaluate-cross`, which runs beside this.")  # fmt: skip
@tsne_option
@click.option("--out-dir", required=True, type=OUT_DIR, help="Output folder.")
@threads_option()
@common_options
def command(identities, hexmesh, embedding, capture, test, meta, weights, mapping, mapping_meta, expressions,
            transfer_truth, retarget_truth, model_spec, model_meta, model_bases, codes, cross, tsne_points, out_dir,
            threads, device, seed, progress):  # fmt: skip
    """Evaluate one trained model (what `physface evaluate` does per model), for `physface evaluate-report`.

    Writes evaluation.npz (frame_errors: per test frame of its training identities [mm]; with --codes codes,
    labels: the modulation codes of every training blendweight vector with each style code; embedding,
    embedding_index: the T-SNE (--seed) of --tsne-points of them and their rows, for a model name without a
    -seedN suffix) and evaluation.json (name, identities, disentanglement: the codes' kNN style accuracy and
    silhouette, with --codes; cross: with --cross, style-transfer and retargeting rows against the given truth,
    held-out identities among --identity as retargeting sources and transfer targets).

    Example:

    \b
        args=(); for i in id0 id1 id2; do r=results/$i; args+=(--identity $i \\
            --hexmesh $r/voxelize/hexmesh.npz --embedding $r/voxelize/embedding.npz \\
            --capture $r/capture/train.npz --meta $r/capture/meta.npz \\
            --weights $r/project_blendshapes/weights.npz --mapping $r/pretrain_mapping/mapping.pt \\
            --mapping-meta $r/pretrain_mapping/mapping.json \\
            --test $r/capture/test.npz --expressions $r/capture/expressions.npz); done
        physface evaluate-model "${args[@]}" --model CSWL=results/all/train_actuation/CSWL/model.pt \\
            --model-meta results/all/train_actuation/CSWL/model.json --out-dir results/all/evaluate/models/CSWL
    """
    import torch

    from ..evaluate import evaluate_model, save_model_evaluation
    from .evaluate import parse_model

    name, model = parse_model(model_spec)

    torch.set_num_threads(threads)

    data, truth, rigs = load_inputs(identities, hexmesh, embedding, capture, test, meta, weights, mapping,
                                    mapping_meta, expressions, transfer_truth, retarget_truth)  # fmt: skip
    save_model_evaluation(evaluate_model(name, model, model_meta, data, device=device, truth=truth, rigs=rigs,
                                         bases_path=model_bases, seed=seed, codes=codes, cross=cross,
                                         tsne_points=tsne_points), out_dir)  # fmt: skip

"""``physface evaluate-cross``: one multi-identity model's style-transfer and retargeting errors against the truth."""

from __future__ import annotations

import click

from .evaluate import identity_options, load_inputs, model_options
from .options import OUT_DIR, common_options, say, threads_option


@click.command("evaluate-cross")
@identity_options
@model_options("CSWL, N", bases=True)
@click.option("--out-dir", required=True, type=OUT_DIR, help="Output folder (the model's evaluate-model folder).")
@threads_option()
@common_options
def command(identities, hexmesh, embedding, capture, test, meta, weights, mapping, mapping_meta, expressions,
            transfer_truth, retarget_truth, model_spec, model_meta, model_bases, out_dir, threads, device, seed,
            progress):  # fmt: skip
    """Score a multi-identity model's style transfer and retargeting against the synthetic truth (what
    `physface evaluate-model --cross` adds to its test errors), for `physface evaluate-report`.

    Writes cross.json (name, identities, cross: a row per scored pair of --transfer-truth / --retarget-truth, with
    its baselines; held-out identities among --identity as retargeting sources and transfer targets). It
    reconstructs the pairs' frames alone, not the test sequences, so it runs beside `physface evaluate-model
    --no-cross`, which writes the rest of the model's evaluation into the same folder; evaluate-report reads both.

    Example:

    \b
        args=(); for i in id0 id1 id2; do r=results/$i; args+=(--identity $i \\
            --hexmesh $r/voxelize/hexmesh.npz --embedding $r/voxelize/embedding.npz \\
            --capture $r/capture/train.npz --meta $r/capture/meta.npz \\
            --weights $r/project_blendshapes/weights.npz --mapping $r/pretrain_mapping/mapping.pt \\
            --mapping-meta $r/pretrain_mapping/mapping.json \\
            --test $r/capture/test.npz --expressions $r/capture/expressions.npz \\
            --transfer-truth $i=results/$i/truth/transfer.npz --retarget-truth $i=results/$i/truth/retarget.npz); done
        physface evaluate-cross "${args[@]}" --model CSWL=results/all/train_actuation/CSWL/model.pt \\
            --model-meta results/all/train_actuation/CSWL/model.json --out-dir results/all/evaluate/models/CSWL
    """
    import torch

    from ..evaluate import evaluate_cross, save_model_cross
    from .evaluate import parse_model

    name, model = parse_model(model_spec)
    if not transfer_truth and not retarget_truth:
        raise click.UsageError("give the truth to score against: --transfer-truth and/or --retarget-truth")
    torch.set_num_threads(threads)
    data, truth, rigs = load_inputs(identities, hexmesh, embedding, capture, test, meta, weights, mapping,
                                    mapping_meta, expressions, transfer_truth, retarget_truth)  # fmt: skip
    result = evaluate_cross(name, model, model_meta, data, truth, rigs=rigs, bases_path=model_bases, device=device)
    save_model_cross(result, out_dir)
    say(f"{name}: {len(result['cross'])} cross-identity rows")

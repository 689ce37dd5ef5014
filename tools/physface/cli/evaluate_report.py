"""``physface evaluate-report``: Table 1 and the figures from per-model evaluations."""

from __future__ import annotations

import click

from .evaluate import tsne_option
from .options import OUT_DIR, check_per_identity, common_options


@click.command("evaluate-report")
@click.option("--identity", "identities", multiple=True, required=True, help="Training identity (repeat).")
@click.option("--weights", multiple=True, required=True,
              help="project_blendshapes/weights.npz per identity (the linear rig's test residuals).")  # fmt: skip
@click.option("--model-results", multiple=True, required=True, metavar="DIR",
              help="An evaluate-model output folder (repeat, in table order).")  # fmt: skip
@tsne_option
@click.option("--out-dir", required=True, type=OUT_DIR, help="Output folder.")
@common_options(device=False)
def command(identities, weights, model_results, tsne_points, out_dir, seed, progress):
    """Gather per-model evaluations into Table 1 (with the linear blendshape rig), errors.npz, scatter.png,
    tsne.png, disentanglement.json and cross_identity.csv (as `physface evaluate` writes them). Each folder's
    codes.{npz,json} (evaluate-codes) and cross.json (evaluate-cross) are read with its evaluation; a model's
    T-SNE panel is made here (of --tsne-points codes) only where its folder has none.

    Example:

    \b
        args=(); for i in id0 id1 id2; do args+=(--identity $i --weights results/$i/project_blendshapes/weights.npz)
        done
        physface evaluate-report "${args[@]}" --model-results results/all/evaluate/models/CSWL \\
            --out-dir results/all/evaluate/main
    """
    from ..evaluate import load_model_evaluation, write_report
    from ..io import load_npz

    check_per_identity(identities, weights=weights)
    rig = {n: load_npz(w, required=("test_residual_mm",))["test_residual_mm"] for n, w in zip(identities, weights)}
    results = [load_model_evaluation(d) for d in model_results]
    write_report(results, rig, out_dir, seed=seed, tsne_points=tsne_points)

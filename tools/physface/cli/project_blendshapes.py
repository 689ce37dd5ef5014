"""``physface project-blendshapes``: per-frame blendweights of the performances in the identity's own basis."""

from __future__ import annotations

import json
import logging
from contextlib import ExitStack

import click

from .options import IN_FILE, OUT_FILE, common_options, config_option, say

log = logging.getLogger("physface.project_blendshapes")


@click.command("project-blendshapes")
@click.option("--face", required=True, type=IN_FILE, help="capture/face.npz (the neutral).")
@click.option(
    "--expressions", required=True, type=IN_FILE, help="capture/expressions.npz (K expressions)."
)
@click.option("--train", required=True, type=IN_FILE, help="capture/train.npz (frames).")
@click.option(
    "--test",
    type=IN_FILE,
    default=None,
    help="capture/test.npz (held-out frames); without it only the train split is projected (test_* absent).",
)
@click.option(
    "--meta",
    type=IN_FILE,
    default=None,
    help="capture/meta.npz: its expression_names are checked against K and copied into the output.",
)
@click.option("--out-weights", required=True, type=OUT_FILE, help="Output weights.npz.")
@click.option("--out-report", type=OUT_FILE, default=None, help="Optional report.json.")
@click.option("--config", "config_json", default=None, help="ProjectConfig fields as a JSON object.")
@common_options(device=False, seed=False)
def command(face, expressions, train, test, meta, out_weights, out_report, config_json, progress):
    """Project every train (and test) frame onto the identity's K static expressions (paper section 4.1).

    Per frame, the blendweights in [0, 1] that best reproduce the frame's face vertices from the neutral plus
    the weighted expression deltas (bounded least squares, all frames solved together), optionally with a
    temporal-smoothness term between consecutive frames of a sequence. Also reports the fit residual per
    frame and the linear-blendshape-rig error of each split [mm]. Nothing is written unless every input is
    consistent. Each split is projected on its own: the train split's arrays are the same with or without
    --test (the workflow projects the train split alone for the training, before the test frames exist).

    Example:

    \b
        physface project-blendshapes --face results/id0/capture/face.npz \\
            --expressions results/id0/capture/expressions.npz --train results/id0/capture/train.npz \\
            --test results/id0/capture/test.npz --out-weights results/id0/project_blendshapes/weights.npz
    """
    from ..blendshapes import ProjectConfig, project_capture
    from ..io import atomic_path, check_same_scale, load_npz, save_npz

    try:
        config = ProjectConfig.from_dict(config_option(config_json))
    except (ValueError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc

    paths = {"face": face, "expressions": expressions, "train": train, "test": test, "meta": meta}
    face_d = load_npz(face, required=("vertices",))
    expr_d = load_npz(expressions, required=("face",))
    splits = {s: load_npz(paths[s], required=("face", "sequence")) for s in ("train", "test") if paths[s]}
    names = load_npz(meta, required=("expression_names",))["expression_names"] if meta else None
    neutral = face_d["vertices"]
    check_same_scale(expressions, expr_d["face"], face, neutral, what="the expressions")
    for s in splits:
        check_same_scale(paths[s], splits[s]["face"], face, neutral, what="the captured faces")
    arrays, report = project_capture(face_d, expr_d, splits, config, names=names, paths=paths)

    with ExitStack() as stack:
        if out_report:
            tmp = stack.enter_context(atomic_path(out_report, suffix=".json"))
            tmp.write_text(json.dumps(report, indent=2) + "\n")
        save_npz(out_weights, arrays)
    for s in splits:
        r = report["splits"][s]
        log.info("%s: %d frames, rig error %.4f mm (max frame %.4f mm), %d iterations",
                 s, r["n_frames"], r["rig_error_mm"], r["max_residual_mm"], r["iterations"])  # fmt: skip
    errors = ", ".join(f"{s} {report['splits'][s]['rig_error_mm']:.4f} mm" for s in splits)
    say(f"rig error {errors} -> {out_weights}")

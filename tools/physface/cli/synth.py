"""``physface synth``: one synthetic identity's capture (and its ground truth) from a seed, no download."""

from __future__ import annotations

import logging

import click

from .options import OUT_DIR, common_options, config_option, threads_option

log = logging.getLogger("physface.synth")


@click.command("synth")
@click.option("--identity", required=True, help="Identity name, one of the config's identities (e.g. id0).")
@click.option("--config", "config_json", default=None, help="The synth section (SynthConfig fields) as JSON.")
@click.option(
    "--out-capture",
    required=True,
    type=OUT_DIR,
    help="Capture folder (results/{identity}/capture): the files of data_layout.md's capture format.",
)
@click.option(
    "--out-truth",
    required=True,
    type=OUT_DIR,
    help="Ground-truth folder (results/{identity}/truth): read by evaluation only.",
)
@click.option(
    "--part",
    type=click.Choice(("all", "train", "test")),  # physface.synth.PARTS (not imported here: --help stays quick)
    default="all",
    show_default=True,
    help="What to make: all; train (every capture file but test.npz, and the truth of the expressions and train "
    "frames); test (capture/test.npz and the truth test.npz, transfer.npz, retarget.npz). The two parts together "
    "are the whole identity, the same arrays as all.",
)
@threads_option()
@common_options(device=False, seed=False)
def command(identity, config_json, out_capture, out_truth, part, threads, progress):
    """Generate one synthetic identity: neutral meshes, K expressions and performances, simulated.

    The identity is a smooth deformation of a procedural template (or, with the config's template {"source":
    "ict", ...}, of an ICT-FaceKit head with ArtiSynth's bones fitted into it); its expressions are simulated with
    the project's shape-targeting solver from ground-truth muscle actuations and an identity-specific style.
    Everything is deterministic in the config's seed and the identity's name (--seed is not used: the data
    set's seed is part of the config). Every file is computed first and written at the end, atomically.

    --part train and --part test split the work in two jobs: the workflow makes the test frames and the
    cross-identity truth (read by evaluation only) beside the training, which needs the train part alone.

    Example:

    \b
        physface synth --identity id0 --config '{"seed": 0}' \\
            --out-capture results/id0/capture --out-truth results/id0/truth
        physface synth --identity id0 --config '{"seed": 0}' --part test \\
            --out-capture results/id0/capture --out-truth results/id0/truth
    """
    import torch

    from ..synth import SynthConfig, generate_identity

    torch.set_num_threads(threads)
    values = config_option(config_json)
    try:
        cfg = SynthConfig.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc
    if identity not in cfg.all_identities:
        raise click.BadParameter(f"unknown identity {identity!r}; the config names {cfg.all_identities}",
                                 param_hint="--identity")  # fmt: skip
    out = generate_identity(cfg, identity, progress=progress, part=part)
    paths = out.write(out_capture, out_truth)
    log.info("%s (%s): wrote %d files (%d hexes, %.1f s)", identity, part, len(paths), out.stats["n_hexes"],
             out.stats["seconds_total"])  # fmt: skip

"""``physface train-actuation``: the multi-identity actuation model (one cross-identity stage)."""

from __future__ import annotations

import logging

import click

from .options import IN_FILE, OUT_FILE, check_per_identity, common_options, config_option, threads_option

log = logging.getLogger("physface.train")

PER_IDENTITY = ("hexmesh", "embedding", "capture", "meta", "weights", "mapping", "mapping_meta")


@click.command("train-actuation")
@click.option("--identity", "identities", multiple=True, required=True, help="Identity name (repeat per identity).")
@click.option(
    "--hexmesh", multiple=True, required=True, type=IN_FILE, help="hexmesh.npz per identity."
)
@click.option(
    "--embedding", multiple=True, required=True, type=IN_FILE, help="embedding.npz per identity."
)
@click.option(
    "--capture", multiple=True, required=True, type=IN_FILE, help="capture/train.npz per identity."
)
@click.option(
    "--meta", multiple=True, required=True, type=IN_FILE, help="capture/meta.npz per identity."
)
@click.option(
    "--weights",
    multiple=True,
    required=True,
    type=IN_FILE,
    help="project_blendshapes/train_weights.npz (or weights.npz) per identity: its train_weights.",
)
@click.option(
    "--mapping", multiple=True, required=True, type=IN_FILE, help="mapping.pt per identity."
)
@click.option(
    "--mapping-meta", multiple=True, required=True, type=IN_FILE, help="mapping.json per identity."
)
@click.option("--lattice-fit", multiple=True, type=IN_FILE,
              help="fit_lattice/lattice_fit.npz per identity (the physics-informed start, fit_steps > 0).")
@click.option("--expressions", multiple=True, type=IN_FILE,
              help="capture/expressions.npz per identity (the actuation basis, expression_basis).")
@click.option("--config", "config_json", default=None, help="train_actuation settings (TrainConfig fields) as JSON.")
@click.option("--out-model", required=True, type=OUT_FILE, help="Output model.pt (state_dict).")
@click.option("--out-meta", required=True, type=OUT_FILE, help="Output model.json sidecar.")
@click.option("--out-log", required=True, type=OUT_FILE, help="Output train_log.json (per step).")
@click.option("--out-curve", type=OUT_FILE, default=None,
              help="Optional train_curve.png (training and validation error against step).")
@click.option("--out-bases", type=OUT_FILE, default=None,
              help="Optional bases.npz: the training styles' actuation bases (expression_basis), for inference.")
@click.option("--checkpoint", required=True, type=OUT_FILE, help="Checkpoint file (resumed from).")
@click.option("--resume/--no-resume", default=True, show_default=True, help="Continue from --checkpoint if present.")
@click.option("--init-model", type=IN_FILE, default=None,
              help="Start from this trained model.pt (fine-tuning, e.g. with contact) instead of a fresh one.")
@click.option("--init-meta", type=IN_FILE, default=None, help="Its model.json.")
@threads_option()
@common_options
def command(identities, hexmesh, embedding, capture, meta, weights, mapping, mapping_meta, lattice_fit, expressions,
            config_json, out_model, out_meta, out_log, out_curve, out_bases, checkpoint, resume, init_model, init_meta,
            threads, device, seed, progress):  # fmt: skip
    """Train the expression/style actuation model on several identities at once.

    --seed sets the seed of initialization and frame sampling (it overrides a seed in --config).

    Per-identity options are repeated once per --identity, in the same order. Checkpoints are written every
    checkpoint_every steps; a killed run started again with the same arguments resumes from the last one and
    ends as the uninterrupted run would.

    The last val_sequences performance sequences of every identity's training capture are held out: every
    val_every steps they are simulated, training stops early when the validation error stops falling, and the
    model written is the best one by validation error. With fit_steps > 0 (and --lattice-fit per identity) the
    actuation network is first regressed onto the actuations that reproduce the fitted lattices (no simulation),
    then trained end to end. With expression_basis (and --expressions per identity) the actuation is the
    identity's actuation basis, inverted from its static expressions and blended by the blendweights, plus what
    the network learns. The test frames are never read.

    Fine-tuning with differentiable collision (the paper's Fig. 16): --init-model/--init-meta of a trained model
    and a config with "contact" (ContactConfig fields) solve every training frame with IPC on the lips and
    back-propagate through the contact-augmented equilibrium.

    Example:

    \b
        args=(); for i in id0 id1 id2; do r=results/$i; args+=(--identity $i \\
            --hexmesh $r/voxelize/hexmesh.npz --embedding $r/voxelize/embedding.npz \\
            --capture $r/capture/train.npz --meta $r/capture/meta.npz \\
            --weights $r/project_blendshapes/train_weights.npz --mapping $r/pretrain_mapping/mapping.pt \\
            --mapping-meta $r/pretrain_mapping/mapping.json \\
            --lattice-fit $r/fit_lattice/lattice_fit.npz --expressions $r/capture/expressions.npz); done
        m=results/all/train_actuation/CSWL
        physface train-actuation "${args[@]}" --config '{"fit_steps": 1000, "expression_basis": true}' \\
            --out-model $m/model.pt --out-meta $m/model.json --out-log $m/train_log.json \\
            --out-curve $m/train_curve.png --out-bases $m/bases.npz --checkpoint $m/checkpoint.pt
    """
    import torch

    from ..train import TrainConfig, TrainingDiverged, load_identity, run_training

    torch.set_num_threads(threads)
    lists = dict(zip(PER_IDENTITY, (hexmesh, embedding, capture, meta, weights, mapping, mapping_meta)))
    check_per_identity(identities, **lists)
    try:
        cfg = TrainConfig.from_dict({**config_option(config_json), "seed": seed})
    except (ValueError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc
    if (init_model is None) != (init_meta is None):
        raise click.BadParameter("give both or neither", param_hint="--init-model/--init-meta")
    if init_model is not None and cfg.fit_steps and cfg.switches["physics"]:
        raise click.BadParameter("a training from a trained model starts end to end: set fit_steps to 0",
                                 param_hint="--config")  # fmt: skip
    if lattice_fit:
        check_per_identity(identities, lattice_fit=lattice_fit)
    elif cfg.fit_steps and cfg.switches["physics"]:
        raise click.BadParameter(f"fit_steps = {cfg.fit_steps} needs a fitted lattice per identity",
                                 param_hint="--lattice-fit")  # fmt: skip
    if expressions:
        check_per_identity(identities, expressions=expressions)
    elif cfg.expression_basis and cfg.switches["physics"]:
        raise click.BadParameter("expression_basis needs the static expressions per identity",
                                 param_hint="--expressions")  # fmt: skip
    fits = list(lattice_fit) or [None] * len(identities)
    exprs = list(expressions) if cfg.expression_basis else [None] * len(identities)
    data = [load_identity(name, **{k: v[i] for k, v in lists.items()}, lattice_fit=fits[i], expressions=exprs[i])
            for i, name in enumerate(identities)]  # fmt: skip
    try:
        run_training(data, cfg, device=device, out_model=out_model, out_meta=out_meta, out_log=out_log,
                     checkpoint=checkpoint, resume=resume, progress=progress, init_model=init_model,
                     init_meta=init_meta, out_curve=out_curve, out_bases=out_bases)  # fmt: skip
    except TrainingDiverged as exc:
        raise click.ClickException(str(exc)) from exc

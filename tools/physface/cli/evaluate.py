"""``physface evaluate``: Table 1, the single- vs multi-identity scatter, T-SNE and style scores."""

from __future__ import annotations

import click

from .options import IN_FILE, OUT_DIR, check_per_identity, common_options, threads_option

PER_IDENTITY = ("hexmesh", "embedding", "capture", "test", "meta", "weights", "mapping", "mapping_meta")


def load_inputs(identities, hexmesh, embedding, capture, test, meta, weights, mapping, mapping_meta, expressions,
                transfer_truth, retarget_truth):  # fmt: skip
    """The evaluation inputs from the per-identity options: (identities dict, truth dict, rigs dict)."""
    from ..io import InputError, load_npz
    from ..train import load_identity

    lists = dict(zip(PER_IDENTITY, (hexmesh, embedding, capture, test, meta, weights, mapping, mapping_meta)))
    check_per_identity(identities, **lists)
    if expressions:
        check_per_identity(identities, expressions=expressions)
    data = {}
    for i, name in enumerate(identities):
        paths = {k: v[i] for k, v in lists.items()}
        test_path = paths.pop("test")
        d = load_identity(name, **paths, expressions=expressions[i] if expressions else None)
        data[name] = (
            d,
            load_npz(test_path, required=("face", "mandible")),
            load_npz(paths["weights"], required=("test_weights", "test_residual_mm", "train_weights")),
        )
    rigs = {}
    for name, path in zip(identities if expressions else (), expressions):
        e = load_npz(path, required=("face",))
        d = data[name][0]
        neutral = d.embedding["face"].matrix(d.hexmesh.hexes, d.hexmesh.n_nodes) @ d.hexmesh.nodes
        if e["face"].ndim != 3 or e["face"].shape[1:] != neutral.shape:
            raise InputError(path, f"face has shape {e['face'].shape}, expected (K, {len(neutral)}, 3)")
        rigs[name] = (neutral, e["face"])
    cross = {}
    for task, given in (("transfer", transfer_truth), ("retarget", retarget_truth)):
        for item in given:
            name, sep, path = item.partition("=")
            if not sep or name not in data:
                raise click.BadParameter(f"{item!r}: expected NAME=FILE with NAME one of {list(identities)}",
                                         param_hint=f"--{task}-truth")  # fmt: skip
            t = load_npz(path, required=("sources", "face"))
            V = len(data[name][1]["face"][0])
            if t["face"].ndim != 4 or t["face"].shape[0] != len(t["sources"]) or t["face"].shape[2:] != (V, 3):
                raise InputError(path, f"face has shape {t['face'].shape}, expected (sources, T, {V}, 3)")
            cross.setdefault(task, {})[name] = t
    return data, cross, rigs


def identity_options(func):
    """The per-identity input options shared by evaluate and evaluate-model."""
    opts = [
        click.option("--identity", "identities", multiple=True, required=True,
                     help="Identity (repeat): the models' training identities and, for the cross-identity scores, "
                          "held-out ones (retargeting sources, transfer targets driven through their own lattice "
                          "and mapping)."),
        click.option("--hexmesh", multiple=True, required=True, help="hexmesh.npz per identity."),
        click.option("--embedding", multiple=True, required=True, help="embedding.npz per identity."),
        click.option("--capture", multiple=True, required=True, help="capture/train.npz per identity."),
        click.option("--test", multiple=True, required=True, help="capture/test.npz per identity."),
        click.option("--meta", multiple=True, required=True, help="capture/meta.npz per identity."),
        click.option("--weights", multiple=True, required=True, help="project_blendshapes/weights.npz per identity."),
        click.option("--mapping", multiple=True, required=True, help="mapping.pt per identity."),
        click.option("--mapping-meta", multiple=True, required=True, help="mapping.json per identity."),
        click.option("--expressions", multiple=True,
                     help="capture/expressions.npz per identity (the actuation bases of a model trained with "
                          "expression_basis; the linear rig of the retargeting baseline)."),
        click.option("--transfer-truth", multiple=True, metavar="NAME=FILE",
                     help="Style-transfer truth (synthetic identities' transfer.npz) of identity NAME (repeat)."),
        click.option("--retarget-truth", multiple=True, metavar="NAME=FILE",
                     help="Retargeting truth (synthetic identities' retarget.npz) of identity NAME (repeat)."),
    ]  # fmt: skip
    for opt in reversed(opts):
        func = opt(func)
    return func


def model_options(example: str, bases: bool = False):
    """``--model NAME=model.pt`` (one model, parsed by :func:`parse_model`) and ``--model-meta`` of evaluate-model,
    evaluate-codes and evaluate-cross (with ``bases``, ``--model-bases`` too); ``example``: model names for the
    help."""

    def wrap(func):
        if bases:
            func = click.option("--model-bases", type=IN_FILE, default=None,
                                help="Its bases.npz (the training styles' actuation bases, which drive a held-out "
                                     "identity) [beside the model].")(func)  # fmt: skip
        func = click.option("--model-meta", required=True, type=IN_FILE,
                            help="Its model.json.")(func)  # fmt: skip
        return click.option("--model", "model_spec", required=True,
                            help=f"NAME=model.pt: the model's name in the tables (e.g. {example}) and its file, as "
                                 "evaluate.")(func)  # fmt: skip

    return wrap


def tsne_option(func):
    """``--tsne-points``: the codes in a model's T-SNE panel."""
    from ..evaluate import TSNE_POINTS

    return click.option("--tsne-points", type=click.IntRange(min=0), default=TSNE_POINTS,
                        help="Codes in a model's T-SNE panel, an equal sample of every style (0: every code); the "
                             "style scores use every code.")(func)  # fmt: skip


def parse_model(spec: str) -> tuple[str, str]:
    """(name, path) of a ``--model NAME=model.pt``; the file must exist."""
    from pathlib import Path

    name, sep, path = spec.partition("=")
    if not sep or not name or not path:
        raise click.BadParameter(f"{spec!r}: give NAME=model.pt (e.g. CSWL=results/all/train_actuation/CSWL/model.pt)",
                                 param_hint="--model")  # fmt: skip
    if not Path(path).is_file():
        raise click.BadParameter(f"{path}: file not found", param_hint="--model")
    return name, path


@click.command("evaluate")
@identity_options
@click.option("--model", "models", multiple=True, required=True, help="NAME=model.pt (repeat per trained model).")
@click.option("--model-meta", "model_metas", multiple=True, required=True, help="model.json, same order as --model.")
@tsne_option
@click.option("--out-dir", required=True, type=OUT_DIR, help="Output folder.")
@threads_option()
@common_options
def command(identities, hexmesh, embedding, capture, test, meta, weights, mapping, mapping_meta, models, model_metas,
            expressions, transfer_truth, retarget_truth, tsne_points, out_dir, threads, device, seed,
            progress):  # fmt: skip
    """Evaluate every trained model on the held-out test sequences of the training identities.

    Writes table1.csv / table1.md (mean per-vertex error in mm, with the linear blendshape rig), errors.npz
    (per-frame errors), scatter.png (single vs multi identity), tsne.png, disentanglement.json and
    cross_identity.csv: style-transfer and retargeting errors against --transfer-truth / --retarget-truth
    (synthetic identities only; with --expressions also the linear rig's retargeting error). An --identity the
    models were not trained on (held out) is scored as a retargeting source onto training identities and as a
    transfer target in a training identity's style (its own lattice, mapping and expressions; the styles' bases
    from the bases.npz beside each model); it is left out of the rig row.

    Example:

    \b
        args=(); for i in id0 id1 id2; do r=results/$i; args+=(--identity $i \\
            --hexmesh $r/voxelize/hexmesh.npz --embedding $r/voxelize/embedding.npz \\
            --capture $r/capture/train.npz --meta $r/capture/meta.npz \\
            --weights $r/project_blendshapes/weights.npz --mapping $r/pretrain_mapping/mapping.pt \\
            --mapping-meta $r/pretrain_mapping/mapping.json \\
            --test $r/capture/test.npz --expressions $r/capture/expressions.npz); done
        physface evaluate "${args[@]}" --model CSWL=results/all/train_actuation/CSWL/model.pt \\
            --model-meta results/all/train_actuation/CSWL/model.json --out-dir results/all/evaluate/main
    """
    import torch

    from ..evaluate import run_evaluation

    torch.set_num_threads(threads)

    data, cross, rigs = load_inputs(identities, hexmesh, embedding, capture, test, meta, weights, mapping,
                                    mapping_meta, expressions, transfer_truth, retarget_truth)  # fmt: skip
    if len(models) != len(model_metas):
        raise click.BadParameter("give one --model-meta per --model", param_hint="--model-meta")
    parsed = [(*parse_model(m), mm) for m, mm in zip(models, model_metas)]
    run_evaluation(parsed, data, out_dir, device=device, seed=seed, progress=progress, truth=cross, rigs=rigs,
                   tsne_points=tsne_points)  # fmt: skip

"""``physface pretrain-mapping``: the per-identity map phi from material space to canonical space (Eq. 2)."""

from __future__ import annotations

import json
import logging
from contextlib import ExitStack

import click

from .options import IN_FILE, OUT_FILE, common_options, config_option, say, threads_option

log = logging.getLogger("physface.pretrain_mapping")


@click.command("pretrain-mapping")
@click.option("--face", required=True, type=IN_FILE, help="capture/face.npz (neutral face).")
@click.option("--skull", type=IN_FILE, default=None, help="capture/skull.npz (optional).")
@click.option("--mandible", type=IN_FILE, default=None, help="capture/mandible.npz (optional).")
@click.option(
    "--template",
    required=True,
    type=IN_FILE,
    help="capture/template.npz: face_vertices (and skull_vertices, mandible_vertices) of the canonical space.",
)
@click.option("--out-model", required=True, type=OUT_FILE, help="Output mapping.pt (state_dict).")
@click.option("--out-meta", required=True, type=OUT_FILE, help="Output mapping.json (sidecar).")
@click.option("--out-report", required=True, type=OUT_FILE, help="Output mapping_report.json.")
@click.option("--config", "config_json", default=None, help="MappingConfig fields as a JSON object.")
@threads_option()
@common_options
def command(face, skull, mandible, template, out_model, out_meta, out_report, config_json, threads, device, seed,
            progress):  # fmt: skip
    """Pre-train the mapping phi(x) = x + MLP(x) from the identity's neutral meshes to the template (Eq. 2).

    Supervised by the face and bone vertices (topological correspondence) plus an elastic term
    min_R ||grad phi - R|| on points sampled in the soft tissue (inside the face, outside the bones; without
    bones, within a shell under the skin). Reports the correspondence error [mm], the elastic residual and the
    fraction of folded samples (det grad phi <= 0). Nothing is written unless training succeeds.

    Example:

    \b
        physface pretrain-mapping --face results/id0/capture/face.npz --skull results/id0/capture/skull.npz \\
            --mandible results/id0/capture/mandible.npz --template results/id0/capture/template.npz \\
            --out-model results/id0/pretrain_mapping/mapping.pt --out-meta results/id0/pretrain_mapping/mapping.json \\
            --out-report results/id0/pretrain_mapping/mapping_report.json
    """
    import torch

    from ..io import InputError, atomic_path, check_same_scale, load_npz, load_surface
    from ..mapping import BONES, MappingConfig, fit_mapping

    try:
        config = MappingConfig.from_dict(config_option(config_json))
    except (ValueError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc

    paths = {"face": face, "skull": skull, "mandible": mandible, "template": template}
    surfaces = {n: load_surface(p) for n, p in paths.items() if n != "template" and p is not None}
    tdata = load_npz(template, required=("face_vertices",))
    tpl = {}
    for n in surfaces:
        key = f"{n}_vertices"
        if key not in tdata:
            raise InputError(template, f"has no {key}, but --{n} was given")
        tpl[n] = tdata[key]
        check_same_scale(paths[n], surfaces[n][0], template, tpl[n], what=f"the {n}")
    if not any(b in surfaces for b in BONES):
        log.info("no bones given: elastic samples inside the face within %g mm of the skin",
                 config.boneless_shell_depth_mm)  # fmt: skip
    torch.set_num_threads(threads)
    phi, meta, report = fit_mapping(surfaces, tpl, config, seed=seed, device=device, progress=progress, paths=paths)
    meta["inputs"] = {n: str(p) for n, p in paths.items() if p is not None}

    with ExitStack() as stack:
        tmp_model = stack.enter_context(atomic_path(out_model, suffix=".pt"))
        tmp_meta = stack.enter_context(atomic_path(out_meta, suffix=".json"))
        tmp_rep = stack.enter_context(atomic_path(out_report, suffix=".json"))
        torch.save({k: v.detach().cpu() for k, v in phi.state_dict().items()}, tmp_model)
        tmp_meta.write_text(json.dumps(meta, indent=2) + "\n")
        tmp_rep.write_text(json.dumps(report, indent=2) + "\n")
    bone = report["bone_error_mm"]
    say(
        f"face error {report['face_error_mm']['mean']:.4f} mm mean / {report['face_error_mm']['max']:.4f} max"
        + (f", bone {bone['mean']:.4f} / {bone['max']:.4f}" if bone else "")
        + f", elastic {report['elastic_residual_mean']:.4g}, folds {report['fold_fraction']:.3g}, "
        f"{report['seconds']:.1f} s -> {out_model}"
    )

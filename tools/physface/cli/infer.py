"""``physface infer``: drive a trained model for an identity, with contact and physical effects."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import click
import numpy as np

from .options import IN_FILE, OUT_DIR, common_options, config_option, threads_option

log = logging.getLogger("physface.infer")


@click.command("infer")
@click.option("--model", required=True, type=IN_FILE, help="Trained model.pt.")
@click.option("--model-meta", required=True, type=IN_FILE, help="Its model.json.")
@click.option("--model-bases", type=IN_FILE, default=None,
              help="The model's bases.npz (the training styles' actuation bases) [beside --model].")
@click.option("--identity", required=True, help="Name of the identity whose geometry and jaw frame are driven.")
@click.option("--hexmesh", required=True, type=IN_FILE, help="The identity's hexmesh.npz.")
@click.option("--embedding", required=True, type=IN_FILE, help="The identity's embedding.npz.")
@click.option("--meta", required=True, type=IN_FILE, help="The identity's capture/meta.npz.")
@click.option("--mapping", required=True, type=IN_FILE, help="The identity's mapping.pt.")
@click.option("--mapping-meta", required=True, type=IN_FILE, help="The identity's mapping.json.")
@click.option("--expressions", type=IN_FILE, default=None,
              help="The identity's expressions.npz: its actuation basis (a model trained with expression_basis).")
@click.option("--style", required=True, help="A training identity's style, or a blend 'a:0.3,b:0.7'.")
@click.option(
    "--weights",
    required=True,
    type=IN_FILE,
    help="Blendweights: a weights.npz of any identity (retargeting) or an npz with 'weights' (T,K).",
)
@click.option("--weights-key", default=None, help="Key of the blendweights in --weights [test_weights/weights].")
@click.option("--frames", type=click.IntRange(min=1), default=None, help="Use the first N frames only [all].")
@click.option("--reference", type=IN_FILE, default=None,
              help="Captured faces to compare with (an npz with 'face' (T,V,3), e.g. capture/test.npz).")
@click.option("--ipc/--no-ipc", default=True, show_default=True, help="Contact-aware solve on the lips.")
@click.option("--friction", type=float, default=None, help="Lip friction coefficient (overrides the config).")
@click.option("--paralysis", default=None, help="Region (left/right/upper/lower) or an npz with 'vertices'.")
@click.option(
    "--osteotomy-scale",
    type=float,
    default=None,
    help="Osteotomy: scale the mandible about its hinge (meta jaw_origin) and replay the same actuations.",
)
@click.option(
    "--jaw-close-deg",
    type=float,
    default=None,
    help="Press the lips: close the mandible this many degrees about its hinge beyond the model's jaw, every frame.",
)
@click.option("--allow-unconverged", is_flag=True, default=None,
              help="Keep IPC frames that miss the contact tolerance, recorded as unconverged (default: stop).")
@click.option("--config", "config_json", default=None, help="infer settings (InferConfig fields) as JSON.")
@click.option("--fps", type=float, default=30.0, show_default=True, help="Frame rate written to the exports.")
@click.option("--mandible", type=IN_FILE, default=None,
              help="The identity's mandible mesh (capture/mandible.npz, or OBJ/PLY): the bone in anim.usdc, moved "
                   "by the model's jaw.")  # fmt: skip
@click.option("--out-dir", required=True, type=OUT_DIR, help="Output folder.")
@threads_option()
@common_options(seed=False)
def command(model, model_meta, model_bases, identity, hexmesh, embedding, meta, mapping, mapping_meta, expressions,
            style, weights, weights_key, frames, reference, ipc, friction, paralysis, osteotomy_scale, jaw_close_deg,
            allow_unconverged, config_json, fps, mandible, out_dir, threads, device, progress):  # fmt: skip
    """Animate an identity with a trained model: its geometry, a (blended) style, any blendweight sequence.

    Writes anim.npz (with --ipc the contact-aware result; anim_noipc.npz beside it), an OBJ sequence,
    an OpenEXR vertex-animation texture anim.exr (+ .json), a USD point cache anim.usdc (the face and the
    mandible's motion, mm), strip.png and report.json (per-frame solver stats,
    frames whose face surface intersects with and without contact, and where).

    Example:

    \b
        physface infer --model results/all/train_actuation/CSWL/model.pt \\
            --model-meta results/all/train_actuation/CSWL/model.json --identity id0 \\
            --hexmesh results/id0/voxelize/hexmesh.npz --embedding results/id0/voxelize/embedding.npz \\
            --meta results/id0/capture/meta.npz --mapping results/id0/pretrain_mapping/mapping.pt \\
            --mapping-meta results/id0/pretrain_mapping/mapping.json \\
            --expressions results/id0/capture/expressions.npz --style id1 \\
            --weights results/id0/project_blendshapes/weights.npz --out-dir results/id0/infer/transfer_id1

    With a model trained with expression_basis, --expressions is required (the identity's own actuation basis)
    and a style other than the identity's own brings that style's basis from the model's bases.npz.
    """
    import torch

    from ..infer import InferConfig, animate, load_target, load_weights, parse_style, region_mask
    from ..io import InputError, load_npz, load_surface
    from ..sim import ConvergenceError
    from ..train import Inference, load_model_meta

    torch.set_num_threads(threads)
    try:
        values = config_option(config_json)
        if friction is not None:
            values["contact"] = {**(values.get("contact") or {}), "friction": friction}
        if allow_unconverged:
            values["allow_unconverged"] = True
        cfg = InferConfig.from_dict(values)
        blend = parse_style(style)
    except (ValueError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config/--style") from exc
    model_json = load_model_meta(model_meta)
    K = model_json["network"]["n_expressions"]
    if model_json["config"].get("expression_basis") and expressions is None:
        raise click.BadParameter(f"{model_meta} was trained with expression_basis: give the identity's "
                                 "expressions.npz (its actuation basis)", param_hint="--expressions")  # fmt: skip
    target, lip_mask, meta_arrays = load_target(identity, hexmesh, embedding, meta, mapping, mapping_meta, K,
                                                expressions)  # fmt: skip
    w = load_weights(weights, weights_key, K)
    bone = None
    if mandible is not None:
        bone = load_surface(mandible)
        if osteotomy_scale is not None and "jaw_origin" in meta_arrays:  # the reshaped bone the face followed
            from ..infer import scale_mandible

            bone = (scale_mandible(bone[0], osteotomy_scale, np.asarray(meta_arrays["jaw_origin"])), bone[1])
    if frames is not None:
        w = w[:frames]
    ref = None
    if reference is not None:
        ref = load_npz(reference, required=("face",))["face"]
        V = len(target.embedding["face"].hex)
        if ref.ndim != 3 or ref.shape[1:] != (V, 3) or len(ref) < len(w):
            raise InputError(reference, f"face must be (T>={len(w)},{V},3) to match the weights and the identity, "
                                        f"got {ref.shape}")  # fmt: skip
        ref = ref[: len(w)]
    run = {"identity": identity, "style": blend, "weights": str(weights), "weights_key": weights_key,
           "frames": len(w), "ipc": bool(ipc), "friction": friction, "paralysis": paralysis,
           "osteotomy_scale": osteotomy_scale, "jaw_close_deg": jaw_close_deg}  # fmt: skip
    inf = Inference(model, model_meta, target, device=device, bases_path=model_bases)
    if osteotomy_scale is not None:
        from ..infer import apply_osteotomy

        if "jaw_origin" not in meta_arrays:
            raise InputError(meta, "holds no jaw_origin, needed to scale the mandible about its hinge")
        try:
            run["osteotomy_shift_mm"] = apply_osteotomy(inf, osteotomy_scale, meta_arrays["jaw_origin"])
            run["osteotomy_about"] = np.asarray(meta_arrays["jaw_origin"], float).tolist()
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--osteotomy-scale") from exc
    try:
        code = inf.style_code(blend)
        if inf.ids[0].basis is not None:  # the (blended) style's actuation and jaw bases, and its mixing
            inf.ids[0].basis, inf.ids[0].jaw_basis = inf.styled_basis(0, blend)
            inf.ids[0].kernel = inf.styled_mixing(0, blend) or inf.ids[0].kernel
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--style") from exc
    para = None
    if paralysis:
        face0 = inf.ids[0].neutral.cpu().numpy()
        if Path(paralysis).suffix == ".npz":
            idx = load_npz(paralysis, required=("vertices",))["vertices"].astype(int).ravel()
            if len(idx) and (idx.min() < 0 or idx.max() >= len(face0)):
                raise InputError(paralysis, f"vertex indices out of range [0, {len(face0)})")
            para = np.zeros(len(face0), bool)
            para[idx] = True
        else:
            try:
                para = region_mask(paralysis, face0, lip_mask)
            except ValueError as exc:
                raise click.BadParameter(str(exc), param_hint="--paralysis") from exc
    offset = None
    if jaw_close_deg is not None:
        from ..infer import jaw_closing

        offset = jaw_closing(np.asarray(meta_arrays["jaw_frame"], np.float64), jaw_close_deg)
    try:
        anims = animate(inf, w, code.detach(), cfg, ipc=ipc, lip_mask=lip_mask, paralysis=para, progress=progress,
                        jaw_offset=offset)  # fmt: skip
    except ConvergenceError as exc:
        raise click.ClickException(f"{exc}; nothing was written (--allow-unconverged keeps such frames, recorded "
                                   "as unconverged)") from exc  # fmt: skip
    if para is not None:
        run["paralysis_vertices"] = int(para.sum())
    write_outputs(Path(out_dir), anims, inf, lip_mask, fps, reference=ref, run=run, mandible=bone)


def write_outputs(out_dir: Path, anims: dict, inf, lip_mask, fps: float, reference=None, run=None,
                  mandible=None) -> None:  # fmt: skip
    from ..contact import rest_intersecting, surface_intersections
    from ..export import render_strip, write_obj_sequence, write_usd, write_vertex_animation
    from ..io import atomic_path, save_npz

    faces = inf.ids[0].data.faces
    neutral = inf.ids[0].neutral.cpu().numpy()
    at_rest = rest_intersecting(neutral, faces)  # what the rest state has is not counted (the proxy warned of it)
    checked = faces[~at_rest]
    report = {"run": run or {}, "rest_intersecting_triangles": int(at_rest.sum())}
    for key, anim in anims.items():
        name = "anim" if (key == "ipc" or "ipc" not in anims) else "anim_noipc"
        stats = {f"stat_{k}": np.asarray(v) for k, v in anim.stats.items()}
        extra = {} if anim.jaw is None else {"jaw": anim.jaw}
        hits = surface_intersections(anim.face, checked, lip_mask)
        bad = hits["intersecting"]
        regions = {k: v for k, v in hits.items() if k != "intersecting"}
        per_region = {f"intersecting_{k}": v for k, v in regions.items()}
        save_npz(out_dir / f"{name}.npz", {"face": anim.face, "faces": faces, "neutral": neutral, "nodes": anim.nodes,
                                           **extra, "intersecting": bad, **per_region, **stats})  # fmt: skip
        report[key] = {"frames": len(anim.face), "intersecting_frames": int(bad.sum()),
                       "intersecting_regions": {k: int(v.sum()) for k, v in regions.items()},
                       "seconds_per_frame": float(np.mean(anim.stats["seconds"]))}  # fmt: skip
        if reference is not None:
            report[key]["error_mm"] = float(np.linalg.norm(anim.face - reference, axis=-1).mean())
        if key == "ipc":
            report[key]["min_distance_mm"] = float(np.min(anim.stats["min_distance_mm"]))
            report[key]["unconverged_frames"] = int((~anim.stats["converged"].astype(bool)).sum())
    final = anims.get("ipc", anims["noipc"])
    write_obj_sequence(out_dir / "frames", final.face, faces)
    write_vertex_animation(out_dir / "anim.exr", final.face, neutral, fps=fps)
    write_usd(out_dir / "anim.usdc", final.face, faces, fps=fps, jaw=final.jaw, mandible=mandible)
    render_strip(out_dir / "strip.png", final.face, faces)
    with atomic_path(out_dir / "report.json") as tmp:
        tmp.write_text(json.dumps(report, indent=2))
    log.info("wrote %s: %s", out_dir, report)

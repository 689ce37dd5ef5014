"""``physface render-video``: an infer run as an MP4, beside the capture and the linear rig."""

from __future__ import annotations

import json
import logging

import click

from .options import IN_FILE, OUT_FILE, common_options

log = logging.getLogger("physface.video")


@click.command("render-video")
@click.option("--anim", required=True, type=IN_FILE, help="An infer run's anim.npz (with IPC: the contact result).")
@click.option("--anim-noipc", type=IN_FILE, default=None,
              help="The same run without contact [anim_noipc.npz beside --anim, when it exists].")
@click.option("--reference", type=IN_FILE, default=None,
              help="The captured faces (an npz with 'face' (T,V,3), e.g. capture/test.npz): the capture panel and "
                   "the error colours.")  # fmt: skip
@click.option("--expressions", type=IN_FILE, default=None,
              help="The identity's capture/expressions.npz: with --weights, the linear rig's panel.")
@click.option("--weights", type=IN_FILE, default=None, help="The blendweights infer was driven by (weights.npz).")
@click.option("--weights-key", default=None, help="Key of the blendweights in --weights [test_weights/weights].")
@click.option("--meta", type=IN_FILE, default=None, help="The identity's capture/meta.npz: a close-up row on the lips.")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=30.0, show_default=True,
              help="Frame rate of the video.")
@click.option("--panel-px", type=click.IntRange(min=64), default=320, show_default=True, help="Pixels per panel.")
@click.option("--out", required=True, type=OUT_FILE, help="Output video.mp4.")
@common_options(device=False, seed=False)
def command(anim, anim_noipc, reference, expressions, weights, weights_key, meta, fps, panel_px, out, progress):
    """Render an infer run as an MP4: capture | linear rig | model | model + IPC from one fixed camera, the rig and
    model panels coloured by their per-vertex distance to the capture with one scale (and its bar), and the same
    panels in close-up on the lips below. Panels without their input are left out. A sidecar <out>.json gives
    frames, panels, the colour scale and the size.

    Example:

    \b
        physface render-video --anim results/id0/infer/reconstruct/anim.npz \\
            --reference results/id0/capture/test.npz --expressions results/id0/capture/expressions.npz \\
            --weights results/id0/project_blendshapes/weights.npz --weights-key test_weights \\
            --meta results/id0/capture/meta.npz --fps 5 --out results/id0/infer/reconstruct/video.mp4
    """
    from pathlib import Path

    import numpy as np

    from ..blendshapes import linear_rig
    from ..infer import load_weights
    from ..io import InputError, atomic_path, load_npz
    from ..video import render_video

    a = load_npz(anim, required=("face", "faces", "neutral"))
    T, V = a["face"].shape[:2]
    if anim_noipc is None and (Path(anim).parent / "anim_noipc.npz").is_file():
        anim_noipc = Path(anim).parent / "anim_noipc.npz"
    if (expressions is None) != (weights is None):
        raise click.UsageError("the linear rig needs both --expressions and --weights")

    def frames(path, key, what):
        f = load_npz(path, required=(key,))[key]
        if f.ndim != 3 or f.shape[1:] != (V, 3) or len(f) < T:
            raise InputError(path, f"{key} must be (T>={T},{V},3) to match {anim}, got {f.shape} ({what})")
        return np.asarray(f[:T], np.float64)

    ref = None if reference is None else frames(reference, "face", "the capture")
    panels = {} if ref is None else {"capture": ref}
    if expressions is not None:
        E = load_npz(expressions, required=("face",))["face"]
        if E.ndim != 3 or E.shape[1:] != (V, 3):
            raise InputError(expressions, f"face must be (K,{V},3) to match {anim}, got {E.shape}")
        w = load_weights(weights, weights_key, E.shape[0])
        if len(w) < T:
            raise InputError(weights, f"holds {len(w)} frames, the animation {T}")
        panels["linear rig"] = linear_rig(a["neutral"], E, w[:T])
    if anim_noipc is not None:
        panels["model"] = frames(anim_noipc, "face", "the run without contact")
        panels["model + IPC"] = np.asarray(a["face"], np.float64)
    else:
        panels["model"] = np.asarray(a["face"], np.float64)
    lip = None
    if meta is not None:
        lip = load_npz(meta, required=("lip_mask",))["lip_mask"].astype(bool)
        if lip.shape != (V,):
            raise InputError(meta, f"lip_mask must be ({V},) to match {anim}, got {lip.shape}")
    info = render_video(out, panels, a["faces"], a["neutral"], reference=ref, lip_mask=lip, fps=fps,
                        panel_px=panel_px, progress=progress)  # fmt: skip
    with atomic_path(f"{out}.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps({**info, "fps": fps, "anim": str(anim)}, indent=2))

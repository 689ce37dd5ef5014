"""``physface import-livelink``: an iPhone Live Link Face recording as blendweights of an identity's rig."""

from __future__ import annotations

import logging

import click

from .options import IN_FILE, OUT_FILE, common_options, say

log = logging.getLogger("physface.livelink")


@click.command("import-livelink")
@click.option("--csv", "csv_path", required=True, type=IN_FILE, help="Live Link Face CSV (or .csv.gz) as recorded.")
@click.option("--meta", required=True, type=IN_FILE,
              help="The driven identity's capture/meta.npz: its expression_names give the weights' order.")
@click.option("--timecode-rate", type=float, default=60.0, show_default=True,
              help="Frames per second of the timecode's FF field (Live Link Face records at 60).")
@click.option("--out", "out_weights", required=True, type=OUT_FILE, help="Output weights.npz (for infer --weights).")
@common_options(device=False, seed=False)
def command(csv_path, meta, timecode_rate, out_weights, progress):
    """Turn a Live Link Face CSV into per-frame blendweights in the order of an identity's expressions.

    ARKit columns map onto the rig's ARKit-like names (MouthSmileLeft -> mouthSmile_L; JawLeft -> jawLeft; an
    unsided BrowInnerUp or CheekPuff drives both _L and _R where the rig splits it; MouthPressLeft and -Right
    drive a rig's unsided mouthPress with their mean); columns the rig lacks are
    dropped and rig expressions no column drives stay 0, both listed in the log and the output. Frame times come
    from the timecode, the head rotation columns become per-frame rigid transforms. The output drives `physface
    infer --weights` (key `weights`; give infer the recording's `fps`).

    Example:

    \b
        physface import-livelink --csv Happy.csv.gz --meta results/id0/capture/meta.npz \\
            --out results/id0/livelink/happy.npz
        r=results/id0; m=results/all/train_actuation/CSWL
        physface infer --model $m/model.pt --model-meta $m/model.json --identity id0 \\
            --hexmesh $r/voxelize/hexmesh.npz --embedding $r/voxelize/embedding.npz --meta $r/capture/meta.npz \\
            --mapping $r/pretrain_mapping/mapping.pt --mapping-meta $r/pretrain_mapping/mapping.json \\
            --expressions $r/capture/expressions.npz --style id0 --weights $r/livelink/happy.npz --fps 60 --ipc \\
            --out-dir $r/infer/happy
    """
    import numpy as np

    from ..io import InputError, load_npz, save_npz
    from ..livelink import head_transforms, read_recording, to_rig

    if not timecode_rate > 0:
        raise click.BadParameter("must be positive", param_hint="--timecode-rate")
    names = [str(n) for n in load_npz(meta, required=("expression_names",))["expression_names"]]
    if not names:
        raise InputError(meta, "expression_names is empty")
    rec = read_recording(csv_path, timecode_rate)
    W, dropped, undriven = to_rig(rec, names, csv_path)
    if dropped:
        log.warning("%s: %d column(s) name no expression of the rig and are dropped: %s", csv_path, len(dropped),
                    ", ".join(dropped))  # fmt: skip
    if undriven:
        log.warning("%d rig expression(s) no column drives stay at 0: %s", len(undriven), ", ".join(undriven))
    duration = float(rec.time_s[-1])
    fps = (len(W) - 1) / duration if duration > 0 else float(timecode_rate)
    arrays = {"weights": W, "time_s": rec.time_s, "fps": np.float64(fps), "timecode": rec.timecode,
              "expression_names": np.array(names, dtype="<U64"),
              "dropped_columns": np.array(dropped, dtype="<U64"), "undriven_expressions": np.array(undriven, "<U64")}
    if rec.head is not None:
        arrays.update(head_ypr_rad=rec.head, head_pose=head_transforms(rec.head))
    save_npz(out_weights, arrays)
    say(f"{len(W)} frames, {duration:.2f} s at {fps:.2f} fps, {len(names) - len(undriven)} of {len(names)} "
               f"expressions driven, {len(dropped)} columns dropped -> {out_weights}")  # fmt: skip

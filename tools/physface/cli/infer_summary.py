"""``physface infer-summary``: the numbers that show contact and the effects are physical, for every identity."""

from __future__ import annotations

import json
import logging

import click
import numpy as np

from .options import OUT_FILE, check_per_identity, common_options

log = logging.getLogger("physface.infer")


@click.command("infer-summary")
@click.option("--identity", "identities", multiple=True, required=True, help="Identity name (repeat).")
@click.option("--infer-dir", multiple=True, required=True,
              help="Per identity: the folder holding its infer runs (reconstruct, transfer, retarget, friction, "
                   "paralysis, osteotomy).")  # fmt: skip
@click.option("--meta", multiple=True, required=True, help="capture/meta.npz per identity (lip mask).")
@click.option("--mandible", multiple=True, required=True, help="capture/mandible.npz per identity.")
@click.option("--test", multiple=True, help="capture/test.npz per identity (intersections in the capture).")
@click.option("--contact-mm", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="Lip vertices closer than this count as touching (friction sliding).")  # fmt: skip
@click.option("--out-json", required=True, type=OUT_FILE, help="Output summary.json.")
@click.option("--out-md", required=True, type=OUT_FILE, help="Output summary.md.")
@click.option("--out-csv", type=OUT_FILE, default=None, help="Output summary.csv (one row per identity and task).")
@common_options(device=False, seed=False)
def command(identities, infer_dir, meta, mandible, test, contact_mm, out_json, out_md, out_csv, progress):
    """Summarize the infer runs of every identity: lip intersections with and without IPC (and in the capture),
    time per frame, the vertex-error change from IPC, lip sliding with vs. without friction, the paralysed vs.
    healthy side, and how the chin follows an osteotomy.

    Example:

    \b
        physface infer-summary --identity id0 --infer-dir results/id0/infer --meta results/id0/capture/meta.npz \\
            --mandible results/id0/capture/mandible.npz --test results/id0/capture/test.npz \\
            --out-json results/all/infer/summary.json --out-md results/all/infer/summary.md
    """
    from ..effects import summarize_identity, summary_csv, summary_markdown
    from ..io import InputError, atomic_path, load_npz

    optional = {"test": test} if test else {}
    check_per_identity(identities, infer_dir=infer_dir, meta=meta, mandible=mandible, **optional)
    summary = {}
    for i, name in enumerate(identities):
        lip = load_npz(meta[i], required=("lip_mask",))["lip_mask"].astype(bool)
        m = load_npz(mandible[i], required=("vertices", "faces"))
        face = load_npz(test[i], required=("face",))["face"] if test else None
        if face is not None and face.shape[1] != len(lip):
            raise InputError(test[i], f"face has {face.shape[1]} vertices, the lip mask {len(lip)}")
        try:
            summary[name] = summarize_identity(infer_dir[i], lip, (m["vertices"], m["faces"]), face, contact_mm)
        except ValueError as exc:
            raise InputError(infer_dir[i], str(exc)) from exc
        log.info("%s: %s", name, json.dumps(summary[name].get("reconstruct", {}).get("ipc", {})))
    with atomic_path(out_json, suffix=".json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2, default=lambda v: np.asarray(v).tolist()))
    with atomic_path(out_md, suffix=".md") as tmp:
        tmp.write_text(summary_markdown(summary))
    if out_csv is not None:
        with atomic_path(out_csv, suffix=".csv") as tmp:
            tmp.write_text(summary_csv(summary))

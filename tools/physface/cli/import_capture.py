"""``physface import-capture``: a user's capture folder (meshes, performances, bones) in the capture format."""

from __future__ import annotations

import logging

import click

from .options import OUT_DIR, common_options, say

log = logging.getLogger("physface.capture_import")


@click.command("import-capture")
@click.option("--folder", required=True, type=click.Path(exists=True, file_okay=False),
              help="The capture folder: capture.yaml and the meshes it names (data_layout.md, 'A capture folder').")
@click.option("--name", default="", help="The identity's name (in the report and the contact sheet).")
@click.option("--out-capture", required=True, type=OUT_DIR,
              help="Capture folder (results/{identity}/capture): data_layout.md's capture format.")
@common_options(device=False, seed=False)
def command(folder, name, out_capture, progress):
    """Turn a capture folder into the capture format every stage reads.

    capture.yaml names the neutral mesh, the K expression meshes, the skull and mandible, the performance
    sequences (folders of frame meshes, or blendweights driving the linear rig) and the units. What the folder
    does not give is computed and reported in capture/import_report.json: the mandible per expression and frame
    (a rigid fit of mandible_track_vertices, or of the chin's skin), the jaw hinge (the jaw opening's screw axis),
    the lip mask (the mouth's boundary loop, grown by lip_band_mm and shrunk until it does not intersect itself).
    Checks: one topology across every mesh, head-sized in the declared units, no mixed units, no degenerate
    triangles, bones inside the head.

    Example:

    \b
        physface import-capture --folder captures/anna --name anna --out-capture results/anna/capture
    """
    from ..capture_import import read_capture_folder

    cap = read_capture_folder(folder, name=name, progress=progress)
    paths = cap.write(out_capture)
    r = cap.report
    m = r["expression_mandible"]
    say(f"{name or folder}: {len(cap.face[0])} vertices, {len(cap.expression_names)} expressions, mandible from "
        f"{m['tracked_from']} (residual at most {m['residual_mm_max']:.3f} mm), {r['lip_mask']['n_vertices']} lip "
        f"vertices; wrote {len(paths)} files -> {out_capture}")

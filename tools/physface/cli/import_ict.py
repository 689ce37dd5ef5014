"""``physface import-ict``: an ICT-FaceKit identity, with fitted bones and Live Link performances, as a capture."""

from __future__ import annotations

import logging

import click

from .options import IN_FILE, OUT_DIR, common_options, config_option, say

log = logging.getLogger("physface.ict")


@click.command("import-ict")
@click.option("--facekit", required=True, type=click.Path(exists=True, file_okay=False),
              help="ICT-FaceKit's FaceXModel folder (generic_neutral_mesh.obj, identityNNN.obj, the expressions).")
@click.option("--bones", required=True, type=click.Path(exists=True, file_okay=False),
              help="The ArtiSynth jaw bones folder (maxilla.obj, cranium.obj, jaw.obj, coarse_alignment_to_ict.json).")
@click.option("--coefficients", "coeffs", default=None, type=IN_FILE,
              help="JSON with identity_coefficients (the FaceKit's sample format); beyond the folder's modes dropped.")
@click.option("--coefficient-list", default=None,
              help="The identity coefficients as comma-separated numbers (instead of --coefficients; '' = generic).")
@click.option("--recording", "recordings", multiple=True, required=True, type=IN_FILE,
              help="Live Link Face CSV (.csv or .csv.gz), repeated; the last test_recordings are the test split.")
@click.option("--name", default="", help="The identity's name (in the report and the contact sheet).")
@click.option("--config", "config_json", default=None, help="The import_ict section (ICTConfig fields) as JSON.")
@click.option("--out-capture", required=True, type=OUT_DIR,
              help="Capture folder (results/{identity}/capture): data_layout.md's capture format.")
@common_options(device=False, seed=False)
def command(facekit, bones, coeffs, coefficient_list, recordings, name, config_json, out_capture, progress):
    """Import one ICT-FaceKit identity as a capture.

    The head region (face, head and neck, mouth and eye sockets; no eyes, teeth or lashes) of the identity
    neutral + sum_i c_i (identity_i - neutral), its 53 expressions, the mandible per expression and frame from a
    rigid fit of the lower teeth, the jaw hinge from the jaw opening's screw axis, ArtiSynth's skull and mandible
    fitted into the generic head and warped onto this one (kept a margin under the skin), the lip mask from the
    mouth's boundary loop (shrunk until it does not intersect itself at rest), and performance frames from the
    recordings driving the FaceKit's linear rig. capture/import_report.json says what was measured.

    Example:

    \b
        physface import-ict --facekit ICT-FaceKit/FaceXModel --bones artisynth_jaw_bones \\
            --coefficients sample_identity_coeffs.json --recording a.csv.gz --recording b.csv.gz \\
            --name ict0 --out-capture results/ict0/capture
    """
    from ..ict import ICTConfig, build_ict_capture

    if (coeffs is None) == (coefficient_list is None):
        raise click.UsageError("give exactly one of --coefficients and --coefficient-list")
    if coefficient_list is not None:
        try:
            coeffs = [float(x) for x in coefficient_list.split(",") if x.strip()]
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--coefficient-list") from exc
    try:
        cfg = ICTConfig.from_dict(config_option(config_json))
    except (TypeError, ValueError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc
    cap = build_ict_capture(facekit, bones, coeffs, list(recordings), cfg, name=name, progress=progress)
    paths = cap.write(out_capture)
    r = cap.report
    b = r["bones"]
    say(f"{name or 'ict'}: {len(cap.face[0])} vertices, {len(cap.expression_names)} expressions (mandible residual at "
        f"most {r['expression_mandible']['residual_mm_max']:.3f} mm), bone vertices outside the head "
        f"{b['identity_fit']['outside_after']}, face tissue median {b['face_tissue_median_mm']['identity']:.2f} mm "
        f"(generic {b['face_tissue_median_mm']['generic']:.2f}), lip band {r['lip_mask']['band_mm']:.2f} mm, "
        f"{r['rest_intersecting_triangles']} triangles intersecting at rest; wrote {len(paths)} files -> {out_capture}")

"""``physface voxelize``: the soft-tissue hex lattice (with virtual copies) and the surface embedding."""

from __future__ import annotations

import json
from contextlib import ExitStack
from dataclasses import asdict

import click

from .options import COUNT, IN_FILE, OUT_FILE, common_options, config_option, say


@click.command("voxelize")
@click.option(
    "--face",
    "face",
    required=True,
    type=IN_FILE,
    help="Face surface (OBJ/PLY/OFF/STL/npz).",
)
@click.option("--skull", type=IN_FILE, default=None, help="Skull (upper bone) surface.")
@click.option("--mandible", type=IN_FILE, default=None, help="Mandible surface.")
@click.option("--spacing-mm", type=float, default=None, help="Cell edge length h [mm] (or spacing_mm in --config).")
@click.option("--out-hexmesh", required=True, type=OUT_FILE, help="Output hexmesh.npz.")
@click.option("--out-embedding", required=True, type=OUT_FILE, help="Output embedding.npz.")
@click.option("--out-vtu", type=OUT_FILE, default=None, help="Optional lattice.vtu for viewing.")
@click.option("--out-report", type=OUT_FILE, default=None, help="Optional report.json.")
@click.option("--units-scale", type=float, default=1.0, help="Multiply input coordinates (10 for cm -> mm).")
@click.option("--subsamples", type=int, default=None, help="Samples per cell and axis [default: 4].")
@click.option("--max-cells", type=COUNT, default=None, help="Cell budget of the bounding-box lattice [default: 2e6].")
@click.option("--shell-depth-mm", type=float, default=None, help="Limit tissue to this depth under the skin [mm].")
@click.option("--config", "config_json", default=None, help="VoxelizeConfig fields as a JSON object.")
@common_options(device=False, seed=False)
def command(
    face,
    skull,
    mandible,
    spacing_mm,
    out_hexmesh,
    out_embedding,
    out_vtu,
    out_report,
    units_scale,
    subsamples,
    max_cells,
    shell_depth_mm,
    config_json,
    progress,
):
    """Voxelize the soft tissue between the face and the bones into a hex lattice and embed the surfaces.

    Tissue is inside the face (generalized winding number) and outside the bones; cells cut into several
    pieces by a thin gap (the lips) are duplicated so the gap stays open. Options given on the command line
    override the same fields in --config. Nothing is written unless every output can be made.

    Example:

    \b
        physface voxelize --face results/id0/capture/face.npz --skull results/id0/capture/skull.npz \\
            --mandible results/id0/capture/mandible.npz --spacing-mm 3 \\
            --out-hexmesh results/id0/voxelize/hexmesh.npz --out-embedding results/id0/voxelize/embedding.npz \\
            --out-vtu results/id0/voxelize/lattice.vtu
    """
    from ..io import load_surface
    from ..voxelize import VoxelizeConfig, voxelize, write_vtu

    values = config_option(config_json)
    for key, val in (
        ("spacing_mm", spacing_mm),
        ("subsamples", subsamples),
        ("max_cells", max_cells),
        ("shell_depth_mm", shell_depth_mm),
    ):
        if val is not None:
            values[key] = val
    if "spacing_mm" not in values:
        raise click.BadParameter(f"give the cell spacing for voxelizing {face}", param_hint="--spacing-mm")
    try:
        config = VoxelizeConfig.from_dict(values)
    except (TypeError, ValueError) as exc:
        hint = "--spacing-mm" if "spacing_mm" in str(exc) else "--config"
        raise click.BadParameter(f"{exc} (voxelizing {face})", param_hint=hint) from exc
    if not units_scale > 0:
        raise click.BadParameter(f"must be > 0, got {units_scale}", param_hint="--units-scale")

    paths = {"face": face}
    meshes = {"face": load_surface(face, scale=units_scale)}
    for name, path in (("skull", skull), ("mandible", mandible)):
        if path is not None:
            paths[name] = path
            meshes[name] = load_surface(path, scale=units_scale)
    hexmesh, embedding, report = voxelize(
        meshes["face"], meshes.get("skull"), meshes.get("mandible"), config, paths=paths, progress=progress
    )

    # every output goes to a temporary file first; all are renamed into place only once all are written
    from ..io import atomic_path

    with ExitStack() as stack:
        tmp_hex = stack.enter_context(atomic_path(out_hexmesh, suffix=".npz"))
        tmp_emb = stack.enter_context(atomic_path(out_embedding, suffix=".npz"))
        hexmesh.to_npz(tmp_hex)
        embedding.to_npz(tmp_emb)
        if out_vtu:
            write_vtu(stack.enter_context(atomic_path(out_vtu, suffix=".vtu")), hexmesh)
        if out_report:
            tmp_rep = stack.enter_context(atomic_path(out_report, suffix=".json"))
            tmp_rep.write_text(json.dumps({"config": asdict(config), **report.to_dict()}, indent=2) + "\n")
    say(
        f"{report.n_cells} cells, {report.n_hexes} hexes ({report.n_virtual_copies} virtual copies), "
        f"{report.n_nodes} nodes -> {out_hexmesh}"
    )

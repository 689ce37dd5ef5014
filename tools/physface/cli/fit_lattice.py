"""``physface fit-lattice``: per training frame the lattice deformation that meets the capture and the bones."""

from __future__ import annotations

import json
import logging

import click

from .options import IN_FILE, OUT_FILE, common_options, config_option, say, threads_option

log = logging.getLogger("physface.inversion")


@click.command("fit-lattice")
@click.option("--hexmesh", required=True, type=IN_FILE, help="voxelize/hexmesh.npz.")
@click.option("--embedding", required=True, type=IN_FILE, help="voxelize/embedding.npz.")
@click.option("--capture", required=True, type=IN_FILE, help="capture/train.npz (frames).")
@click.option("--out", "out_fit", required=True, type=OUT_FILE, help="Output lattice_fit.npz.")
@click.option("--out-report", type=OUT_FILE, default=None, help="Optional report.json.")
@click.option("--config", "config_json", default=None, help="InversionConfig fields as a JSON object.")
@click.option("--mu", type=float, default=1.0, show_default=True, help="Shape-targeting stiffness (simulate.mu).")
@threads_option()
@common_options(device=False, seed=False)
def command(hexmesh, embedding, capture, out_fit, out_report, config_json, mu, threads, progress):
    """Fit the lattice to every captured training frame: the start of physics-informed actuation training.

    Per frame the as-rigid-as-possible lattice deformation whose embedded face meets the capture and whose
    attached nodes follow the skull and the tracked mandible (soft constraints, one factorization per identity).
    Training inverts shape targeting on it (A* = S(F), zero energy at the fit) and regresses the actuation
    network onto A* before training end to end. Reads the training capture only, never the test frames.

    Example:

    \b
        physface fit-lattice --hexmesh results/id0/voxelize/hexmesh.npz \\
            --embedding results/id0/voxelize/embedding.npz --capture results/id0/capture/train.npz \\
            --out results/id0/fit_lattice/lattice_fit.npz --out-report results/id0/fit_lattice/report.json
    """
    import torch

    from ..embedding import Embedding
    from ..inversion import InversionConfig, fit_capture
    from ..io import InputError, atomic_path, load_npz, save_npz
    from ..lattice import HexMesh

    torch.set_num_threads(threads)
    try:
        config = InversionConfig.from_dict(config_option(config_json))
    except (ValueError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc
    mesh = HexMesh.from_npz(hexmesh)
    emb = Embedding.from_npz(embedding, n_hexes=mesh.n_hexes)
    if "face" not in emb:
        raise InputError(embedding, "holds no embedded face (face_hex)")
    cap = load_npz(capture, required=("face", "mandible"))
    V = len(emb["face"].hex)
    if cap["face"].ndim != 3 or cap["face"].shape[1:] != (V, 3):
        raise InputError(capture, f"face must be (T,{V},3) to match {embedding}, got {cap['face'].shape}")
    if cap["mandible"].shape != (len(cap["face"]), 4, 4):
        raise InputError(capture, f"mandible must be ({len(cap['face'])},4,4), got {cap['mandible'].shape}")
    out, report = fit_capture(mesh, emb, cap, config, mu=mu, progress=progress)
    save_npz(out_fit, out)
    if out_report:
        with atomic_path(out_report, suffix=".json") as tmp:
            tmp.write_text(json.dumps(report, indent=2) + "\n")
    say(f"fitted {report['n_frames']} frames: face {report['face_error_mm']:.4f} mm, "
               f"{report['inverted_gauss_points']} inverted Gauss points -> {out_fit}")  # fmt: skip

"""The IPC collision proxy against the whole face: intersections and time per frame of the press and friction
examples with the proxy on the lip mask alone (band 0, the former proxy) and grown by bands.

Runs ``physface infer`` as the DAG's infer rule does (the press drive: the jaw closed 8 degrees beyond the model's;
friction 0.5 on top of it) in a DAG's working directory (the files of data_layout.md), once per band and task,
then checks every output face on the whole surface with ipctk alone.

    python bench/ipc_band.py --root /path/to/dag --identity id1 --band 0 --band 10 --out /tmp/ipc_band
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import click
import numpy as np

PHYSFACE = shutil.which("physface", path=os.path.dirname(sys.executable)) or "physface"
TASKS = {"press": ["--jaw-close-deg", "8.0"], "friction": ["--friction", "0.5", "--jaw-close-deg", "8.0"]}


def infer_command(exe: str, root: Path, ident: str, model: str, frames: int, extra: list[str], band, out: Path,
                  preconditioner: str | None = None):  # fmt: skip
    r = root / "results" / ident
    m = root / "results/all/train_actuation" / model
    contact = {"dhat_mm": 0.2, "rtol": 1e-5, **({} if band == "former" else {"band_mm": band}),
               **({"preconditioner": preconditioner} if preconditioner else {})}
    config = {"batch": 8, "contact": contact}
    return [
        exe, "infer", "--model", str(m / "model.pt"), "--model-meta", str(m / "model.json"), "--identity", ident,
        "--hexmesh", str(r / "voxelize/hexmesh.npz"), "--embedding", str(r / "voxelize/embedding.npz"),
        "--meta", str(r / "capture/meta.npz"), "--mapping", str(r / "pretrain_mapping/mapping.pt"),
        "--mapping-meta", str(r / "pretrain_mapping/mapping.json"), "--expressions", str(r / "capture/expressions.npz"),
        "--style", ident, "--weights", str(r / "project_blendshapes/weights.npz"), "--weights-key", "test_weights",
        "--frames", str(frames), "--ipc", "--reference", str(r / "capture/test.npz"), *extra,
        "--config", json.dumps(config), "--out-dir", str(out), "--no-progress", "-q",
    ]  # fmt: skip


def whole_surface_hits(anim: Path) -> int:
    import ipctk

    a = np.load(anim)
    mesh = ipctk.CollisionMesh(np.asfortranarray(a["neutral"]), np.asfortranarray(ipctk.edges(a["faces"])),
                               np.asfortranarray(a["faces"]))  # fmt: skip
    return sum(bool(ipctk.has_intersections(mesh, np.asfortranarray(f))) for f in a["face"])


@click.command()
@click.option("--root", required=True, type=click.Path(exists=True, file_okay=False), help="The DAG's folder.")
@click.option("--identity", "identities", multiple=True, required=True)
@click.option("--band", "bands", multiple=True, required=True,
              help="band_mm values; 'none' for the whole face; 'former' for code without the option (--physface).")
@click.option("--physface", "physface_exe", default=None, help="The physface executable to run [beside Python].")
@click.option("--model", default="CSWL", show_default=True)
@click.option("--frames", default=30, show_default=True)
@click.option("--out", required=True, type=click.Path(file_okay=False))
@click.option("--task", "tasks", multiple=True, type=click.Choice(sorted(TASKS)), help="Tasks [default: all].")
@click.option("--preconditioner", "preconditioners", multiple=True, type=click.Choice(["contact", "elastic"]),
              help="contact.preconditioner values to compare [default: the config's].")
def main(root, identities, bands, model, frames, out, physface_exe, tasks, preconditioners):
    exe = physface_exe or PHYSFACE
    root, out = Path(root), Path(out)
    rows = []
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    for ident in identities:
        for task, extra in TASKS.items():
            if tasks and task not in tasks:
                continue
            for b, pre in [(b, p) for b in bands for p in (preconditioners or [None])]:
                band = None if b.lower() == "none" else b.lower() if b.lower() == "former" else float(b)
                folder = out / (f"{ident}-{task}-band{b}" + (f"-{pre}" if pre else ""))
                t0 = time.perf_counter()
                subprocess.run(infer_command(exe, root, ident, model, frames, extra, band, folder, pre), check=True,
                               env=env)  # fmt: skip
                wall = time.perf_counter() - t0
                rep = json.loads((folder / "report.json").read_text())
                rows.append({"identity": ident, "task": task, "band_mm": band, "preconditioner": pre,
                             "wall_s": round(wall, 1),
                             "ipc_s_per_frame": rep["ipc"]["seconds_per_frame"],
                             "ipc_iterations": float(np.load(folder / "anim.npz")["stat_iterations"].mean()),
                             "ipc_intersecting": rep["ipc"]["intersecting_frames"],
                             "ipc_regions": rep["ipc"].get("intersecting_regions"),
                             "ipctk_whole_surface": whole_surface_hits(folder / "anim.npz"),
                             "noipc_intersecting": rep["noipc"]["intersecting_frames"],
                             "ipc_error_mm": rep["ipc"].get("error_mm")})  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
    (out / "ipc_band.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    sys.exit(main())

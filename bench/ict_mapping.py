"""The mapping pre-training (Eq. 2) on real ICT-FaceKit identities, with the default MappingConfig.

Per identity: V = neutral + sum_i c_i (identity_i - neutral), c_i ~ N(0, 1) over the 10 stored identity modes,
cm -> mm, face region (vertices [0, 14062)); mapped to the generic neutral (the canonical space) by
face-surface correspondence only (ICT has no bones: elastic samples inside the face within
boneless_shell_depth_mm of the skin). Prints the report figures and run times as one JSON object.

    python bench/ict_mapping.py                  # 3 identities, default steps
    python bench/ict_mapping.py --identities 1 --steps 200
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from pathlib import Path

import numpy as np
import torch

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ict_facekit" / "FaceXModel"
N_FACE = 14062  # face, head/neck, mouth and eye sockets: vertices [0, 14062) (UPSTREAM_README.md)


def load_ict(root: Path):
    """Generic neutral (V,3) [mm], triangles (F,3), identity modes (10,V,3) [mm]."""
    from physface.io import load_surface

    neutral, F = load_surface(root / "generic_neutral_mesh.obj", scale=10.0)
    modes = np.stack([load_surface(root / f"identity{i:03d}.obj", scale=10.0)[0] - neutral for i in range(10)])
    return neutral, F, modes


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--identities", type=int, default=3)
    ap.add_argument("--steps", type=int, default=None, help="override MappingConfig.steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)

    from physface.mapping import MappingConfig, fit_mapping

    if not ICT.is_dir():
        raise SystemExit(f"ICT-FaceKit data not found at {ICT}")
    t0 = time.perf_counter()
    neutral, F, modes = load_ict(ICT)
    t_load = time.perf_counter() - t0
    Ff = F[(F < N_FACE).all(axis=1)]
    cfg = MappingConfig() if args.steps is None else MappingConfig(steps=args.steps)
    rng = np.random.default_rng(args.seed)
    rows = []
    for k in range(args.identities):
        c = rng.standard_normal(len(modes))
        V = neutral + np.einsum("i,ivc->vc", c, modes)
        _, _, rep = fit_mapping({"face": (V[:N_FACE], Ff)}, {"face": neutral[:N_FACE]}, cfg, seed=args.seed + k)
        row = {
            "identity": k,
            "coefficients": [round(float(x), 4) for x in c],
            "face_error_before_mm": rep["before_training"]["face_error_mm"],
            "face_error_mm": rep["face_error_mm"],
            "elastic_residual_mean": rep["elastic_residual_mean"],
            "elastic_residual_max": rep["elastic_residual_max"],
            "fold_fraction": rep["fold_fraction"],
            "det_min": rep["det_min"],
            "det_max": rep["det_max"],
            "sample_acceptance": rep["sample_acceptance"],
            "steps": rep["steps"],
            "seconds": rep["seconds"],
            "seconds_sampling": rep["seconds_sampling"],
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {
        "config": cfg.__dict__,
        "n_face_vertices": N_FACE,
        "n_triangles": int(len(Ff)),
        "seconds_load": t_load,
        "threads": args.threads,
        "machine": platform.processor() or platform.machine(),
        "identities": rows,
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()

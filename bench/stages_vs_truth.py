"""Projection and mapping stages against the synthetic generator's truth (evaluation-side: reads truth/).

    python bench/stages_vs_truth.py results id0 [id1 ...]

Per identity: blendweight recovery of project_blendshapes (correlation and mean abs error against the
generator's curves, train and test), its linear-rig residuals, and the mapping phi against the true
canonical map psi^-1 on fresh interior points of the soft tissue (mean / max error in mm), with the
stage's own report figures (correspondence error, elastic residual, fold fraction).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from physface.io import load_npz
from physface.mapping import TissueSampler, load_mapping
from physface.synth.identity import IdentityParams, psi_inverse


def surface(path):
    d = load_npz(path, required=("vertices", "faces"))
    return d["vertices"], d["faces"]


def main(results, identities):
    results = Path(results)
    out = {}
    for ident in identities:
        r = results / ident
        w = load_npz(r / "project_blendshapes/weights.npz")
        row = {}
        for split in ("train", "test"):
            truth = load_npz(r / f"truth/{split}.npz", required=("blendweights",))["blendweights"]
            est = w[f"{split}_weights"]
            active = truth.std(0) > 1e-9
            corr = np.mean([np.corrcoef(truth[:, k], est[:, k])[0, 1] for k in np.flatnonzero(active)])
            row[split] = {"weight_correlation": float(corr), "weight_mae": float(np.abs(truth - est).mean()),
                          "rig_error_mm": float(w[f"{split}_rig_error_mm"])}  # fmt: skip
        phi = load_mapping(r / "pretrain_mapping/mapping.pt", r / "pretrain_mapping/mapping.json")
        params = IdentityParams.from_arrays(load_npz(r / "truth/identity.npz"))
        face, skull, mandible = (surface(r / f"capture/{n}.npz") for n in ("face", "skull", "mandible"))
        sampler = TissueSampler(face, {"skull": skull, "mandible": mandible}, 0.5, None, np.random.default_rng(1))
        x = sampler.sample(5000)
        with torch.no_grad():
            X_phi = phi(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
        err = np.linalg.norm(X_phi - psi_inverse(params, x), axis=1)
        rep = json.loads((r / "pretrain_mapping/mapping_report.json").read_text())
        keys = ("face_error_mm", "bone_error_mm", "elastic_residual_mean", "fold_fraction", "seconds")
        row["mapping"] = {"interior_error_mm_mean": float(err.mean()), "interior_error_mm_max": float(err.max()),
                          "report": {k: rep[k] for k in keys if k in rep}}  # fmt: skip
        out[ident] = row
        print(ident, json.dumps(row, indent=1), flush=True)
    return out


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])

"""A short actuation training on a finished run's stage outputs, then its test error: compares training settings.

    python bench/short_training.py RUN_DIR '{"lr": 3e-3}' [--identities id0,id1] [--steps 100] [--test-frames 24]

RUN_DIR is a Snakemake working directory that holds results/{identity}/{voxelize,capture,project_blendshapes,
pretrain_mapping}; the JSON holds TrainConfig fields over the defaults below. Prints the mean position and jaw
terms per 25 steps and the mean per-vertex error [mm] on the first test frames of every identity.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from physface.evaluate import reconstruct, test_identity, vertex_errors
from physface.io import load_npz
from physface.train import TrainConfig, Trainer, load_identity

BASE = dict(variant="CSWL", network=dict(style_dim=16, code_width=64, width=64, depth=4, omega0=30.0),
            simulate=dict(rtol=1e-5, adjoint_rtol=1e-5))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("overrides", nargs="?", default="{}")
    ap.add_argument("--identities", default="id0,id1,id2,id3,id4,id5", help="training identities, comma-separated")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--test-frames", type=int, default=24)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    over = json.loads(a.overrides)
    res = a.run / "results"
    names = a.identities.split(",")
    cfg = TrainConfig.from_dict({**BASE, "steps": a.steps, **over})
    data, tests = [], []
    for n in names:
        r = res / n
        data.append(load_identity(n, r / "voxelize/hexmesh.npz", r / "voxelize/embedding.npz", r / "capture/train.npz",
                                  r / "capture/meta.npz", r / "project_blendshapes/weights.npz",
                                  r / "pretrain_mapping/mapping.pt", r / "pretrain_mapping/mapping.json"))  # fmt: skip
        w = load_npz(r / "project_blendshapes/weights.npz", required=("test_weights",))["test_weights"]
        tests.append((load_npz(r / "capture/test.npz", required=("face", "mandible")), w))
    tr = Trainer(data, cfg)
    t0 = time.perf_counter()
    while tr.step < cfg.steps:
        tr.train_step()
        if tr.step % 25 == 0 or tr.step == cfg.steps:
            h = tr.history[-25:]
            print(f"step {tr.step}: position {np.mean([r['position'] for r in h]):.3f} mm, jaw "
                  f"{np.mean([r['jaw'] for r in h]):.3f} mm, {time.perf_counter() - t0:.0f} s", flush=True)  # fmt: skip
    errs = []
    for k, (cap, w) in enumerate(tests):
        n = min(a.test_frames, len(w))
        tr.ids[k].data = test_identity(data[k], cap, w)
        errs.append(vertex_errors(reconstruct(tr, k, w[:n]), cap["face"][:n]).mean())
    print("test error [mm]: " + ", ".join(f"{n} {e:.3f}" for n, e in zip(names, errs)) + f"; mean {np.mean(errs):.4f}")


if __name__ == "__main__":
    main()

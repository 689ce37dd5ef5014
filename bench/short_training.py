"""A training on a finished run's stage outputs, scored on the validation split: compares training settings.

    python bench/short_training.py RUN_DIR '{"lr": 3e-3}' [--identities id0,id1] [--steps 100] [--out log.json]

RUN_DIR is a Snakemake working directory that holds results/{identity}/{voxelize,capture,project_blendshapes,
pretrain_mapping,fit_lattice}; the JSON holds TrainConfig fields over config.yaml's train_actuation section. The
validation frames are the last ``val_sequences`` sequences of each identity's training capture (never trained
on); the test split is not read. Prints the training terms and the validation error [mm] at every validation,
with the wall time, and writes the whole history as JSON with --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from physface.train import TrainConfig, Trainer, load_identity

ROOT = Path(__file__).resolve().parents[1]


def load_run(run: Path, names: list[str], with_fit: bool, with_expressions: bool = False):
    data = []
    for n in names:
        r = run / "results" / n
        data.append(load_identity(n, r / "voxelize/hexmesh.npz", r / "voxelize/embedding.npz", r / "capture/train.npz",
                                  r / "capture/meta.npz", r / "project_blendshapes/weights.npz",
                                  r / "pretrain_mapping/mapping.pt", r / "pretrain_mapping/mapping.json",
                                  lattice_fit=r / "fit_lattice/lattice_fit.npz" if with_fit else None,
                                  expressions=r / "capture/expressions.npz" if with_expressions else None))  # fmt: skip
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("overrides", nargs="?", default="{}")
    ap.add_argument("--identities", default="id0,id1,id2,id3,id4,id5", help="training identities, comma-separated")
    ap.add_argument("--steps", type=int, default=None, help="end-to-end steps (default: the config's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the history (JSON) here")
    ap.add_argument("--no-field", action="store_true",
                    help="N_A's output held at 0 (the basis mixed by MLP_c alone; needs expression_basis)")  # fmt: skip
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    base = yaml.safe_load((ROOT / "config.yaml").read_text())["train_actuation"]
    over = {**base, **json.loads(a.overrides)}
    if a.steps is not None:
        over["steps"] = a.steps
    cfg = TrainConfig.from_dict(over)
    names = a.identities.split(",")
    tr = Trainer(load_run(a.run, names, cfg.fit_steps > 0 and cfg.switches["physics"], cfg.expression_basis), cfg)
    if a.no_field:
        with torch.no_grad():
            for q in (tr.model.actuation.out.weight, tr.model.actuation.out.bias):
                q.zero_()
                q.requires_grad_(False)
    t0 = time.perf_counter()

    while tr.step < tr.total_steps and tr.stopped is None:
        was_fitting = tr.fitting
        tr.step_once()
        if tr.validation_due(was_fitting) and (v := tr.run_validation()) is not None:
            v["wall_s"] = time.perf_counter() - t0
            recent = [r for r in tr.history[-cfg.val_every - 1 :] if r.get("phase") in ("fit", "train")]
            terms = {k: np.mean([r[k] for r in recent if k in r]) for k in ("fit", "position", "jaw")
                     if any(k in r for r in recent)}  # fmt: skip
            print(f"step {tr.step}: validation {v['val']:.4f} mm{' (best)' if v['best'] else ''}; "
                  + ", ".join(f"{k} {x:.4g}" for k, x in terms.items()) + f"; {v['wall_s']:.0f} s", flush=True)
    if tr.stopped:
        print(tr.stopped)
    print(f"best validation {tr.best['val']:.4f} mm at step {tr.best['step']}; {time.perf_counter() - t0:.0f} s")
    if a.out:
        a.out.write_text(json.dumps({"config": over, "identities": names, "history": tr.history}, indent=1))


if __name__ == "__main__":
    main()

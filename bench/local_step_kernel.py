"""The forward local step compiled (numba) against the whole-array torch operations, on the generator's solves.

    python bench/local_step_kernel.py [--identity id1] [--frames 150] [--config config.yaml]

Solves the first FRAMES training frames of a synthetic identity (its lattice, muscles, style and curves, warm
started along the sequences, IPC where the lips intersect: exactly what ``physface synth`` does) twice, with
``ShapeTargetingSim.use_kernel`` on and off, in one process on one torch thread. Prints the wall time of each, the
PD iterations and the largest difference of the solved faces.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import yaml
from physface.sim import ShapeTargetingSim
from physface.synth import physics as ph
from physface.synth.generate import SynthConfig, identity_physics, sample_curves, sample_style


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--identity", default="id1")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--config", default="config.yaml")
    args = ap.parse_args()
    torch.set_num_threads(1)
    with open(args.config) as fh:
        cfg = SynthConfig.from_dict(yaml.safe_load(fh)["synth"])
    b, seq = (v[: args.frames] for v in sample_curves(cfg, args.identity, "train"))
    act, ang, pro = sample_style(cfg, args.identity)(b)
    faces = {}
    for use in (True, False):  # the kernel first: its compile (or cache load) is inside its time
        ShapeTargetingSim.use_kernel = use
        phys = identity_physics(cfg, args.identity)
        jaw = ph.jaw_transforms(phys.frame, ang, pro)
        t0 = time.perf_counter()
        faces[use], info = phys.solve(act, jaw, seq)
        dt = time.perf_counter() - t0
        print(f"{'compiled' if use else 'torch   '}: {dt:7.2f} s for {len(b)} frames "
              f"({info['iterations'].sum()} PD iterations, {int(info['contact'].sum())} frames with IPC)")  # fmt: skip
    ShapeTargetingSim.use_kernel = True
    print(f"largest face difference: {np.abs(faces[True] - faces[False]).max():.2e} mm")


if __name__ == "__main__":
    main()

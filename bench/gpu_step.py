"""One end-to-end training step (tools/physface/train.py) timed per device on small synthetic identities.

Each identity is a box of tissue on a skull plate (2 mm voxels, as tests/test_train.py builds them), its captured
faces simulated from smooth volume-preserving actuations; the training settings are config.yaml's
``train_actuation`` without the inputs these identities lack (no expression basis, kernel mixing, physics-informed
start or validation split). Per device: the Trainer's set-up (one factorization per identity), one warm-up step,
then ``--steps`` timed steps (median and each). The same seed on every device: the same frames in the same order,
so the steps' position terms should agree up to float32 round-off (listed, not asserted).

    python bench/gpu_step.py --devices cpu,cuda --out step.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from fields import synchronize  # bench/, beside this script

ROOT = Path(__file__).resolve().parents[1]


def box(lo, hi, subdivide: int) -> tuple[np.ndarray, np.ndarray]:
    """The closed surface of the box [lo, hi] [mm], each triangle split into four ``subdivide`` times: (V, F)."""
    import trimesh

    m = trimesh.creation.box(bounds=np.array([lo, hi], np.float64))
    for _ in range(subdivide):
        m = m.subdivide()
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def synthetic_identity(name: str, size, frames: int, seed: int, spacing_mm: float = 2.0):
    """A box face of ``size`` [mm] on a skull plate, its faces simulated (on the CPU) from random combinations of a
    contraction and a shear mode, modulated along x."""
    from physface.sim import ShapeTargetingSim, SimConfig
    from physface.simulate import BoneAttachment
    from physface.train import IdentityData
    from physface.voxelize import VoxelizeConfig, voxelize

    face = box((0.0, 0.0, 0.0), size, subdivide=4)
    skull = box((1.0, 1.0, 0.5), (size[0] - 1.0, size[1] - 1.0, 2.0), subdivide=3)
    mesh, emb, _ = voxelize(face, skull, None, VoxelizeConfig(spacing_mm=spacing_mm))
    bones = BoneAttachment.from_embedding(mesh, emb)
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-6), attachment=bones.W)
    rng = np.random.default_rng(seed)
    b = rng.random((frames, 2))
    S1 = np.diag([0.15, -0.075, -0.075])
    S2 = np.array([[0, 0.1, 0], [0.1, 0, 0], [0, 0, 0]])
    wave = 1.0 + 0.5 * np.sin(mesh.gauss_points()[..., 0] / (0.25 * size[0]))[None, :, :, None, None]
    S = (b[:, 0, None, None] * S1 + b[:, 1, None, None] * S2)[:, None, None] * wave  # (T,H,8,3,3)
    x, _, _ = sim.forward(torch.linalg.matrix_exp(torch.as_tensor(S)), bones.targets(None, frames))
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    faces = np.stack([W @ xi for xi in x.numpy()])
    jaws = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
    data = IdentityData(name=name, hexmesh=mesh, embedding=emb, faces=emb.faces["face"], jaw_frame=np.eye(4),
                        frames_face=faces, frames_jaw=jaws, weights=b, lattice_fit=x.numpy())  # fmt: skip
    meta = {
        "hexes": mesh.n_hexes,
        "nodes": mesh.n_nodes,
        "face_vertices": int(W.shape[0]),
        "bone_vertices": bones.W.shape[0],
    }
    return data, meta


def train_config(steps: int):
    from physface.train import TrainConfig

    base = yaml.safe_load((ROOT / "config.yaml").read_text())["train_actuation"]
    net = {k: v for k, v in base["network"].items() if k not in ("basis_mixing", "basis_components")}
    over = dict(base, steps=steps, network=net, expression_basis=False, kernel_mixing=False, fit_steps=0,
                val_sequences=0)  # fmt: skip
    return TrainConfig.from_dict(over)


def time_device(identities, cfg, device: torch.device, steps: int) -> dict:
    from physface.train import Trainer

    synchronize(device)
    t0 = time.perf_counter()
    tr = Trainer(identities, cfg, device=device)
    synchronize(device)
    out = {"device": str(device), "setup_s": time.perf_counter() - t0, "backend": tr.ids[0].sim.factor.backend}
    if device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(device)
        torch.cuda.reset_peak_memory_stats(device)
    records, walls = [], []
    for _ in range(steps + 1):  # the first one warms up (allocations, kernels' first launch)
        synchronize(device)
        t1 = time.perf_counter()
        rec = tr.train_step()
        synchronize(device)
        walls.append(time.perf_counter() - t1)
        records.append(rec)
    keys = ("seconds_sim_forward", "seconds_sim_backward", "seconds_network", "pd_iterations")
    out.update(
        warmup_step_s=walls[0],
        step_s_median=statistics.median(walls[1:]),
        step_s=walls[1:],
        **{f"{k}_median": statistics.median(r[k] for r in records[1:]) for k in keys},
        position=[r["position"] for r in records],
    )
    if device.type == "cuda":
        out["peak_gpu_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", default="cpu,cuda", help="comma-separated torch devices, timed in this order")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per device (after one warm-up step)")
    ap.add_argument("--identities", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8, help="captured frames per identity")
    ap.add_argument("--size", default="40,32,24", help="face box per identity [mm], x,y,z (2 mm voxels)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    size = tuple(float(s) for s in a.size.split(","))
    devices = [torch.device(d) for d in dict.fromkeys(a.devices.split(","))]
    for d in devices:
        if d.type == "cuda" and not torch.cuda.is_available():
            raise SystemExit(f"--devices {d}: torch {torch.__version__} sees no CUDA device")
    t0 = time.perf_counter()
    ids, meta = [], []
    for i in range(a.identities):
        data, m = synthetic_identity(f"id{i}", (size[0] + 2.0 * i, *size[1:]), a.frames, seed=i)
        ids.append(data)
        meta.append(m)
    cfg = train_config(a.steps + 1)
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "threads": a.threads,
        "identities": meta,
        "frames_per_step": cfg.identities_per_step * cfg.frames_per_identity,
        "network": cfg.network,
        "simulate": cfg.simulate,
        "data_s": time.perf_counter() - t0,
        "devices": [time_device(ids, cfg, d, a.steps) for d in devices],
    }
    if len(res["devices"]) > 1:
        p = np.array([r["position"] for r in res["devices"]])
        res["position_max_rel_diff"] = float((np.abs(p - p[0]).max(0) / np.abs(p[0])).max())
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        a.out.write_text(text)


if __name__ == "__main__":
    main()

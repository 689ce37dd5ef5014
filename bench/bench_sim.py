"""Benchmark of the shape-targeting simulator on the standard boxes (see bench/RESULTS.md).

Per box (2 mm voxels, x = 0 face fixed, smooth random actuation A = expm(S) with eigenvalues in [0.8, 1.25]):
factorization per backend; one PD iteration split into local step / right-hand side / solve; iterations and
time to a relative gradient norm of 1e-6 from rest and from a warm start (the solution for the 5%-perturbed
field); adjoint time to 1e-6; peak memory. And the naive baseline in the same run: a generic batched SVD polar,
scipy's SuperLU, plain (unaccelerated) PD.

    python bench/bench_sim.py                 # all sizes, each in its own process, writes bench/results.json
    python bench/bench_sim.py --size 10.8k    # one size, prints JSON
    python bench/bench_sim.py --size 41.5k --device cpu --device cuda   # forward and adjoint per device, JSON
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent


def timed(fn, repeat=5):
    fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    return (time.perf_counter() - t0) / repeat, out


def run_size(name: str, plain_cap: int, anderson: int) -> dict:
    from fields import box_problem
    from physface import polar as pol
    from physface.actuation import smooth_random_actuation
    from physface.linsolve import Factor, cholmod_available
    from physface.sim import ShapeTargetingSim, SimConfig

    mesh, fixed = box_problem(name)
    out = {"size": name, "hexes": mesh.n_hexes, "nodes": mesh.n_nodes, "gauss_points": 8 * mesh.n_hexes}
    cfg = SimConfig(rtol=1e-6, adjoint_rtol=1e-6, anderson=anderson, max_iter=5000)
    sim = ShapeTargetingSim(mesh, cfg, fixed_nodes=fixed)
    out["backend"] = sim.factor.backend
    K = sim.K_ff_scipy
    factor = {}
    for be in ("cholmod", "cholespy", "superlu"):
        if be == "cholmod" and not cholmod_available():
            continue
        f = Factor(K, be)
        b = torch.randn(K.shape[0], 3, dtype=torch.float64)
        t_solve, _ = timed(lambda f=f, b=b: f.solve(b), 3)
        factor[be] = {"factor_s": f.factor_seconds, "solve3_ms": 1e3 * t_solve}
        del f
    out["factorization"] = factor

    A = smooth_random_actuation(mesh, seed=0)
    A_pert = smooth_random_actuation(mesh, seed=0, scale=1.05)
    t0 = time.perf_counter()
    sim.forward(A)  # first call: also pays for first-touch memory
    out["forward_first_call_s"] = time.perf_counter() - t0
    x, info, eq = sim.forward(A)
    out["forward"] = {
        "iterations": int(info.iterations[0]),
        "seconds": info.seconds["total"],
        "local_s": info.seconds["local"],
        "solve_s": info.seconds["solve"],
        "residual": float(info.residual[0]),
        "safeguard_rejections": info.safeguard_rejections,
    }
    sweep = {}
    for m in (5, 10, 15):
        if m == anderson:
            continue
        s_m = ShapeTargetingSim(mesh, SimConfig(rtol=1e-6, anderson=m, max_iter=5000), fixed_nodes=fixed)
        _, info_m, _ = s_m.forward(A)
        sweep[m] = {"iterations": int(info_m.iterations[0]), "seconds": info_m.seconds["total"]}
        del s_m
    out["anderson_sweep"] = sweep
    xp, _, _ = sim.forward(A_pert)
    xw, infow, _ = sim.forward(A, x0=xp)
    out["warm"] = {
        "iterations": int(infow.iterations[0]),
        "seconds": infow.seconds["total"],
        "max_diff_mm": float((xw - x).abs().max()),
    }
    g = torch.randn_like(x)
    t0 = time.perf_counter()
    lam, st = sim.adjoint(eq, g)
    out["backward"] = {
        "seconds": time.perf_counter() - t0,
        "cg_iterations": int(st["iterations"][0]),
        "fallbacks": st["fallbacks"],
    }
    sim.parameter_gradients(eq, lam)
    out["backward"]["with_parameter_gradients_s"] = time.perf_counter() - t0

    # one PD iteration, split (at the converged state, warm polar as in late iterations)
    Ac, p = sim._prepare(A, None)
    F = sim.deformation_gradient(x)
    R = eq.R

    def local():
        M = pol.matmul(sim.deformation_gradient(x), Ac)
        Rn, _ = pol.polar_rotation(M, R, tol=sim.polar_tol)
        return pol.matmul(Rn, Ac)

    t_local, P = timed(local)
    t_rhs, b = timed(lambda: sim.divergence(P)[:, sim.free] - sim.fixed_coupling)
    t_solve, _ = timed(lambda: sim._solve(b))
    M = pol.matmul(F, Ac)
    t_polar_cold, _ = timed(lambda: pol.polar_rotation(M, tol=sim.polar_tol))
    t_polar_warm, _ = timed(lambda: pol.polar_rotation(M, R, tol=sim.polar_tol))
    t_svd, _ = timed(lambda: pol._svd_rotation(M.reshape(3, 3, -1)), 3)
    out["iteration_ms"] = {
        "local": 1e3 * t_local,
        "rhs": 1e3 * t_rhs,
        "solve": 1e3 * t_solve,
        "polar_closed_form_cold": 1e3 * t_polar_cold,
        "polar_warm": 1e3 * t_polar_warm,
        "polar_batched_svd": 1e3 * t_svd,
    }

    # naive baseline: plain PD iteration count (our kernels), SVD polar and SuperLU per iteration
    plain = ShapeTargetingSim(mesh, SimConfig(rtol=1e-6, anderson=0, max_iter=plain_cap), fixed_nodes=fixed)
    _, info0, _ = plain.forward(A, raise_on_failure=False)
    its0 = int(info0.iterations[0])
    naive_iter_s = (t_local - t_polar_warm + t_svd) + t_rhs + factor["superlu"]["solve3_ms"] / 1e3
    out["naive"] = {
        "plain_pd_iterations": its0,
        "plain_pd_converged": bool(info0.converged[0]),
        "plain_pd_residual": float(info0.residual[0]),
        "plain_pd_seconds": info0.seconds["total"],
        "iteration_s_svd_superlu": naive_iter_s,
        "forward_s_estimate": factor["superlu"]["factor_s"] + its0 * naive_iter_s,
    }
    out["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def run_device(name: str, device: torch.device, anderson: int) -> tuple[dict, torch.Tensor]:
    """The box's simulator on ``device`` (the default backend there): set-up with the factorization, forward to a
    relative gradient norm of 1e-6 from rest (first and second call) and warm-started, the adjoint to 1e-6 with
    the parameter gradients. Returns the figures and the solution (on the CPU)."""
    from fields import box_problem, synchronize
    from physface.actuation import smooth_random_actuation
    from physface.sim import ShapeTargetingSim, SimConfig

    mesh, fixed = box_problem(name)
    out = {"device": str(device), "size": name, "hexes": mesh.n_hexes, "nodes": mesh.n_nodes}
    if device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(device)
        torch.cuda.reset_peak_memory_stats(device)
    cfg = SimConfig(rtol=1e-6, adjoint_rtol=1e-6, anderson=anderson, max_iter=5000)
    synchronize(device)
    t0 = time.perf_counter()
    sim = ShapeTargetingSim(mesh, cfg, fixed_nodes=fixed, device=device)
    synchronize(device)
    out.update(setup_s=time.perf_counter() - t0, backend=sim.factor.backend, factor_s=sim.factor.factor_seconds)
    A = smooth_random_actuation(mesh, seed=0).to(device)
    A_pert = smooth_random_actuation(mesh, seed=0, scale=1.05).to(device)
    t0 = time.perf_counter()
    sim.forward(A)  # first call: also pays for first-touch memory (and kernel loading on a GPU)
    synchronize(device)
    out["forward_first_call_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    x, info, eq = sim.forward(A)
    synchronize(device)
    out["forward"] = {
        "seconds": time.perf_counter() - t0,
        "iterations": int(info.iterations[0]),
        "local_s": info.seconds["local"],
        "solve_s": info.seconds["solve"],
        "residual": float(info.residual[0]),
        "safeguard_rejections": info.safeguard_rejections,
    }
    xp, _, _ = sim.forward(A_pert)
    synchronize(device)
    t0 = time.perf_counter()
    xw, infow, _ = sim.forward(A, x0=xp)
    synchronize(device)
    out["warm"] = {
        "seconds": time.perf_counter() - t0,
        "iterations": int(infow.iterations[0]),
        "max_diff_mm": float((xw - x).abs().max()),
    }
    g = torch.randn(x.shape, dtype=x.dtype, generator=torch.Generator().manual_seed(0)).to(device)
    synchronize(device)
    t0 = time.perf_counter()
    lam, st = sim.adjoint(eq, g)
    synchronize(device)
    out["backward"] = {
        "seconds": time.perf_counter() - t0,
        "cg_iterations": int(st["iterations"][0]),
        "fallbacks": st["fallbacks"],
    }
    sim.parameter_gradients(eq, lam)
    synchronize(device)
    out["backward"]["with_parameter_gradients_s"] = time.perf_counter() - t0
    if device.type == "cuda":
        out["peak_gpu_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return out, x.cpu()


def run_devices(name: str, devices: list[str], anderson: int) -> dict:
    """:func:`run_device` for each device in turn, and how far their solutions are apart."""
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "anderson": anderson,
        "devices": [],
    }
    xs = []
    for d in dict.fromkeys(devices):
        dev = torch.device(d)
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise SystemExit(f"--device {d}: torch {torch.__version__} sees no CUDA device")
        out, x = run_device(name, dev, anderson)
        res["devices"].append(out)
        xs.append(x)
    if len(xs) > 1:
        res["max_diff_to_first_mm"] = [float((x - xs[0]).abs().max()) for x in xs[1:]]
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=["1k", "10.8k", "41.5k"], default=None)
    ap.add_argument("--plain-cap", type=int, default=3000, help="iteration cap of the plain-PD baseline")
    ap.add_argument("--anderson", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="the JSON file [bench/results.json; with --device: none, stdout]")
    ap.add_argument(
        "--device", action="append", default=None, help="with --size: forward and adjoint alone, per device (repeat)"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.device:
        if not args.size:
            ap.error("--device needs --size")
        sys.path.insert(0, str(HERE))
        text = json.dumps(run_devices(args.size, args.device, args.anderson), indent=1)
        print(text)
        if args.out:
            Path(args.out).write_text(text)
        return
    if args.size:
        sys.path.insert(0, str(HERE))
        print(json.dumps(run_size(args.size, args.plain_cap, args.anderson)))
        return
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS=str(args.threads))
    results = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": args.threads,
        "torch": torch.__version__,
        "anderson": args.anderson,
        "sizes": [],
    }
    for size in ("1k", "10.8k", "41.5k"):
        proc = subprocess.run(
            [
                sys.executable,
                __file__,
                "--size",
                size,
                "--plain-cap",
                str(args.plain_cap),
                "--anderson",
                str(args.anderson),
                "--threads",
                str(args.threads),
            ],
            capture_output=True,
            text=True,
            env=env,
            check=True,
        )
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        print(json.dumps(res, indent=1), flush=True)
        results["sizes"].append(res)
    Path(args.out or HERE / "results.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()

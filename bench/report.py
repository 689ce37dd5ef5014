"""Render bench/results.json (from bench_sim.py) as the tables of bench/RESULTS.md (printed to stdout)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

# the public C++ reference (DiffPD-derived, Eigen + OpenMP, L-BFGS forward to 1e-6) on this 2-core machine
REFERENCE = {"10.8k": {"factor_s": 3.7, "forward_s": 8.5, "backward_s": 3.0, "peak_mb": 1100},
             "41.5k": {"factor_s": 102.0, "forward_s": 41.0, "backward_s": 18.6, "peak_mb": 4400}}  # fmt: skip


def main(path=HERE / "results.json"):
    r = json.loads(Path(path).read_text())
    out = [f"Machine: {r['machine']}; torch {r['torch']} with {r['threads']} threads, OPENBLAS_NUM_THREADS=1; "
           f"Anderson history {r['anderson']}; float64; relative gradient norm 1e-6.", ""]  # fmt: skip
    out += ["| box | hexes | nodes | backend | factor s | forward s (its) | first call s | warm s (its) | "
            "backward s (CG its) | peak MB |", "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for s in r["sizes"]:
        f, w, b = s["forward"], s["warm"], s["backward"]
        out.append(f"| {s['size']} | {s['hexes']} | {s['nodes']} | {s['backend']} | "
                   f"{s['factorization'][s['backend']]['factor_s']:.3f} | {f['seconds']:.2f} ({f['iterations']}) | "
                   f"{s['forward_first_call_s']:.2f} | {w['seconds']:.2f} ({w['iterations']}) | "
                   f"{b['with_parameter_gradients_s']:.2f} ({b['cg_iterations']}) | {s['peak_mb']:.0f} |")  # fmt: skip
    out += ["", "Factorization of the (free-node) PD matrix and one 3-column solve, per backend:", "",
            "| box | CHOLMOD factor s / solve ms | cholespy factor s / solve ms | SuperLU factor s / solve ms |",
            "|---|---|---|---|"]  # fmt: skip
    for s in r["sizes"]:
        cells = []
        for be in ("cholmod", "cholespy", "superlu"):
            v = s["factorization"].get(be)
            cells.append("n/a" if v is None else f"{v['factor_s']:.3f} / {v['solve3_ms']:.1f}")
        out.append(f"| {s['size']} | " + " | ".join(cells) + " |")
    out += ["", "One PD iteration (ms), and the polar decomposition of all Gauss points alone:", "",
            "| box | Gauss points | local step | right-hand side | solve | polar cold | polar warm | batched SVD |",
            "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for s in r["sizes"]:
        i = s["iteration_ms"]
        cells = [i[k] for k in ("local", "rhs", "solve", "polar_closed_form_cold", "polar_warm", "polar_batched_svd")]
        out.append(f"| {s['size']} | {s['gauss_points']} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
    out += [
        "",
        "Anderson history size (forward from rest, iterations / seconds):",
        "",
        "| box | " + " | ".join(f"m = {m}" for m in (5, r["anderson"], 15)) + " |",
        "|---|---|---|---|",
    ]
    for s in r["sizes"]:
        sw = dict(s["anderson_sweep"])
        sw[str(r["anderson"])] = {"iterations": s["forward"]["iterations"], "seconds": s["forward"]["seconds"]}
        out.append(f"| {s['size']} | " + " | ".join(f"{sw[str(m)]['iterations']} / {sw[str(m)]['seconds']:.2f}"
                                                   for m in (5, r["anderson"], 15)) + " |")  # fmt: skip
    out += ["", "Naive baseline in the same run: plain PD (no acceleration; iterations measured with our kernels), "
            "a generic batched SVD polar and SuperLU solves. Its forward time is SuperLU's factorization plus the "
            "measured plain-PD iteration count times the measured naive iteration time (local step with SVD polar "
            "+ right-hand side + SuperLU solve).", "",
            "| box | plain PD its | plain PD s (our kernels) | naive iteration s | naive forward s |",
            "|---|---|---|---|---|"]  # fmt: skip
    for s in r["sizes"]:
        n = s["naive"]
        conv = "" if n["plain_pd_converged"] else " (cap, not converged)"
        out.append(f"| {s['size']} | {n['plain_pd_iterations']}{conv} | {n['plain_pd_seconds']:.1f} | "
                   f"{n['iteration_s_svd_superlu']:.3f} | {n['forward_s_estimate']:.0f} |")  # fmt: skip
    out += [
        "",
        "Against the C++ reference (speed-up = reference / ours):",
        "",
        "| box | factor | forward | backward | peak memory |",
        "|---|---|---|---|---|",
    ]
    for s in r["sizes"]:
        ref = REFERENCE.get(s["size"])
        if not ref:
            continue
        fs = s["factorization"][s["backend"]]["factor_s"]
        out.append(f"| {s['size']} | {ref['factor_s'] / fs:.1f}x ({fs:.2f} s) | "
                   f"{ref['forward_s'] / s['forward']['seconds']:.1f}x ({s['forward']['seconds']:.2f} s) | "
                   f"{ref['backward_s'] / s['backward']['with_parameter_gradients_s']:.1f}x "
                   f"({s['backward']['with_parameter_gradients_s']:.2f} s) | {s['peak_mb']:.0f} MB vs "
                   f"{ref['peak_mb']} MB |")  # fmt: skip
    print("\n".join(out))


if __name__ == "__main__":
    main(*sys.argv[1:])

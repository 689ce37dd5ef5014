"""Summarize a DAG run: per rule the jobs, wall seconds (sum, max), peak RSS, from Snakemake's benchmark files;
the training time split from train_log.json files. Prints markdown.

    python bench/dag_report.py RUN_DIR

RUN_DIR is the Snakemake working directory (holding benchmarks/ and results/).
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path


def rule_table(run: Path) -> list[str]:
    rows = defaultdict(list)
    for tsv in sorted((run / "benchmarks").rglob("*.tsv")):
        rule = tsv.relative_to(run / "benchmarks").parts[0]
        with tsv.open() as f:
            rec = next(csv.DictReader(f, delimiter="\t"))
        rows[rule].append((tsv.relative_to(run / "benchmarks").with_suffix("").as_posix(), float(rec["s"]),
                           float(rec["max_rss"]), float(rec["cpu_time"])))  # fmt: skip
    out = ["| rule | jobs | wall s, sum | wall s, max (job) | CPU s, sum | peak RSS MB (job) |",
           "|---|---|---|---|---|---|"]  # fmt: skip
    for rule, jobs in rows.items():
        slow = max(jobs, key=lambda j: j[1])
        big = max(jobs, key=lambda j: j[2])
        out.append(f"| {rule} | {len(jobs)} | {sum(j[1] for j in jobs):.0f} | {slow[1]:.0f} ({slow[0]}) | "
                   f"{sum(j[3] for j in jobs):.0f} | {big[2]:.0f} ({big[0]}) |")  # fmt: skip
    return out


def training_table(run: Path) -> list[str]:
    out = ["| model | steps | s per step | network s | sim forward s | sim backward s | PD its | final position mm |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for log in sorted(run.glob("results/all/*/*/train_log.json")):
        h = json.loads(log.read_text())
        if not h:
            continue
        n = len(h)
        mean = {k: sum(r.get(k, 0.0) for r in h) / n for k in ("seconds", "seconds_network", "seconds_sim_forward",
                                                                  "seconds_sim_backward", "pd_iterations")}  # fmt: skip
        last = h[-10:]
        out.append(f"| {log.parent.parent.name}/{log.parent.name} | {n} | {mean['seconds']:.2f} | "
                   f"{mean['seconds_network']:.2f} | {mean['seconds_sim_forward']:.2f} | "
                   f"{mean['seconds_sim_backward']:.2f} | {mean['pd_iterations']:.1f} | "
                   f"{sum(r['position'] for r in last) / len(last):.3f} |")  # fmt: skip
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    args = ap.parse_args()
    print("\n".join(rule_table(args.run) + [""] + training_table(args.run)))


if __name__ == "__main__":
    main()

"""The test frames are read by evaluation alone: no training or tuning path opens test.npz or the truth."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = shutil.which("snakemake", path=os.path.dirname(sys.executable)) or shutil.which("snakemake")
TRAINING = ("physface fit-lattice", "physface train-actuation", "physface pretrain-mapping")


@pytest.mark.parametrize("configfile", ["config.yaml", "tests/e2e/config.yaml"])
def test_no_training_job_of_the_dag_reads_test_frames_or_truth(configfile, tmp_path):
    """Every job of the DAG (dry run, shell commands printed): the training stages' commands name no test.npz
    and no truth folder, while evaluation does read the test frames (so the check looks at the right text)."""
    if SNAKEMAKE is None:
        pytest.skip("snakemake is not installed")
    cmd = [SNAKEMAKE, "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(ROOT / configfile), "--directory",
           str(tmp_path), "-n", "-p", "--forceall", "all", "table1"]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    shells = [s for s in re.split(r"\n(?=\S)", out.stdout) if "physface " in s]
    training = [s for s in shells if any(t in s for t in TRAINING)]
    assert sum("physface train-actuation" in s for s in training) >= 8  # every Table 1 model and the fine-tuning
    assert sum("physface fit-lattice" in s for s in training) >= 3
    for s in training:
        assert "test.npz" not in s and "/truth" not in s, s[:500]
    assert any("physface evaluate-model" in s and "test.npz" in s for s in shells)


def test_the_tuning_script_reads_no_test_frames():
    src = (ROOT / "bench/short_training.py").read_text()
    assert "test.npz" not in src and "test_weights" not in src and "truth" not in src


def test_the_training_waits_for_no_test_frames(tmp_path):
    """The jobs a training needs (dry run of its model alone) make no test frames and project none: synth_test
    and project_blendshapes run beside it, and evaluation waits for them."""
    if SNAKEMAKE is None:
        pytest.skip("snakemake is not installed")

    def rules(target):
        cmd = [SNAKEMAKE, "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(ROOT / "config.yaml"),
               "--directory", str(tmp_path), "-n", "--forceall", target]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        return set(re.findall(r"^(?:local)?rule (\w+):", out.stdout, re.M))

    training = rules("results/all/train_actuation/CSWL/model.pt")
    assert {"synth", "project_train", "fit_lattice", "pretrain_mapping", "train_actuation"} <= training
    assert not training & {"synth_test", "project_blendshapes"}
    assert {"synth_test", "project_blendshapes"} <= rules("results/all/evaluate/models/CSWL/evaluation.json")

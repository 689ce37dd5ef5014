"""The workflow's cluster set-up: every rule declares its threads and resources, and the SLURM profile turns a
CUDA config into GPU requests for the learned stages (a dry run through Snakemake's SLURM executor)."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = shutil.which("snakemake", path=os.path.dirname(sys.executable)) or shutil.which("snakemake")
LEARNED = {"pretrain_mapping", "train_actuation", "finetune_contact", "evaluate_model", "evaluate_codes",
           "evaluate_cross", "infer"}


def _rules():
    """rule name -> its text, over the workflow's rule files."""
    out = {}
    for path in sorted((ROOT / "workflow/rules").glob("*.smk")):
        text = path.read_text()
        for m in re.finditer(r"(?m)^rule (\w+):\n(.*?)(?=^rule |\Z)", text, re.S):
            out[m.group(1)] = m.group(2)
    return out


def test_every_rule_declares_threads_memory_and_runtime():
    rules = _rules()
    assert {"synth", "voxelize", "train_actuation", "infer", "video", "evaluate"} <= set(rules)
    for name, body in rules.items():
        assert re.search(r"(?m)^    threads: \d+", body), name
        assert "mem_mb=" in body and "runtime=" in body, name
    for name in LEARNED:
        assert "gpu=GPUS" in rules[name] and "--device {params.device}" in rules[name], name


TORCH_STAGES = ("synth", "pretrain-mapping", "fit-lattice", "train-actuation", "evaluate-model", "evaluate-codes",
                "evaluate-cross", "infer")  # fmt: skip


def test_every_torch_stage_runs_with_the_threads_its_rule_declares():
    """A job's torch threads are its rule's ``threads`` (Snakemake's --set-threads reaches them), never the
    machine's core count: torch's threads collapse on a loaded machine."""
    seen = set()
    for name, body in _rules().items():
        for stage in TORCH_STAGES:
            if re.search(rf'"physface {stage} ', body):
                seen.add(stage)
                assert "--threads {threads}" in body, name
    assert seen == set(TORCH_STAGES)


@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_the_slurm_profile_requests_what_each_job_declares(tmp_path, device):
    if SNAKEMAKE is None:
        pytest.skip("snakemake is not installed")
    if importlib.util.find_spec("snakemake_executor_plugin_slurm") is None:
        pytest.skip("the SLURM executor plugin is not installed (pip install physface[slurm])")
    cmd = [SNAKEMAKE, "-n", "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(ROOT / "tests/e2e/config.yaml"),
           "--directory", str(tmp_path), "--workflow-profile", str(ROOT / "workflow/profiles/slurm"),
           "--config", f"device={device}", "--", "all"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = re.findall(r"rule (\w+):\n(.*?)(?=\n\n|\Z)", proc.stdout, re.S)
    assert jobs
    gpus = 1 if device == "cuda" else 0
    seen = set()
    for rule, body in jobs:
        res = re.search(r"resources: (.*)", body)
        if rule == "all" or res is None:
            continue
        seen.add(rule)
        values = dict(kv.split("=", 1) for kv in res.group(1).split(", "))
        assert int(values["mem_mb"]) >= 2000 and int(values["runtime"]) >= 10, (rule, values)
        if rule in LEARNED:
            assert values["gpu"] == str(gpus), (rule, values)
            assert f"--device {device}" in body, rule
        if rule == "train_actuation":
            assert values["mem_mb"] == "8000" and values["runtime"] == "120"
    assert {"synth", "train_actuation", "infer", "video"} <= seen


def test_imported_identities_are_imported_not_synthesized(tmp_path):
    """A mixed set (two synthetic, one capture folder, one ICT identity): synth runs for the synthetic ones only,
    import_capture and import_ict for theirs, training takes all four, the truth-based scores the synthetic two."""
    if SNAKEMAKE is None:
        pytest.skip("snakemake is not installed")
    folder = tmp_path / "anna"
    folder.mkdir()
    (folder / "capture.yaml").write_text("units: mm\n")
    rec = tmp_path / "take.csv"
    rec.write_text("Timecode\n")
    cfg = tmp_path / "mixed.yaml"
    cfg.write_text(f"""
imported:
  train:
    anna: {{source: capture, folder: {folder}}}
    ict0: {{source: ict, coefficients: [0.5, -0.5], recordings: [{rec}]}}
import_ict: {{facekit: /nowhere/FaceXModel, bones: /nowhere/bones}}
""")
    cmd = [SNAKEMAKE, "-n", "-p", "--snakefile", str(ROOT / "Snakefile"), "--configfile",
           str(ROOT / "tests/e2e/config.yaml"), str(cfg), "--directory", str(tmp_path / "run"), "--",
           "results/all/evaluate/main/table1.csv"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    out = proc.stdout
    jobs = re.findall(r"rule (\w+):\n(.*?)(?=\n\n|\Z)", out, re.S)
    by_rule = {}
    for rule, body in jobs:
        w = re.search(r"wildcards: identity=(\w+)", body)
        if w:
            by_rule.setdefault(rule, set()).add(w.group(1))
    import yaml

    synth = yaml.safe_load((ROOT / "tests/e2e/config.yaml").read_text())["synth"]
    # the held-out synthetic identity (id3) is evaluated too: a retargeting source and an unseen transfer target
    assert synth["identities"]["heldout"] == ["id3"]
    assert by_rule["synth"] == set(synth["identities"]["train"]) | {"id3"}
    assert by_rule["import_capture"] == {"anna"} and by_rule["import_ict"] == {"ict0"}
    assert {"anna", "ict0"} <= by_rule["project_blendshapes"]
    assert f"--folder {folder} --name anna" in out
    assert "--coefficient-list '0.5,-0.5'" in out and f"--recording {rec}" in out
    # the test frames' evaluation reads the training identities alone, the cross-identity scores the held-out
    # identity and the truth too
    ev = re.search(r"physface evaluate-model .*", out).group(0)
    assert "--identity anna" in ev and "--identity ict0" in ev and "--no-cross" in ev
    assert "--identity id3 " not in ev and "--transfer-truth" not in ev
    cross = re.search(r"physface evaluate-cross .*", out).group(0)
    assert "--identity anna" in cross and "--identity ict0" in cross
    assert "--transfer-truth anna=" not in cross and "--transfer-truth ict0=" not in cross
    assert "--identity id3 " in cross and "--weights results/id3/project_blendshapes/weights.npz" in cross
    assert "--transfer-truth id3=results/id3/truth/transfer.npz" in cross
    assert "--model-bases results/all/train_actuation/CSWL/bases.npz" in ev and "--model-bases" in cross


def test_the_training_identities_stages_run_before_the_held_out_ones(tmp_path):
    """Job priorities: every per-identity stage of a training identity, and the training, rank above the test
    frames and the held-out identity's stages, so that those run beside the training instead of before it; a
    training identity's capture above its other stages, so that every capture starts before any mapping or
    lattice fit; a training identity's test frames above the held-out identity's stages (its model's test-frame
    evaluation waits for them); a model's test-frame evaluation above its codes and cross-identity scores, which
    run beside it; and every job the tables need above the inference examples, so that a whole run (the default
    target) has its tables before its examples and videos."""
    if SNAKEMAKE is None:
        pytest.skip("snakemake is not installed")
    import snakemake.rules

    if not hasattr(snakemake.rules.Rule, "expand_priority"):
        pytest.skip("this Snakemake takes no function as a rule's priority (the workflow then runs without them)")
    import yaml

    # and a second held-out identity in no truth pair: nothing the tables need, so it ranks with the examples
    cfg = yaml.safe_load((ROOT / "tests/e2e/config.yaml").read_text())
    cfg["synth"]["identities"]["heldout"].append("id4")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    cmd = [SNAKEMAKE, "-n", "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(tmp_path / "config.yaml"),
           "--directory", str(tmp_path)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    priority = {}
    for rule, body in re.findall(r"rule (\w+):\n(.*?)(?=\n\n|\n\[|\Z)", proc.stdout + proc.stderr, re.S):
        w = re.search(r"wildcards: identity=(\w+)", body)
        p = re.search(r"priority: (\d+)", body)
        priority[(rule, w.group(1) if w else None)] = int(p.group(1)) if p else 0
    per_identity = {"synth": 4, "voxelize": 3, "project_train": 3, "project_blendshapes": 3, "pretrain_mapping": 3,
                    "synth_test": 2}  # fmt: skip
    for rule, rank in per_identity.items():
        if rule != "project_train":
            assert priority[(rule, "id3")] == 1, rule  # id3 is the tiny set's held-out identity, in its pairs
            assert priority[(rule, "id4")] == 0, rule
        for identity in ("id0", "id1", "id2"):
            assert priority[(rule, identity)] == rank, (rule, identity)
    assert all(priority[("fit_lattice", i)] == 3 for i in ("id0", "id1", "id2"))
    assert priority[("train_actuation", None)] == 3
    assert priority[("evaluate_model", None)] == 2
    assert priority[("evaluate_codes", None)] == priority[("evaluate_cross", None)] == priority[("evaluate", None)] == 1
    examples = {k: v for k, v in priority.items() if k[0] in ("infer", "video", "finetune_contact", "infer_summary")}
    assert {k[0] for k in examples} == {"infer", "video", "finetune_contact", "infer_summary"}
    assert set(examples.values()) == {0}
    assert min(v for k, v in priority.items() if k not in examples and k[0] != "all" and k[1] != "id4") == 1

"""The tiny DAG end to end: synthetic identities -> voxelize -> projection, mapping -> every Table 1 variant ->
evaluation, with Snakemake in a temporary directory; then the outputs hold real values."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = shutil.which("snakemake", path=os.path.dirname(sys.executable)) or shutil.which("snakemake")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    if SNAKEMAKE is None:
        pytest.skip("snakemake is not installed")
    # PHYSFACE_E2E_DIR: run (or finish) the DAG in that folder instead, e.g. to rerun the checks on a finished one
    given = os.environ.get("PHYSFACE_E2E_DIR")
    work = Path(given) if given else tmp_path_factory.mktemp("dag")
    cmd = [SNAKEMAKE, "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(ROOT / "tests/e2e/config.yaml"),
           "--directory", str(work), "--cores", "2", "all", "table1"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=2400)
    if proc.returncode != 0:
        logs = "\n".join(f"--- {p}\n{p.read_text()[-2000:]}" for p in sorted(work.glob("logs/*/*.log")))
        pytest.fail(f"snakemake failed:\n{proc.stderr[-4000:]}\n{logs}")
    return work


def test_every_identity_has_its_capture_lattice_weights_and_mapping(run):
    for ident in ("id0", "id1", "id2", "id3"):
        rep = json.loads((run / f"results/{ident}/voxelize/report.json").read_text())
        assert 50 < rep["n_hexes"] < 3000
        w = np.load(run / f"results/{ident}/project_blendshapes/weights.npz")
        assert w["train_weights"].shape[1] == 20 and w["train_weights"].min() >= 0 and w["train_weights"].max() <= 1
        m = json.loads((run / f"results/{ident}/pretrain_mapping/mapping_report.json").read_text())
        assert m["fold_fraction"] == 0.0


def test_table1_has_every_variant_and_the_rig(run):
    rows = {
        r["method"]: float(r["vertex_error_mm"])
        for r in csv.DictReader(open(run / "results/all/evaluate/table1/table1.csv"))
    }
    expect = {"Linear Blendshape Rig", "N", "CS", "CSL", "CSW", "CSWL", "displacement", "single-id0", "yang2022-id0"}
    assert set(rows) == expect
    # the rig row: the projection's own test residuals of the training identities, recomputed here
    res = np.concatenate([np.load(run / f"results/{i}/project_blendshapes/weights.npz")["test_residual_mm"]
                          for i in ("id0", "id1", "id2")])  # fmt: skip
    assert abs(rows["Linear Blendshape Rig"] - res.mean()) < 1e-6
    # a model's row: the mean of its per-frame errors, each frame scored against the noisy capture, so no model
    # can go below the capture noise (0.05 mm per coordinate: a mean distance of 0.08 mm); every physics model
    # starts from the identity's rig (expression_basis), so a few steps leave it near the rig
    noise_floor = 0.05 * np.sqrt(8 / np.pi)  # mean length of a 3-D Gaussian vector
    table = {r["method"]: r for r in csv.DictReader(open(run / "results/all/evaluate/table1/table1.csv"))}
    for name, value in rows.items():
        if name != "Linear Blendshape Rig":  # two seeds (tests/e2e/config.yaml): the mean and spread of their means
            means = []
            for model in (name, f"{name}-seed1"):
                e = np.load(run / f"results/all/evaluate/models/{model}/evaluation.npz")["frame_errors"]
                assert len(e) == (10 if name.startswith(("single", "yang")) else 30)
                means.append(e.mean())
            assert abs(value - np.mean(means)) < 1e-6 and table[name]["seeds"] == "2"
            assert abs(float(table[name]["seed_std_mm"]) - np.std(means, ddof=1)) < 1e-6
        assert 0.9 * noise_floor < value < 3.0 * rows["Linear Blendshape Rig"], (name, value, rows)
    # the seeds trained apart: seed 1's models differ from seed 0's
    logs = [json.loads((run / f"results/all/train_actuation/{m}/train_log.json").read_text())
            for m in ("CSWL", "CSWL-seed1")]  # fmt: skip
    first = [next(r["position"] for r in log if r["phase"] == "train") for log in logs]
    assert first[0] != first[1], first
    from physface.evaluate import disentanglement

    scores = json.loads((run / "results/all/evaluate/table1/disentanglement.json").read_text())
    # the codes, their scores and T-SNE: evaluate_codes' job, beside the test frames' (evaluate_model --no-codes)
    assert "codes" not in np.load(run / "results/all/evaluate/models/CSWL/evaluation.npz")
    ev = np.load(run / "results/all/evaluate/models/CSWL/codes.npz")
    assert ev["codes"].shape[0] == len(ev["labels"])
    assert sorted(np.unique(ev["labels"]).tolist()) == [0, 1, 2]  # every training style's codes
    again = disentanglement(ev["codes"], ev["labels"])
    assert scores["CSWL"]["knn_accuracy"] == pytest.approx(again["knn_accuracy"])
    assert scores["CSWL"]["silhouette"] == pytest.approx(again["silhouette"])
    # the T-SNE panel, made by the model's evaluation: every code where they are fewer than experiments.tsne_points
    assert len(ev["labels"]) < 6000 and np.array_equal(ev["embedding_index"], np.arange(len(ev["labels"])))
    assert ev["embedding"].shape == (len(ev["labels"]), 2)
    assert "embedding" not in np.load(run / "results/all/evaluate/models/CSWL-seed1/codes.npz")
    assert not (run / "results/all/evaluate/models/single-id0/codes.npz").exists()  # one identity: no styles
    assert (run / "results/all/evaluate/main/tsne.png").stat().st_size > 1000


def test_cross_identity_errors_for_every_multi_identity_model(run):
    rows = list(csv.DictReader(open(run / "results/all/evaluate/table1/cross_identity.csv")))
    got = {(r["model"], r["task"], r["target"], r["source"], r["heldout"]) for r in rows}
    multi = ("N", "CSWL", "N-seed1", "CSWL-seed1")  # experiments.cross_identity, with both seeds of Table 1
    # the rows: evaluate_cross's job (cross.json), beside the test frames' (evaluate_model --no-cross)
    for m in multi:
        folder = run / f"results/all/evaluate/models/{m}"
        assert json.loads((folder / "evaluation.json").read_text())["cross"] == []
        assert len(json.loads((folder / "cross.json").read_text())["cross"]) == 4
    assert not (run / "results/all/evaluate/models/CS/cross.json").exists()  # not in experiments.cross_identity
    # tests/e2e/config.yaml: id0 and id1 trained on; held-out id3 an unseen transfer target in id0's style (its own
    # lattice and mapping) and a retargeting source onto id0
    pairs = {("transfer", "id0", "id1", ""), ("retarget", "id0", "id1", ""), ("transfer", "id3", "id0", "target"),
             ("retarget", "id0", "id3", "source")}  # fmt: skip
    assert got == {(m, *p) for m in multi for p in pairs}
    for r in rows:
        assert 0 < float(r["error_mm"]) < 20 and r["frames"] == "10"
        base = r["own_style_error_mm"] if r["task"] == "transfer" and not r["heldout"] else r["rig_error_mm"]
        assert 0 < float(base) < 20
    # the baselines recomputed here from the stage files: the target's linear rig driven by the source's projected
    # test weights (retarget; a held-out transfer target: its own), and the target's own capture, each against
    # the generator's truth

    def rig(target, driver):
        V0 = np.load(run / f"results/{target}/capture/face.npz")["vertices"]
        E = np.load(run / f"results/{target}/capture/expressions.npz")["face"]
        b = np.load(run / f"results/{driver}/project_blendshapes/weights.npz")["test_weights"][:10]
        return V0[None] + np.einsum("tk,kvc->tvc", b, E - V0[None])

    def truth(r):
        t = np.load(run / f"results/{r['target']}/truth/{r['task']}.npz")
        return t["face"][list(t["sources"]).index(r["source"])]

    for r in rows:
        err = lambda a, b: pytest.approx(np.linalg.norm(a - b, axis=-1).mean(), abs=1e-5)  # noqa: E731
        if r["task"] == "retarget":
            assert float(r["rig_error_mm"]) == err(rig(r["target"], r["source"]), truth(r))
        else:
            own = np.load(run / f"results/{r['target']}/capture/test.npz")["face"][:10]
            assert float(r["style_gap_mm"]) == err(own, truth(r))
            if r["heldout"]:
                assert float(r["rig_error_mm"]) == err(rig(r["target"], r["target"]), truth(r))
    md = (run / "results/all/evaluate/table1/table1.md").read_text()
    for task in ("transfer", "retarget", "transfer, held-out target", "retarget, held-out source"):
        assert f"| CSWL | {task} | 1 |" in md, task


def test_inference_examples_are_intersection_free_with_ipc_and_show_each_effect(run):
    summary = json.loads((run / "results/all/infer/summary.json").read_text())
    assert set(summary) == {"id0", "id1", "id2"}
    for ident, s in summary.items():
        for task in ("reconstruct", "transfer", "retarget", "friction", "paralysis", "osteotomy", "press", "finetuned"):
            assert s[task]["ipc"]["intersecting_frames"] == 0, (ident, task)
            assert s[task]["ipc"]["frames"] == s[task]["noipc"]["frames"] == 10
        assert 0 < s["reconstruct"]["ipc"]["error_mm"] < 20
        assert s["transfer"]["run"]["style"] == {{"id0": "id1", "id1": "id2", "id2": "id0"}[ident]: 1.0}
        assert s["friction"]["effect"]["compared_with"] == "press"
        p = s["paralysis"]["effect"]
        assert p["paralysed_ratio"] < p["healthy_ratio"]
        assert s["press"]["run"]["jaw_close_deg"] == 8.0
        assert set(s["fig16"]) == {"before_ipc_mm", "with_ipc_mm", "finetuned_with_ipc_mm"}
        o = s["osteotomy"]["effect"]
        assert o["bone_shift_mm"] > 0 and o["chin_shift_mm"] > 0
    assert "| id0 | reconstruct | 10 |" in (run / "results/all/infer/summary.md").read_text()
    # every IPC output, checked here on the whole face surface with ipctk alone (not the project's count)
    import ipctk

    for path in sorted(run.glob("results/*/infer/*/anim.npz")):
        a = np.load(path)
        mesh = ipctk.CollisionMesh(np.asfortranarray(a["neutral"]), np.asfortranarray(ipctk.edges(a["faces"])),
                                   np.asfortranarray(a["faces"]))  # fmt: skip
        hit = [bool(ipctk.has_intersections(mesh, np.asfortranarray(f))) for f in a["face"]]
        assert not any(hit) and not a["intersecting"].any(), (path, sum(hit))
        noipc = np.load(path.with_name("anim_noipc.npz"))
        again = [bool(ipctk.has_intersections(mesh, np.asfortranarray(f))) for f in noipc["face"]]
        assert again == noipc["intersecting"].tolist(), path
    anim = np.load(run / "results/id0/infer/reconstruct/anim.npz")
    assert anim["face"].shape[0] == 10 and (run / "results/id0/infer/reconstruct/anim.exr").is_file()
    import imageio.v3 as iio

    for task in ("reconstruct", "press", "retarget"):  # every infer run has its video
        info = json.loads((run / f"results/id0/infer/{task}/video.mp4.json").read_text())
        want = ["linear rig", "model", "model + IPC"] if task == "retarget" else ["capture", "linear rig", "model",
                                                                                  "model + IPC"]  # fmt: skip
        assert info["panels"] == want and info["frames"] == 10
        assert iio.imread(run / f"results/id0/infer/{task}/video.mp4").shape[0] == 10
    from physface.export import read_usd_points

    usd_face, usd_jaw, _ = read_usd_points(run / "results/id0/infer/reconstruct/anim.usdc")
    np.testing.assert_allclose(usd_face, anim["face"], atol=1e-4)
    np.testing.assert_allclose(usd_jaw, anim["jaw"], atol=1e-6)


def test_training_logs_and_a_rerun_has_nothing_to_do(run):
    folder = run / "results/all/train_actuation/CSWL"
    log = json.loads((folder / "train_log.json").read_text())
    phases = [r["phase"] for r in log]
    assert phases.count("fit") == 4 and phases.count("train") == 3  # the regression, then end to end
    assert all(r["pd_iterations"] > 0 for r in log if r["phase"] == "train")
    val = [r for r in log if r["phase"] == "validation"]
    assert [r["step"] for r in val] == [4, 6, 7] and all(0 < r["val"] < 20 for r in val)
    meta = json.loads((folder / "model.json").read_text())
    assert meta["best"]["val_mm"] == min(r["val"] for r in val) and meta["val_frames"]["id0"] == 10
    assert (folder / "train_curve.png").stat().st_size > 1000
    # the model starts from each identity's rig: its styles' actuation and jaw bases are written with it
    assert meta["config"]["expression_basis"]
    bases = np.load(folder / "bases.npz")
    assert sorted(bases["names"].tolist()) == ["id0", "id1", "id2"]
    B, X = bases["basis_id0"], bases["X_id0"]
    # K = 20 expressions + network.basis_components 4 rows
    assert B.shape == (24, len(X), 6) and 0.01 < np.abs(B).max() < 5 and bases["jaw_id0"].shape == (20, 6)
    # kernel_mixing: the map of each style, here the rig c = [b, 0] (20 training frames, 10 of them held, are too
    # few beside the held ones for 21 weights)
    assert bases["kernel_id0_anchors"].shape == (20, 20) and bases["kernel_id0_alpha"].shape == (20, 24)
    lin = bases["kernel_id0_lin"]
    assert lin.shape == (21, 24) and np.array_equal(lin[1:, :20], np.eye(20)) and not lin[0].any()
    assert not lin[1:, 20:].any() and not bases["kernel_id0_alpha"].any()
    fit = json.loads((run / "results/id0/fit_lattice/report.json").read_text())
    assert fit["n_frames"] == 30 and 0 < fit["face_error_mm"] < 1.0
    proc = subprocess.run([SNAKEMAKE, "--snakefile", str(ROOT / "Snakefile"), "--configfile",
                           str(ROOT / "tests/e2e/config.yaml"), "--directory", str(run), "-n", "all", "table1"],
                          capture_output=True, text=True)  # fmt: skip
    assert "Nothing to be done" in proc.stdout + proc.stderr


def test_the_snakemake_report_holds_table1_and_the_videos_and_opens_in_a_browser(run, tmp_path):
    """`snakemake --report report.html` on the finished DAG: the categories of the results, Table 1's CSV and
    every infer run's MP4 embedded; headless Chromium (Debian's chromium) renders the page and lists them."""
    import re

    report = run / "report.html"
    cmd = [SNAKEMAKE, "--snakefile", str(ROOT / "Snakefile"), "--configfile", str(ROOT / "tests/e2e/config.yaml"),
           "--directory", str(run), "--report", str(report)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    html = report.read_text()
    videos = re.findall(r'"mime_type": "video/mp4", "job_properties": \{"rule": "video", "wildcards": "([^"]+)"', html)
    assert len(videos) == 3 * 8 and "identity=id1, task=press" in videos  # 3 identities x 8 infer tasks
    assert html.count('"mime_type": "text/csv"') >= 3  # Table 1 (main, table1) and the infer summary at least
    assert "data:video/mp4;" in html
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (apt-get install chromium): the page was not opened in a browser")
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=8000", "--window-size=1280,900"]
    shot = tmp_path / "report.png"
    subprocess.run([chromium, *flags, f"--screenshot={shot}", report.as_uri()], capture_output=True, timeout=180)
    assert shot.is_file() and shot.stat().st_size > 20000
    dom = subprocess.run([chromium, *flags, "--dump-dom", report.as_uri()], capture_output=True, text=True,
                         timeout=180).stdout  # fmt: skip
    for category in ("Table 1", "Videos", "Inference", "Training curves", "Identities"):
        assert category in dom, category


def _help_example(command: str) -> str:
    """The Example block of a command's --help (its lines indented under 'Example:'), as a shell script."""
    exe = shutil.which("physface", path=os.path.dirname(sys.executable)) or "physface"
    text = subprocess.run([exe, command, "--help"], capture_output=True, text=True, check=True).stdout
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == "Example:") + 1
    block = []
    for line in lines[start:]:
        if line.strip() and not line.startswith("      "):
            break
        block.append(line[6:])
    return "\n".join(block).strip() + "\n"


CAPTURE = [f"capture/{k}.npz" for k in ("face", "skull", "mandible", "template", "meta", "expressions", "train",
                                          "test")] + ["capture/contact_sheet.png"]  # fmt: skip
TRUTH = [f"truth/{k}.npz" for k in ("identity", "style", "muscles", "hexmesh", "expressions", "train", "test",
                                    "transfer", "retarget")]  # fmt: skip
EVALUATE = ["table1.csv", "table1.md", "errors.npz", "scatter.png", "tsne.png", "disentanglement.json",
            "cross_identity.csv"]  # fmt: skip
INFER = ["anim.npz", "anim_noipc.npz", "anim.exr", "anim.exr.json", "anim.usdc", "strip.png", "report.json",
         "frames/frame_0000.obj"]  # fmt: skip
DATA = ROOT.parent / "shared" / "data"  # the shared data sets (tests/test_livelink.py finds them there too)


def _run_example(command: str, cwd: Path, replacements: dict[str, str], outputs: list[str]) -> None:
    """Paste `command`'s --help example into bash in `cwd`, each key of `replacements` replaced once by its value
    (what makes it quick): it exits 0 and writes each of `outputs` (paths under `cwd`, removed first, so that the
    example has to make them) as a non-empty file."""
    script = _help_example(command)
    assert "..." not in script, script
    for old, new in replacements.items():
        assert old in script, (command, old)
        script = script.replace(old, new, 1)
    assert outputs, command
    for out in outputs:
        (cwd / out).unlink(missing_ok=True)
    env = {**os.environ, "PATH": os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""),
           "OMP_NUM_THREADS": "1"}  # fmt: skip
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=900)  # fmt: skip
    assert proc.returncode == 0, f"{script}\n{proc.stderr[-3000:]}"
    missing = [out for out in outputs if not (cwd / out).is_file() or (cwd / out).stat().st_size == 0]
    assert not missing, f"{command}: the example left {missing} missing or empty\n{script}\n{proc.stderr[-3000:]}"


# the examples that run on the tiny DAG's files as they are (in a copy of its results), with what makes them quick
EXAMPLES = {
    "fit-lattice": {}, "project-blendshapes": {}, "evaluate-model": {}, "evaluate-codes": {}, "evaluate-cross": {},
    "evaluate": {}, "evaluate-report": {},
    "render-video": {}, "infer-summary": {}, "infer": {"--out-dir": "--frames 3 --out-dir"},
    "train-actuation": {"for i in id0 id1 id2": "for i in id0",
                        '"fit_steps": 1000': '"fit_steps": 2, "steps": 1, "fit_frames": 2, "fit_points": 256, '
                                             '"val_frames": 1, "identities_per_step": 1'},
    "synth": {'{"seed": 0}': '{"seed": 0, "n_train_frames": 4, "n_test_frames": 2, "sequence_frames": 2, '
                             '"pair_frames": 2, "face_vertices": 1200, "bone_vertices": 400, "sim_spacing_mm": 12.0, '
                             '"contact_sheet": false}'},
    "voxelize": {}, "simulate": {},
    "pretrain-mapping": {
        "--out-model": """--config '{"steps": 50, "n_samples": 256, "eval_samples": 1000}' --out-model"""},
    "import-livelink": {"--out-dir": "--frames 3 --out-dir"},
}  # fmt: skip
# the files each example writes (those its help and data_layout.md name)
OUTPUTS = {
    "fit-lattice": ["results/id0/fit_lattice/lattice_fit.npz", "results/id0/fit_lattice/report.json"],
    "project-blendshapes": ["results/id0/project_blendshapes/weights.npz"],
    "evaluate-model": [f"results/all/evaluate/models/CSWL/evaluation.{x}" for x in ("npz", "json")],
    "evaluate-codes": [f"results/all/evaluate/models/CSWL/codes.{x}" for x in ("npz", "json")],
    "evaluate-cross": ["results/all/evaluate/models/CSWL/cross.json"],
    "evaluate": [f"results/all/evaluate/main/{f}" for f in EVALUATE],
    "evaluate-report": [f"results/all/evaluate/main/{f}" for f in EVALUATE],
    "render-video": [f"results/id0/infer/reconstruct/video.mp4{x}" for x in ("", ".json")],
    "infer-summary": ["results/all/infer/summary.json", "results/all/infer/summary.md"],
    "infer": [f"results/id0/infer/transfer_id1/{f}" for f in INFER],
    "train-actuation": [f"results/all/train_actuation/CSWL/{f}" for f in ("model.pt", "model.json", "train_log.json",
                                                                          "train_curve.png", "bases.npz")],
    "synth": [f"results/id0/{f}" for f in CAPTURE + TRUTH],
    "voxelize": [f"results/id0/voxelize/{f}" for f in ("hexmesh.npz", "embedding.npz", "lattice.vtu")],
    "simulate": ["A.npz", "jaw.npz", "sim.npz"],
    "pretrain-mapping": [f"results/id0/pretrain_mapping/{f}" for f in ("mapping.pt", "mapping.json",
                                                                         "mapping_report.json")],
    "import-livelink": ["results/id0/livelink/happy.npz", *(f"results/id0/infer/happy/{f}" for f in INFER)],
}  # fmt: skip
# the shared data an example reads, under the name it gives them
SHARED = {"import-livelink": {"Happy.csv.gz": "neurosync_livelink_arkit/Happy_Happy.csv.gz"}}


@pytest.mark.parametrize("command", sorted(EXAMPLES))
def test_the_help_examples_run(run, tmp_path, command):
    """Each command's --help example, pasted into a shell in a copy of the tiny DAG's folder, exits 0 and writes
    the files it names."""
    for name, source in SHARED.get(command, {}).items():
        if not (DATA / source).is_file():
            pytest.skip(f"the example reads {source}, a shared data set absent under {DATA}")
        os.symlink(DATA / source, tmp_path / name)
    shutil.copytree(run / "results", tmp_path / "results")
    _run_example(command, tmp_path, EXAMPLES[command], OUTPUTS[command])

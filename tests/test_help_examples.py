"""The --help examples that need no tiny DAG: the importers, on a capture folder written here or on the shared
data sets; and every command's example run by some test (here or in tests/test_e2e.py)."""

from __future__ import annotations

import json
import os
import shutil

import pytest
from physface.cli import COMMANDS
from test_capture_import import _capture_folder
from test_e2e import CAPTURE, DATA, EXAMPLES, _run_example

IMPORTED = [*CAPTURE, "capture/import_report.json"]
# the shared data the import-ict example reads, under the names it gives them
ICT_INPUTS = {"ICT-FaceKit/FaceXModel": "ict_facekit/FaceXModel", "artisynth_jaw_bones": "artisynth_jaw_bones",
              "sample_identity_coeffs.json": "ict_facekit/sample_identity_coeffs.json",
              "a.csv.gz": "neurosync_livelink_arkit/Angry_MySlate_164_iPhone_cal.csv.gz",
              "b.csv.gz": "neurosync_livelink_arkit/Sad_MySlate_167_iPhone_cal.csv.gz"}  # fmt: skip
HERE = ("import-capture", "import-ict")


def test_every_command_has_its_example_run():
    """Each command of `physface --help` is in tests/test_e2e.py's EXAMPLES (on the tiny DAG) or here."""
    assert sorted(COMMANDS) == sorted(set(EXAMPLES) | set(HERE))


def test_the_import_capture_example_runs(tmp_path):
    """A capture folder (tests/test_capture_import.py's sphere head) at the example's captures/anna."""
    folder = _capture_folder(tmp_path / "made")[0]
    (tmp_path / "captures").mkdir()
    shutil.move(folder, tmp_path / "captures" / "anna")
    _run_example("import-capture", tmp_path, {}, [f"results/anna/{f}" for f in IMPORTED])
    report = json.loads((tmp_path / "results/anna/capture/import_report.json").read_text())
    assert report["identity"] == "anna"


def test_the_import_ict_example_runs(tmp_path):
    """The shared ICT-FaceKit, ArtiSynth bones and two Live Link recordings, a few frames of each."""
    absent = [source for source in ICT_INPUTS.values() if not (DATA / source).exists()]
    if absent:
        pytest.skip(f"the example reads shared data absent under {DATA}: {', '.join(absent)}")
    for name, source in ICT_INPUTS.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(DATA / source, tmp_path / name)
    quick = {"--out-capture": """--config '{"max_frames_per_recording": 4}' --out-capture"""}
    _run_example("import-ict", tmp_path, quick, [f"results/ict0/{f}" for f in IMPORTED])
    report = json.loads((tmp_path / "results/ict0/capture/import_report.json").read_text())
    assert report["identity"] == "ict0" and report["source"] == "ict"

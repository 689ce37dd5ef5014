"""Live Link Face CSVs to an identity's blendweights: name mapping, frame times, head pose, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from physface.cli import main
from physface.io import InputError, load_npz, save_npz
from physface.livelink import arkit_to_rig_names, head_transforms, read_recording, to_rig

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
LIVELINK = DATA / "neurosync_livelink_arkit"
ICT = DATA / "ict_facekit" / "FaceXModel"


def _csv(path, rows, extra=("HeadYaw", "HeadPitch", "HeadRoll")):
    header = ["Timecode", "BlendshapeCount", "JawOpen", "MouthSmileLeft", "BrowInnerUp", "TongueOut", *extra]
    lines = [",".join(header)] + [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_arkit_names_map_onto_the_rig_convention():
    assert arkit_to_rig_names("MouthSmileLeft") == ["mouthSmile_L", "mouthSmile"]
    assert arkit_to_rig_names("EyeBlinkRight") == ["eyeBlink_R", "eyeBlink"]
    assert arkit_to_rig_names("JawLeft") == ["jawLeft"] and arkit_to_rig_names("MouthRight") == ["mouthRight"]
    assert arkit_to_rig_names("BrowInnerUp") == ["browInnerUp", "browInnerUp_L", "browInnerUp_R"]


def test_a_recording_becomes_weights_times_and_head_poses(tmp_path):
    rows = [["10:00:00:00.000", 4, 0.5, 0.25, 0.1, 0.9, np.pi / 2, 0.0, 0.0],
            ["10:00:00:30.000", 4, 1.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0],
            ["10:00:01:15.000", 4, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 0.0]]  # fmt: skip
    _csv(tmp_path / "r.csv", rows)
    rec = read_recording(tmp_path / "r.csv", timecode_rate=60.0)
    np.testing.assert_allclose(rec.time_s, [0.0, 0.5, 1.25])
    names = ["mouthSmile_L", "jawOpen", "browInnerUp_L", "browInnerUp_R", "mouthFrown_L"]
    W, dropped, undriven = to_rig(rec, names)
    np.testing.assert_allclose(W[:, :4], [[0.25, 0.5, 0.1, 0.1], [0.0, 1.0, 0.2, 0.2], [1.0, 0.0, 0.3, 0.3]])
    assert dropped == ["TongueOut"] and undriven == ["mouthFrown_L"] and not W[:, 4].any()
    R = head_transforms(rec.head)[0, :3, :3]  # yaw 90 degrees about y: x -> -z
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], atol=1e-12)
    save_npz(tmp_path / "meta.npz", {"expression_names": np.array(names)})
    r = CliRunner().invoke(main, ["import-livelink", "--csv", str(tmp_path / "r.csv"), "--meta",
                                  str(tmp_path / "meta.npz"), "--out", str(tmp_path / "w.npz")])  # fmt: skip
    assert r.exit_code == 0, r.output
    out = load_npz(tmp_path / "w.npz", required=("weights", "time_s", "fps", "head_pose"))
    np.testing.assert_allclose(out["weights"], W)
    assert float(out["fps"]) == pytest.approx(2 / 1.25)


def test_sided_columns_drive_an_unsided_rig_expression_by_their_mean(tmp_path):
    """A rig with one mouthSmile (as the synthetic identities' names): MouthSmileLeft and -Right average into it;
    a rig with mouthSmile_L takes the left column alone."""
    header = ["Timecode", "BlendshapeCount", "MouthSmileLeft", "MouthSmileRight", "JawOpen"]
    rows = [["10:00:00:00.000", 3, 0.2, 0.6, 0.5], ["10:00:00:01.000", 3, 1.0, 0.0, 0.0]]
    (tmp_path / "r.csv").write_text("\n".join([",".join(header)] + [",".join(map(str, r)) for r in rows]) + "\n")
    rec = read_recording(tmp_path / "r.csv")
    W, dropped, undriven = to_rig(rec, ["jawOpen", "mouthSmile"])
    np.testing.assert_allclose(W, [[0.5, 0.4], [0.0, 0.5]])
    assert dropped == [] and undriven == []
    W, dropped, _ = to_rig(rec, ["mouthSmile_L", "jawOpen"])
    np.testing.assert_allclose(W, [[0.2, 0.5], [1.0, 0.0]])
    assert dropped == ["MouthSmileRight"]


def test_bad_recordings_name_the_file_and_the_line(tmp_path):
    (tmp_path / "a.csv").write_text("Frame,JawOpen\n0,0.5\n")
    with pytest.raises(InputError, match="a.csv: is not a Live Link Face CSV"):
        read_recording(tmp_path / "a.csv")
    _csv(tmp_path / "b.csv", [["10:00:00:00.0", 4, 0.5, 0.1, 0.0, 0.0, 0, 0, 0],
                              ["10:00:00:01.0", 4, "x", 0, 0, 0, 0, 0, 0]])  # fmt: skip
    with pytest.raises(InputError, match="b.csv: line 3"):
        read_recording(tmp_path / "b.csv")
    _csv(tmp_path / "c.csv", [["10:00:00:00.0", 4, 0.5, 0.1, 0.0, 0.0, 0, 0]])
    with pytest.raises(InputError, match="c.csv: line 2 has 8 fields, the header 9"):
        read_recording(tmp_path / "c.csv")
    _csv(tmp_path / "d.csv", [["10:00:00:00.0", 4, 0.5, 0.1, 0.0, 0.0, 0, 0, 0]])
    with pytest.raises(InputError, match="none of its 4 ARKit columns"):
        to_rig(read_recording(tmp_path / "d.csv"), ["expr0", "expr1"], tmp_path / "d.csv")


@pytest.mark.skipif(not LIVELINK.is_dir() or not ICT.is_dir(), reason="shared Live Link / ICT-FaceKit data absent")
def test_a_real_recording_drives_every_ict_expression():
    """The shared recordings onto ICT-FaceKit's 53 expressions: every ARKit column but TongueOut maps."""
    names = sorted(p.stem for p in ICT.glob("*.obj") if p.stem != "generic_neutral_mesh"
                   and not p.stem.startswith("identity"))  # fmt: skip
    assert len(names) == 53
    rec = read_recording(LIVELINK / "Happy_Happy.csv.gz")
    W, dropped, undriven = to_rig(rec, names)
    assert W.shape == (3046, 53) and dropped == ["TongueOut"] and undriven == []
    assert 0.0 <= W.min() and W.max() <= 1.0 and W[:, names.index("jawOpen")].max() > 0.1
    assert rec.time_s[-1] == pytest.approx(3045 / 59.9, rel=0.01)  # 60 fps, about 51 s

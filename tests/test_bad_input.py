"""Bad input across the stage commands: one sentence naming the file and the problem, no traceback, nothing
written, and the cheap checks before any work (a missing file is refused before torch is imported)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import box_surface
from physface.cli import main
from physface.io import InputError, save_npz, save_surface


def _files(folder) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_a_missing_input_is_refused_before_torch_is_imported(tmp_path):
    code = ("import sys\nfrom physface.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n"
            "    print('EXIT', e.code, 'torch' in sys.modules, file=sys.stderr)\n")  # fmt: skip
    args = ["voxelize", "--face", str(tmp_path / "nothere.obj"), "--out-hexmesh", str(tmp_path / "o/h.npz"),
            "--out-embedding", str(tmp_path / "o/e.npz")]  # fmt: skip
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert "EXIT 2 False" in r.stderr, r.stderr  # usage error, and torch never loaded
    assert "nothere.obj" in r.stderr and "does not exist" in r.stderr and "Traceback" not in r.stderr
    assert _files(tmp_path) == []


def test_an_output_that_cannot_be_written_is_refused_before_the_work(tmp_path):
    save_surface(tmp_path / "face.npz", *box_surface((12.0, 8.0, 8.0)))
    (tmp_path / "blocker").write_text("a file")
    (tmp_path / "folder").mkdir()
    cases = {
        "under a file": (["--out-hexmesh", str(tmp_path / "blocker/h.npz")], "blocker is a file"),
        "a folder as a file": (["--out-hexmesh", str(tmp_path / "folder")], "is a folder, expected a file"),
    }
    for name, (out, msg) in cases.items():
        r = CliRunner().invoke(main, ["voxelize", "--face", str(tmp_path / "face.npz"), "--spacing-mm", "2", *out,
                                      "--out-embedding", str(tmp_path / "new/e.npz")])  # fmt: skip
        assert r.exit_code == 2 and msg in r.output, (name, r.output)
        assert "Traceback" not in r.output
    assert _files(tmp_path) == ["blocker", "face.npz", "folder"]  # nothing made, not even the folder new/


def test_a_truncated_model_sidecar_is_one_sentence(tmp_path):
    good = {"config": {}, "network": {"n_expressions": 2}, "identities": ["a"]}
    (tmp_path / "model.json").write_text(json.dumps(good)[:25])
    (tmp_path / "model.pt").write_bytes(b"")
    for name in ("hex.npz", "emb.npz", "meta.npz", "map.pt", "map.json", "w.npz"):
        (tmp_path / name).write_bytes(b"")
    args = ["infer", "--model", str(tmp_path / "model.pt"), "--model-meta", str(tmp_path / "model.json"),
            "--identity", "a", "--hexmesh", str(tmp_path / "hex.npz"), "--embedding", str(tmp_path / "emb.npz"),
            "--meta", str(tmp_path / "meta.npz"), "--mapping", str(tmp_path / "map.pt"), "--mapping-meta",
            str(tmp_path / "map.json"), "--style", "a", "--weights", str(tmp_path / "w.npz"), "--out-dir",
            str(tmp_path / "out")]  # fmt: skip
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1 and "model.json: not a readable model sidecar (model.json)" in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "out").exists()
    (tmp_path / "model.json").write_text(json.dumps({"config": {}, "identities": ["a"]}))
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1 and "missing key(s) network" in r.output, r.output


def test_blendweights_far_outside_the_unit_range_are_refused(tmp_path):
    """Percent instead of fractions can only be wrong; a little beyond [0, 1] may be meant (a warning)."""
    from physface.infer import load_weights

    save_npz(tmp_path / "w.npz", {"weights": np.full((3, 2), 40.0)})
    with pytest.raises(InputError, match=r"w.npz: weights lie in \[40, 40\], far outside \[0, 1\]"):
        load_weights(tmp_path / "w.npz", None, 2)
    save_npz(tmp_path / "w.npz", {"weights": np.array([[0.2, 1.3], [0.0, 0.5]])})
    np.testing.assert_array_equal(load_weights(tmp_path / "w.npz", None, 2)[:, 1], [1.3, 0.5])


def test_a_face_in_centimetres_is_refused_by_the_mapping_and_the_projection(tmp_path):
    """A neutral in cm against a template (or expressions) in mm: one sentence naming the file, before the work."""
    V, F = box_surface((60.0, 80.0, 50.0))
    save_npz(tmp_path / "template.npz", {"face_vertices": V})
    save_surface(tmp_path / "face_cm.npz", V / 10.0, F)
    r = CliRunner().invoke(main, ["pretrain-mapping", "--face", str(tmp_path / "face_cm.npz"), "--template",
                                  str(tmp_path / "template.npz"), "--out-model", str(tmp_path / "o/m.pt"),
                                  "--out-meta", str(tmp_path / "o/m.json"), "--out-report",
                                  str(tmp_path / "o/r.json")])  # fmt: skip
    assert r.exit_code == 1 and "face_cm.npz: the face spans" in r.output and "0.1x the size" in r.output, r.output
    save_surface(tmp_path / "face.npz", V, F)
    save_npz(tmp_path / "expr.npz", {"face": np.stack([V, V + 1.0]) / 10.0})
    cap = {"face": np.stack([V, V]), "sequence": np.zeros(2, np.int64)}
    save_npz(tmp_path / "train.npz", cap)
    save_npz(tmp_path / "test.npz", cap)
    r = CliRunner().invoke(main, ["project-blendshapes", "--face", str(tmp_path / "face.npz"), "--expressions",
                                  str(tmp_path / "expr.npz"), "--train", str(tmp_path / "train.npz"), "--test",
                                  str(tmp_path / "test.npz"), "--out-weights", str(tmp_path / "o/w.npz")])  # fmt: skip
    assert r.exit_code == 1 and "expr.npz: the expressions span" in r.output, r.output
    assert not (tmp_path / "o").exists()


def test_a_hexmesh_whose_cells_contradict_its_nodes_is_refused(tmp_path):
    from physface.lattice import HexMesh, box_lattice

    mesh = box_lattice((2, 2, 2), 3.0)
    mesh.to_npz(tmp_path / "ok.npz")
    assert HexMesh.from_npz(tmp_path / "ok.npz").n_hexes == 8
    ijk = mesh.ijk.copy()
    ijk[5] += (1, 0, 0)
    HexMesh(mesh.nodes, mesh.hexes, mesh.spacing, mesh.origin, ijk).to_npz(tmp_path / "bad.npz")
    with pytest.raises(InputError, match=r"bad.npz: 1 hexes disagree with their cell ijk \(hex 5: a corner 3 mm"):
        HexMesh.from_npz(tmp_path / "bad.npz")


def test_counts_are_accepted_as_the_help_shows_them():
    import click
    from physface.cli.options import COUNT

    assert COUNT.convert("2e6", None, None) == 2_000_000 and COUNT.convert("4000", None, None) == 4000
    for bad in ("2.5", "0", "many"):
        with pytest.raises(click.BadParameter):
            COUNT.convert(bad, None, None)

"""physface.io: atomic writes, outputs committed together, file modes, clear errors for unwritable outputs."""

import os
import stat

import numpy as np
import pytest
from physface.io import InputError, atomic_path, load_npz, outputs_together, save_npz


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_written_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        save_npz(tmp_path / "a.npz", {"x": np.arange(3)})
        with atomic_path(tmp_path / "b.json") as tmp:
            tmp.write_text("{}")
        os.umask(0o077)
        save_npz(tmp_path / "c.npz", {"x": np.arange(3)})
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.npz") == 0o644  # readable by the group and others, as open() would make it
    assert _mode(tmp_path / "b.json") == 0o644
    assert _mode(tmp_path / "c.npz") == 0o600


def test_outputs_appear_together_or_not_at_all(tmp_path):
    out = tmp_path / "new" / "deeper"
    with pytest.raises(RuntimeError, match="late failure"):
        with outputs_together():
            save_npz(out / "first.npz", {"x": np.zeros(2)})
            assert not (out / "first.npz").exists()  # not before the whole block succeeds
            with atomic_path(out / "second.json") as tmp:
                tmp.write_text("{}")
            raise RuntimeError("late failure")
    assert not (tmp_path / "new").exists()  # no partial outputs, no temporaries, no empty folders left
    with outputs_together():
        save_npz(out / "first.npz", {"x": np.ones(2)})
        with outputs_together():  # nested blocks join the outer one
            with atomic_path(out / "second.json") as tmp:
                tmp.write_text("{}")
        assert not (out / "second.json").exists()
    assert sorted(p.name for p in out.iterdir()) == ["first.npz", "second.json"]
    np.testing.assert_array_equal(load_npz(out / "first.npz")["x"], np.ones(2))


def test_a_checkpoint_lands_at_once_inside_a_group(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with outputs_together():
            with atomic_path(tmp_path / "ckpt.pt", alone=True) as tmp:
                tmp.write_bytes(b"state")
            assert (tmp_path / "ckpt.pt").read_bytes() == b"state"
            save_npz(tmp_path / "model.npz", {"x": np.zeros(1)})
            raise KeyboardInterrupt
    assert (tmp_path / "ckpt.pt").is_file() and not (tmp_path / "model.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]


def test_a_failed_write_leaves_the_old_file(tmp_path):
    save_npz(tmp_path / "a.npz", {"x": np.zeros(2)})
    with pytest.raises(TypeError):
        save_npz(tmp_path / "a.npz", {"x": np.array([object()])})
    np.testing.assert_array_equal(load_npz(tmp_path / "a.npz")["x"], np.zeros(2))
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]


def test_an_output_under_a_file_is_an_input_error(tmp_path):
    (tmp_path / "blocker").write_text("a file, not a folder")
    with pytest.raises(InputError, match="blocker/out.npz: cannot create its folder"):
        save_npz(tmp_path / "blocker" / "out.npz", {"x": np.zeros(1)})


def test_a_non_manifold_surface_is_warned_about(tmp_path, caplog):
    from conftest import box_surface
    from physface.io import load_surface, non_manifold_edges, save_surface

    V, F = box_surface((2.0, 2.0, 2.0))
    assert non_manifold_edges(F) == 0
    fin = np.array([[F[0, 0], F[0, 1], len(V)]])  # a third triangle on the edge (F[0,0], F[0,1])
    save_surface(tmp_path / "fin.npz", np.vstack([V, [[5.0, 5.0, 5.0]]]), np.vstack([F, fin]))
    with caplog.at_level("WARNING"):
        load_surface(tmp_path / "fin.npz")
    assert "fin.npz: 1 non-manifold edges" in caplog.text

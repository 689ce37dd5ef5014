"""Thin gaps stay open in the physics, and ``physface simulate`` end to end with its error cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import box_surface, make_two_blocks
from physface.actuation import identity_actuation
from physface.cli import main
from physface.io import load_npz, save_npz, save_surface
from physface.sim import ShapeTargetingSim, SimConfig


@pytest.mark.parametrize("gap", [0.2, 0.0])
def test_pulling_one_block_leaves_the_other_at_rest(gap):
    """Two blocks a fraction of a cell apart (or touching): actuating block A moves none of block B's nodes."""
    mesh, emb = make_two_blocks(gap)
    n, labels = mesh.components()
    assert n == 2
    # the piece holding block A's face vertices
    piece_a = labels[emb["face"].hex[0]]
    hex_a = labels == piece_a
    node_piece = np.full(mesh.n_nodes, -1)
    node_piece[mesh.hexes.ravel()] = np.repeat(labels, 8)
    left = mesh.nodes[:, 0] <= mesh.nodes[:, 0].min() + 1e-9
    right = mesh.nodes[:, 0] >= mesh.nodes[:, 0].max() - 1e-9
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-10), fixed_nodes=np.flatnonzero(left | right))
    A = identity_actuation(1, mesh.n_hexes)
    A[0, torch.as_tensor(hex_a), :, 0, 0] = 0.7  # contract block A along x
    A[0, torch.as_tensor(hex_a), :, 1, 1] = 1.2
    x, info, _ = sim.forward(A)
    moved = (x[0] - sim.rest).norm(dim=1).numpy()
    assert moved[node_piece == piece_a].max() > 0.3  # block A deforms
    assert moved[node_piece != piece_a].max() < 1e-12  # block B does not feel it
    # and the face vertices of block B stay exactly where they were
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    face = W @ x[0].numpy()
    np.testing.assert_allclose(face[8:], W[8:] @ mesh.nodes, atol=1e-12)


def _voxelized(tmp_path):
    face = box_surface((12.0, 8.0, 8.0))
    bone = box_surface((4.0, 8.0 - 2.0, 4.0), corner=(1.0, 1.0, 2.0))
    save_surface(tmp_path / "face.npz", *face)
    save_surface(tmp_path / "jaw.npz", *bone)
    r = CliRunner().invoke(main, ["voxelize", "--face", str(tmp_path / "face.npz"), "--mandible",
                                  str(tmp_path / "jaw.npz"), "--spacing-mm", "2", "--out-hexmesh",
                                  str(tmp_path / "hex.npz"), "--out-embedding", str(tmp_path / "emb.npz")])  # fmt: skip
    assert r.exit_code == 0, r.output
    return load_npz(tmp_path / "hex.npz")


def test_simulate_cli_rest_and_jaw_motion(tmp_path):
    hm = _voxelized(tmp_path)
    H = len(hm["hexes"])
    T = 3
    save_npz(tmp_path / "A.npz", {"A": np.broadcast_to(np.eye(3), (T, H, 8, 3, 3)).copy()})
    jaw = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
    jaw[1, :3, 3] = [0.0, 0.0, -1.0]  # frame 1: jaw translated 1 mm down
    save_npz(tmp_path / "jaw.npz", {"transforms": jaw})
    args = ["simulate", "--hexmesh", str(tmp_path / "hex.npz"), "--embedding", str(tmp_path / "emb.npz"),
            "--actuation", str(tmp_path / "A.npz"), "--jaw", str(tmp_path / "jaw.npz"), "--out",
            str(tmp_path / "sim.npz"), "--config", '{"rtol": 1e-10}']  # fmt: skip
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    out = load_npz(tmp_path / "sim.npz", required=("nodes", "face", "iterations", "residual"))
    assert out["nodes"].shape == (T, len(hm["nodes"]), 3)
    np.testing.assert_allclose(out["nodes"][0], hm["nodes"], atol=1e-9)  # A = I, identity jaw: rest
    np.testing.assert_allclose(out["nodes"][2], hm["nodes"], atol=1e-9)
    # with only the mandible attached, a rigid jaw translation carries the whole block along
    np.testing.assert_allclose(out["nodes"][1] - hm["nodes"], np.broadcast_to([0, 0, -1.0], hm["nodes"].shape),
                               atol=1e-7)  # fmt: skip


def test_simulate_cli_rejects_bad_input(tmp_path):
    hm = _voxelized(tmp_path)
    H = len(hm["hexes"])
    base = ["simulate", "--hexmesh", str(tmp_path / "hex.npz"), "--embedding", str(tmp_path / "emb.npz"),
            "--out", str(tmp_path / "sim.npz")]  # fmt: skip
    cases = {
        "wrong_shape": ({"A": np.zeros((2, H + 1, 8, 3, 3))}, "must be"),
        "nan": ({"A": np.full((1, H, 8, 3, 3), np.nan)}, "NaN"),
        "asym": ({"A": np.broadcast_to(np.arange(9.0).reshape(3, 3), (1, H, 8, 3, 3)).copy()}, "symmetric"),
        "inverted": ({"A": np.broadcast_to(np.diag([1.0, 1.0, -0.5]), (2, H, 8, 3, 3)).copy()},
                     "but has eigenvalues <= 0 (down to -0.5) in frames [0, 1]"),
    }
    for name, (arrays, msg) in cases.items():
        path = tmp_path / f"{name}.npz"
        save_npz(path, arrays)
        r = CliRunner().invoke(main, [*base, "--actuation", str(path)])
        assert r.exit_code != 0 and msg in r.output and name in r.output, r.output
        assert not (tmp_path / "sim.npz").exists()
    r = CliRunner().invoke(main, [*base, "--actuation", str(tmp_path / "missing.npz")])
    assert r.exit_code == 2 and "missing.npz" in r.output and "does not exist" in r.output
    save_npz(tmp_path / "A.npz", {"A": np.broadcast_to(np.eye(3), (2, H, 8, 3, 3)).copy()})
    save_npz(tmp_path / "badjaw.npz", {"transforms": np.zeros((2, 4, 4))})
    r = CliRunner().invoke(main, [*base, "--actuation", str(tmp_path / "A.npz"), "--jaw", str(tmp_path / "badjaw.npz")])
    assert r.exit_code != 0 and "not rigid" in r.output
    r = CliRunner().invoke(main, [*base, "--actuation", str(tmp_path / "A.npz"), "--config", '{"bogus": 1}'])
    assert r.exit_code != 0 and "bogus" in r.output
    # a frame the solver cannot finish: one sentence naming the actuation file and the frames, nothing written
    A = np.broadcast_to(np.eye(3), (2, H, 8, 3, 3)).copy()
    A[:, :, :, 0, 0] = 1.3
    save_npz(tmp_path / "hard.npz", {"A": A})
    r = CliRunner().invoke(main, [*base, "--actuation", str(tmp_path / "hard.npz"), "--config",
                                  '{"max_iter": 1, "rtol": 1e-12}'])  # fmt: skip
    assert r.exit_code == 1 and "hard.npz" in r.output and "frame 0" in r.output, r.output
    assert "Traceback" not in r.output and "nothing was written" in r.output
    assert not (tmp_path / "sim.npz").exists()


def test_simulate_cli_with_ipc_keeps_pushed_blocks_apart(tmp_path):
    """Actuations given as a file, contact from the physics core alone: block A grows into block B."""
    import ipctk

    mesh, emb = make_two_blocks(0.3)
    n, labels = mesh.components()
    piece_a = labels[emb["face"].hex[0]]
    x = mesh.nodes[:, 0]
    fixed = np.flatnonzero((x <= x.min() + 1e-9) | (x >= x.max() - 1e-9))
    A = identity_actuation(2, mesh.n_hexes).numpy()
    A[0, labels == piece_a, :, 0, 0] = 1.06
    A[1, labels == piece_a, :, 0, 0] = 1.12
    mesh.to_npz(tmp_path / "hex.npz")
    emb.to_npz(tmp_path / "emb.npz")
    save_npz(tmp_path / "A.npz", {"A": A})
    save_npz(tmp_path / "fixed.npz", {"nodes": fixed})
    V = len(emb["face"].hex)
    save_npz(tmp_path / "lips.npz", {"vertices": np.arange(V)})
    base = ["simulate", "--hexmesh", str(tmp_path / "hex.npz"), "--embedding", str(tmp_path / "emb.npz"),
            "--actuation", str(tmp_path / "A.npz"), "--fixed", str(tmp_path / "fixed.npz")]  # fmt: skip
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "free.npz")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, [*base, "--ipc-lips", str(tmp_path / "lips.npz"), "--contact",
                                  '{"dhat_mm": 0.1, "rtol": 1e-6}', "--out", str(tmp_path / "ipc.npz")])  # fmt: skip
    assert r.exit_code == 0, r.output
    F = emb.faces["face"]
    cm = ipctk.CollisionMesh(np.asfortranarray(emb["face"].matrix(mesh.hexes, mesh.n_nodes) @ mesh.nodes),
                             np.asfortranarray(ipctk.edges(F.astype(np.int32))), np.asfortranarray(F.astype(np.int32)))
    free, ipc = load_npz(tmp_path / "free.npz"), load_npz(tmp_path / "ipc.npz")
    assert ipctk.has_intersections(cm, np.asfortranarray(free["face"][1]))
    assert not any(ipctk.has_intersections(cm, np.asfortranarray(f)) for f in ipc["face"])
    assert ipc["contact_converged"].all() and ipc["contact_n_collisions"][1] > 0
    assert 0 < ipc["contact_min_distance_mm"][1] < 0.1
    save_npz(tmp_path / "bad.npz", {"vertices": np.array([V + 3])})
    r = CliRunner().invoke(main, [*base, "--ipc-lips", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "x.npz")])
    assert r.exit_code != 0 and "indices in" in r.output and not (tmp_path / "x.npz").exists()

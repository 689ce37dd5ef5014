"""Inference: style blends, paralysis really removes the actuation in its region, bad specifications."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from physface.infer import InferConfig, animate, parse_style, region_mask
from physface.train import Inference, Trainer
from test_train import _config, _identity


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("model")
    ids = [_identity("a", (8.0, 6.0, 6.0), 5, 0), _identity("b", (10.0, 6.0, 6.0), 5, 1)]
    tr = Trainer(ids, _config(steps=4, lr=1e-2, lr_final=1e-2))
    for _ in range(4):
        tr.train_step()
    torch.save(tr.model.state_dict(), tmp / "m.pt")
    (tmp / "m.json").write_text(json.dumps(tr.meta()))
    return ids, tmp / "m.pt", tmp / "m.json"


def test_style_specifications():
    assert parse_style("id0") == {"id0": 1.0}
    assert parse_style("a:0.25, b:0.75") == {"a": 0.25, "b": 0.75}
    with pytest.raises(ValueError, match="sum to 1"):
        parse_style("a:0.3,b:0.3")
    with pytest.raises(ValueError, match="not a number"):
        parse_style("a:x")


def test_style_blend_interpolates_and_paralysis_stills_its_region(trained):
    ids, model, meta = trained
    inf = Inference(model, meta, ids[1])
    with pytest.raises(ValueError, match="unknown style"):
        inf.style_code({"zz": 1.0})
    w = np.tile([[0.9, 0.6]], (2, 1))
    ca, cb = inf.style_code({"a": 1.0}), inf.style_code({"b": 1.0})
    mid = inf.style_code({"a": 0.5, "b": 0.5})
    assert torch.allclose(mid, 0.5 * (ca + cb))
    cfg = InferConfig()
    full = animate(inf, w, cb, cfg)["noipc"]
    face0 = inf.ids[0].neutral.numpy()
    left = region_mask("left", face0)
    para = animate(inf, w, cb, cfg, paralysis=left)["noipc"]
    moved_full = np.linalg.norm(full.face[0] - face0, axis=1)
    moved_para = np.linalg.norm(para.face[0] - face0, axis=1)
    # the paralysed side moves less than it did, the healthy side keeps most of its motion
    assert moved_para[left].mean() < 0.8 * moved_full[left].mean()
    assert moved_para[~left].mean() > 0.5 * moved_full[~left].mean()


def _infer_files(tmp, trained):
    """Stage files for identity b: lattice, embedding, meta (lip mask = all face vertices), an identity mapping."""
    from physface.io import save_npz
    from physface.mapping import MappingMLP, save_mapping

    ids, model, meta = trained
    d = ids[1]
    d.hexmesh.to_npz(tmp / "hex.npz")
    d.embedding.to_npz(tmp / "emb.npz")
    V = len(d.embedding["face"].hex)
    save_npz(tmp / "meta.npz", {"jaw_frame": np.eye(4), "lip_mask": np.ones(V, bool)})
    phi = MappingMLP(np.zeros(3), 10.0, width=8, depth=1, activation="silu", linear_skip=True)
    save_mapping(phi, {"architecture": phi.architecture, "normalization": {"center_mm": [0, 0, 0], "scale_mm": 10.0}},
                 tmp / "map.pt", tmp / "map.json")  # fmt: skip
    save_npz(tmp / "w.npz", {"weights": np.tile([[0.5, 0.5]], (3, 1))})
    save_npz(tmp / "w3.npz", {"weights": np.zeros((3, 3))})
    save_npz(tmp / "mask.npz", {"vertices": np.array([0, V + 5])})
    return ["infer", "--model", str(model), "--model-meta", str(meta), "--identity", "b", "--hexmesh",
            str(tmp / "hex.npz"), "--embedding", str(tmp / "emb.npz"), "--meta", str(tmp / "meta.npz"),
            "--mapping", str(tmp / "map.pt"), "--mapping-meta", str(tmp / "map.json")]  # fmt: skip


def test_infer_cli_writes_every_export_and_refuses_bad_input(trained, tmp_path):
    from click.testing import CliRunner
    from physface.cli import main

    base = _infer_files(tmp_path, trained)
    out = tmp_path / "out"
    from physface.io import save_npz

    bone_v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    save_npz(tmp_path / "mandible.npz", {"vertices": bone_v, "faces": np.array([[0, 1, 2]])})
    r = CliRunner().invoke(main, [*base, "--style", "a:0.5,b:0.5", "--weights", str(tmp_path / "w.npz"),
                                  "--paralysis", "left", "--mandible", str(tmp_path / "mandible.npz"),
                                  "--out-dir", str(out)])  # fmt: skip
    assert r.exit_code == 0, r.output
    anim = np.load(out / "anim.npz")
    assert anim["face"].shape[0] == 3 and (out / "anim_noipc.npz").is_file()
    from physface.export import read_usd_points

    usd_face, usd_jaw, fps = read_usd_points(out / "anim.usdc")  # the DCC asset: the same motion
    np.testing.assert_allclose(usd_face, anim["face"], atol=1e-4)
    np.testing.assert_allclose(usd_jaw, anim["jaw"], atol=1e-6)
    report = json.loads((out / "report.json").read_text())
    assert report["ipc"]["intersecting_frames"] == 0 and report["noipc"]["frames"] == 3
    assert len(list((out / "frames").glob("*.obj"))) == 3 and (out / "anim.exr").is_file()
    assert (out / "strip.png").stat().st_size > 1000
    # the first 2 frames against a reference: the error is the mean distance to it, per run
    neutral = trained[0][1].frames_face[0]
    save_npz(tmp_path / "ref.npz", {"face": np.stack([neutral] * 3)})
    r = CliRunner().invoke(main, [*base, "--style", "b", "--weights", str(tmp_path / "w.npz"), "--frames", "2",
                                  "--reference", str(tmp_path / "ref.npz"),
                                  "--out-dir", str(tmp_path / "o2")])  # fmt: skip
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "o2/report.json").read_text())
    for key, name in (("ipc", "anim"), ("noipc", "anim_noipc")):
        a = np.load(tmp_path / f"o2/{name}.npz")
        assert a["face"].shape[0] == 2 and a["jaw"].shape == (2, 4, 4) and not a["intersecting"].any()
        assert abs(rep[key]["error_mm"] - np.linalg.norm(a["face"] - neutral, axis=-1).mean()) < 1e-9
    assert rep["run"]["frames"] == 2 and rep["run"]["style"] == {"b": 1.0}
    bad = {
        "sum": (["--style", "a:0.5,b:0.2", "--weights", str(tmp_path / "w.npz")], "sum to 1"),
        "name": (["--style", "zz", "--weights", str(tmp_path / "w.npz")], "unknown style"),
        "K": (["--style", "a", "--weights", str(tmp_path / "w3.npz")], "(T,2)"),
        "mask": (["--style", "a", "--weights", str(tmp_path / "w.npz"), "--paralysis", str(tmp_path / "mask.npz")],
                 "out of range"),
        "ref": (["--style", "a", "--weights", str(tmp_path / "w.npz"), "--reference", str(tmp_path / "w.npz")],
                "missing key(s) face"),
        "bone": (["--style", "a", "--weights", str(tmp_path / "w.npz"), "--mandible", str(tmp_path / "w.npz")],
                 "missing key(s) vertices"),
    }  # fmt: skip
    for name, (args, msg) in bad.items():
        target = tmp_path / f"bad_{name}"
        r = CliRunner().invoke(main, [*base, *args, "--out-dir", str(target)])
        assert r.exit_code != 0 and msg in r.output, (name, r.output)
        assert not target.exists(), name


def test_osteotomy_face_follows_the_shrunk_mandible(trained):
    from conftest import box_surface
    from physface.infer import apply_osteotomy
    from physface.train import IdentityData
    from physface.voxelize import VoxelizeConfig, voxelize

    ids, model, meta = trained
    face = box_surface((10.0, 6.0, 10.0))
    skull = box_surface((6.0, 2.0, 2.0), corner=(2.0, 2.0, 7.0))
    mandible = box_surface((6.0, 2.0, 2.0), corner=(2.0, 2.0, 1.0))
    mesh, emb, _ = voxelize(face, skull, mandible, VoxelizeConfig(spacing_mm=2.0))
    neutral = emb["face"].matrix(mesh.hexes, mesh.n_nodes) @ mesh.nodes
    data = IdentityData(name="c", hexmesh=mesh, embedding=emb, faces=emb.faces["face"], jaw_frame=np.eye(4),
                        frames_face=neutral[None], frames_jaw=np.eye(4)[None], weights=np.zeros((1, 2)))  # fmt: skip
    w = np.tile([[0.5, 0.5]], (2, 1))
    before = Inference(model, meta, data)
    after = Inference(model, meta, data)
    about = np.array([5.0, 3.0, 2.0])  # the mandible's centre
    shift = apply_osteotomy(after, 0.5, about)
    fa = animate(before, w, before.style_code({"a": 1.0}), InferConfig())["noipc"].face[0]
    fb = animate(after, w, after.style_code({"a": 1.0}), InferConfig())["noipc"].face[0]
    moved = np.linalg.norm(fb - fa, axis=1)
    low, high = neutral[:, 2] < 1.0, neutral[:, 2] > 9.0  # the chin side vs the skull side
    assert shift > 1.0
    assert moved[low].mean() > 0.2 * shift  # the chin follows the reshaped bone
    assert moved[high].mean() < 0.5 * moved[low].mean()  # the skull side much less

"""Inference: style blends, paralysis really removes the actuation in its region, bad specifications."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from physface.infer import InferConfig, animate, parse_style, region_mask
from physface.train import Trainer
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
    inf = Trainer.for_inference(model, meta, ids[1])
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

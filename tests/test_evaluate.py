"""Evaluation: reconstruction reproduces the training-time prediction, style scores behave on known clusters."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from physface.evaluate import disentanglement, load_model, modulation_codes, reconstruct, tsne, vertex_errors
from physface.io import InputError
from physface.train import Inference, Trainer
from test_train import _config, _identity


def test_saved_model_reconstructs_like_the_trainer(tmp_path):
    import json

    ids = [_identity("a", (8.0, 6.0, 6.0), 5, 0), _identity("b", (10.0, 6.0, 6.0), 5, 1)]
    tr = Trainer(ids, _config(steps=3))
    for _ in range(3):
        tr.train_step()
    torch.save(tr.model.state_dict(), tmp_path / "m.pt")
    (tmp_path / "m.json").write_text(json.dumps(tr.meta()))
    ev = load_model(tmp_path / "m.pt", tmp_path / "m.json", ids)
    faces = reconstruct(ev, 1, ids[1].weights, batch=2)  # several batches: the warm start crosses them
    with torch.no_grad():
        ref, _, _ = tr.predict(1, torch.arange(5), warm=False)
    assert np.abs(faces - ref.numpy()).max() < 1e-4
    # the result does not depend on what ran before (the first frame starts from rest, not a leftover cache)
    reconstruct(ev, 1, ids[1].weights[::-1].copy(), batch=2)
    assert np.array_equal(reconstruct(ev, 1, ids[1].weights, batch=2), faces)
    err = vertex_errors(faces, ids[1].frames_face)
    assert err.shape == (5,) and np.isfinite(err).all()
    codes, labels = modulation_codes(ev.model, np.concatenate([d.weights for d in ids]))
    assert codes.shape[0] == 2 * 10 and set(labels) == {0, 1}


def test_disentanglement_scores_separated_and_mixed_clusters():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(3), 40)
    separated = rng.normal(size=(120, 8)) * 0.1 + 3.0 * np.eye(8)[labels]
    mixed = rng.normal(size=(120, 8))
    good, bad = disentanglement(separated, labels), disentanglement(mixed, labels)
    assert good["knn_accuracy"] > 0.95 and good["silhouette"] > 0.8
    assert bad["knn_accuracy"] < 0.6 and abs(bad["silhouette"]) < 0.1
    emb = tsne(separated)
    assert emb.shape == (120, 2)


def test_cross_identity_uses_the_source_style_and_the_source_weights():
    """Truth built from known drives: the model's own transfer/retarget hits it, the baselines do not."""
    from physface.evaluate import cross_identity

    ids = [_identity("a", (8.0, 6.0, 6.0), 4, 0), _identity("b", (8.0, 6.0, 6.0), 4, 1)]
    tr = Trainer(ids, _config(steps=0))
    with torch.no_grad():
        tr.model.style_codes.copy_(torch.tensor([[2.0, 0, 0, 0], [-2.0, 0, 0, 0]]))
        # the truth from the model's forward pass (each frame from rest), not from reconstruct() under test
        f3 = torch.arange(3)
        truth_transfer = tr.predict(0, f3, style=tr.model.style_codes[1].expand(3, -1), warm=False)[0].numpy()
        truth_retarget = tr.predict(0, f3, weights=torch.as_tensor(ids[1].weights[:3]), warm=False)[0].numpy()
    V = truth_transfer.shape[1]
    rng = np.random.default_rng(3)
    neutral, expr = ids[0].frames_face[0], ids[0].frames_face[0] + rng.normal(size=(2, V, 3))
    rig = neutral + np.einsum("tk,kvc->tvc", ids[1].weights[:3], expr - neutral)
    identities = {d.name: (d, {"face": d.frames_face}, {"test_weights": d.weights}) for d in ids}
    truth = {"transfer": {"a": {"sources": np.array(["b"]), "face": truth_transfer[None]},
                          "b": {"sources": np.array(["nobody"]), "face": truth_transfer[None]}},
             "retarget": {"a": {"sources": np.array(["b"]), "face": rig[None]}}}  # fmt: skip
    rows = cross_identity(tr, ["a", "b"], identities, truth, {"a": (neutral, expr)})
    assert [(r["task"], r["target"], r["source"], r["frames"]) for r in rows] == [
        ("transfer", "a", "b", 3), ("retarget", "a", "b", 3)]  # fmt: skip
    transfer, retarget = rows
    assert transfer["error_mm"] < 1e-6 < 1e-3 < transfer["own_style_error_mm"]
    assert abs(transfer["style_gap_mm"] - vertex_errors(ids[0].frames_face[:3], truth_transfer).mean()) < 1e-12
    assert retarget["rig_error_mm"] < 1e-12
    expected = vertex_errors(truth_retarget, rig).mean()
    assert abs(retarget["error_mm"] - expected) < 1e-5 and expected > 1e-2


class _Shift(torch.nn.Module):
    """phi(x) = x - shift: the mapping that puts a translated copy of an identity onto the original."""

    def __init__(self, shift):
        super().__init__()
        self.register_buffer("shift", torch.as_tensor(shift, dtype=torch.float32))

    def forward(self, x):
        return x - self.shift


def test_held_out_identities_are_retargeting_sources_and_unseen_transfer_targets(tmp_path):
    """A held-out identity c: training identity b translated (its own lattice, and a mapping onto b in canonical
    space) with expressions and test weights of its own. Driven by its weights in b's style it must be b's result
    on them, translated (the truth, from the training identities' trainer), which it is not with its own basis;
    its weights retarget onto a. Pairs the model cannot score (c's style, c's own style retargeted) are skipped."""
    import csv
    import json
    from dataclasses import replace as dc_replace

    from physface.blendshapes import linear_rig
    from physface.evaluate import evaluate_model, write_report
    from physface.train import load_bases, save_bases
    from test_train import _with_expressions

    a, b = _with_expressions([_identity("a", (8.0, 6.0, 6.0), 4, 0), _identity("b", (10.0, 6.0, 6.0), 4, 1)])
    shift = np.array([64.0, 0.0, 0.0])
    mesh = dc_replace(b.hexmesh, nodes=b.hexmesh.nodes + shift, origin=b.hexmesh.origin + shift)
    rest_b = b.embedding["face"].matrix(mesh.hexes, mesh.n_nodes) @ b.hexmesh.nodes
    stronger = rest_b + shift + 1.6 * (b.expressions[0] - rest_b)  # c's own style: stronger expressions
    c = dc_replace(b, name="c", hexmesh=mesh, frames_face=b.frames_face + shift, lattice_fit=b.lattice_fit + shift,
                   expressions=(stronger, b.expressions[1]), mapping=_Shift(shift))  # fmt: skip
    neutral = {d.name: d.embedding["face"].matrix(d.hexmesh.hexes, d.hexmesh.n_nodes) @ d.hexmesh.nodes
               for d in (a, c)}  # fmt: skip
    w_c = np.random.default_rng(5).random((4, 2))  # c's projected test blendweights
    tr = Trainer([a, b], _config(steps=0, expression_basis=True))
    with torch.no_grad():
        tr.model.style_codes.copy_(torch.tensor([[2.0, 0, 0, 0], [-2.0, 0, 0, 0]]))
    torch.save(tr.model.state_dict(), tmp_path / "m.pt")
    (tmp_path / "m.json").write_text(json.dumps(tr.meta()))
    save_bases(tmp_path / "bases.npz", tr.style_bases())
    T, f3 = 3, torch.arange(3)
    w3 = torch.as_tensor(w_c[:T])
    with torch.no_grad():  # the truth: each frame from rest, b with the basis as stored (float16)
        tr.ids[1].basis = load_bases(tmp_path / "bases.npz", ["a", "b"], 2)["b"][1]
        transfer_truth = tr.predict(1, f3, weights=w3, warm=False)[0].numpy() + shift
        retarget_truth = tr.predict(0, f3, weights=w3, warm=False)[0].numpy()
        inf = Inference(tmp_path / "m.pt", tmp_path / "m.json", c)
        code = inf.style_code({"b": 1.0}).expand(T, -1)
        own_basis = inf.predict(0, f3, weights=w3, style=code, warm=False)[0].numpy()
    identities = {d.name: (d, {"face": d.frames_face, "mandible": d.frames_jaw},
                           {"test_weights": d.weights, "train_weights": d.weights, "test_residual_mm": np.zeros(4)})
                  for d in (a, b)}  # fmt: skip
    identities["c"] = (c, {"face": c.frames_face, "mandible": c.frames_jaw}, {"test_weights": w_c})
    truth = {"transfer": {"c": {"sources": np.array(["b"]), "face": transfer_truth[None]},
                          "a": {"sources": np.array(["c"]), "face": transfer_truth[None]}},
             "retarget": {"a": {"sources": np.array(["c"]), "face": retarget_truth[None]},
                          "c": {"sources": np.array(["a"]), "face": retarget_truth[None]}}}  # fmt: skip
    rigs = {n: (neutral[n], d.expressions[0]) for n, d in (("a", a), ("c", c))}
    res = evaluate_model("M", tmp_path / "m.pt", tmp_path / "m.json", identities, truth=truth, rigs=rigs)
    assert res["identities"] == ["a", "b"] and len(res["frame_errors"]) == 8  # c is no training identity
    rows = res["cross"]
    assert [(r["task"], r["target"], r["source"], r["heldout"], r["frames"]) for r in rows] == [
        ("transfer", "c", "b", "target", 3), ("retarget", "a", "c", "source", 3)]  # fmt: skip
    transfer, retarget = rows
    assert transfer["error_mm"] < 1e-4 and "own_style_error_mm" not in transfer
    assert vertex_errors(own_basis, transfer_truth).mean() > 1e-2  # c's own basis would miss the truth
    rig = linear_rig(*rigs["c"], w_c[:T])
    assert transfer["rig_error_mm"] == pytest.approx(vertex_errors(rig, transfer_truth).mean(), abs=1e-9)
    assert transfer["rig_error_mm"] > 1e-2
    assert transfer["style_gap_mm"] == pytest.approx(vertex_errors(c.frames_face[:T], transfer_truth).mean())
    assert retarget["error_mm"] < 1e-5
    rig = linear_rig(*rigs["a"], w_c[:T])
    assert retarget["rig_error_mm"] == pytest.approx(vertex_errors(rig, retarget_truth).mean(), abs=1e-9)
    write_report([res], {"a": np.zeros(4), "b": np.zeros(4)}, tmp_path / "report")
    md = (tmp_path / "report/table1.md").read_text()
    assert f"| M | transfer, held-out target | 1 | {transfer['error_mm']:.4f} | " \
           f"{transfer['rig_error_mm']:.4f} (linear rig) |" in md  # fmt: skip
    assert "| M | retarget, held-out source | 1 |" in md and "| M | transfer | " not in md
    table = list(csv.DictReader(open(tmp_path / "report/cross_identity.csv")))
    assert [(r["task"], r["heldout"], r["own_style_error_mm"]) for r in table] == [
        ("transfer", "target", ""), ("retarget", "source", "")]  # fmt: skip
    # the workflow's split: the cross-identity rows in a job of their own (evaluate_cross, cross.json), the test
    # frames without them (cross=False); the report reads the folder as one evaluation
    from physface.evaluate import evaluate_cross, load_model_evaluation, save_model_cross, save_model_evaluation

    alone = evaluate_cross("M", tmp_path / "m.pt", tmp_path / "m.json", identities, truth, rigs=rigs)
    assert alone["identities"] == ["a", "b"] and alone["cross"] == rows
    bare = evaluate_model("M", tmp_path / "m.pt", tmp_path / "m.json", identities, truth=truth, rigs=rigs,
                          cross=False)  # fmt: skip
    assert bare["cross"] == [] and np.array_equal(bare["frame_errors"], res["frame_errors"])
    save_model_evaluation(bare, tmp_path / "split")
    assert load_model_evaluation(tmp_path / "split")["cross"] == []
    save_model_cross(alone, tmp_path / "split")
    assert load_model_evaluation(tmp_path / "split")["cross"] == rows
    write_report([load_model_evaluation(tmp_path / "split")], {"a": np.zeros(4), "b": np.zeros(4)},
                 tmp_path / "split_report")  # fmt: skip
    assert (tmp_path / "split_report/cross_identity.csv").read_text() == \
        (tmp_path / "report/cross_identity.csv").read_text()  # fmt: skip
    # bad input names the file: another model's rows in the folder, a model with no styles to transfer
    save_model_cross({**alone, "name": "N"}, tmp_path / "split")
    with pytest.raises(InputError, match="cross.json.*holds the cross of model N"):
        load_model_evaluation(tmp_path / "split")
    single = Trainer([a], _config(steps=0, expression_basis=True))
    torch.save(single.model.state_dict(), tmp_path / "one.pt")
    (tmp_path / "one.json").write_text(json.dumps(single.meta()))
    with pytest.raises(InputError, match="one.json.*trained on one identity"):
        evaluate_cross("S", tmp_path / "one.pt", tmp_path / "one.json", identities, truth)


def test_per_model_evaluations_gather_into_the_same_table(tmp_path, monkeypatch):
    import json

    from physface.evaluate import (
        evaluate_model,
        load_model_evaluation,
        run_evaluation,
        save_model_evaluation,
        write_report,
    )

    ids = [_identity("a", (8.0, 6.0, 6.0), 4, 0), _identity("b", (8.0, 6.0, 6.0), 4, 1)]
    tr = Trainer(ids, _config(steps=1))
    tr.train_step()
    torch.save(tr.model.state_dict(), tmp_path / "m.pt")
    (tmp_path / "m.json").write_text(json.dumps(tr.meta()))
    rng = np.random.default_rng(0)
    identities = {d.name: (d, {"face": d.frames_face, "mandible": d.frames_jaw},
                           {"test_weights": d.weights, "train_weights": d.weights,
                            "test_residual_mm": rng.random(4)}) for d in ids}  # fmt: skip
    direct = run_evaluation([("M", tmp_path / "m.pt", tmp_path / "m.json")], identities, tmp_path / "direct")
    res = evaluate_model("M", tmp_path / "m.pt", tmp_path / "m.json", identities)
    save_model_evaluation(res, tmp_path / "M")
    back = load_model_evaluation(tmp_path / "M")
    assert back["identities"] == ["a", "b"] and back["codes"].shape[0] == 2 * 8
    # the style scores and the T-SNE come with the model's evaluation, and the report takes them as they are
    assert back["embedding"].shape == (16, 2) and np.allclose(back["embedding"], res["embedding"])
    assert np.array_equal(back["embedding_index"], np.arange(16))  # fewer codes than a panel holds: every one
    assert back["disentanglement"] == direct["disentanglement"]["M"]
    later = evaluate_model("M-seed1", tmp_path / "m.pt", tmp_path / "m.json", identities)  # a later seed: no panel
    assert later["embedding"] is None and later["disentanglement"] == back["disentanglement"]
    import physface.evaluate as evaluate

    def no_recompute(*args, **kwargs):
        raise AssertionError("the report recomputed what the evaluation stored")

    monkeypatch.setattr(evaluate, "tsne", no_recompute)
    monkeypatch.setattr(evaluate, "disentanglement", no_recompute)
    gathered = write_report([back], {n: w["test_residual_mm"] for n, (_, _, w) in identities.items()},
                            tmp_path / "gathered")  # fmt: skip
    assert gathered["table"][0][0] == "Linear Blendshape Rig"
    assert abs(gathered["table"][1][1] - direct["table"][1][1]) < 1e-5
    assert (tmp_path / "gathered/table1.csv").read_text().splitlines()[0] == "method,vertex_error_mm,seed_std_mm,seeds"
    monkeypatch.undo()
    # the workflow's split: the test frames without the codes, and the codes from the model's files alone
    # (evaluate_codes: no lattice or simulator), into the same folder; the report reads the two as one
    from physface.evaluate import evaluate_codes, save_model_codes

    bare = evaluate_model("M", tmp_path / "m.pt", tmp_path / "m.json", identities, codes=False)
    assert bare["codes"] is None and bare["embedding"] is None and bare["disentanglement"] is None
    assert np.array_equal(bare["frame_errors"], res["frame_errors"]) and bare["cross"] == res["cross"]
    save_model_evaluation(bare, tmp_path / "split")
    assert load_model_evaluation(tmp_path / "split")["codes"] is None
    alone = evaluate_codes("M", tmp_path / "m.pt", tmp_path / "m.json",
                           {n: w["train_weights"] for n, (_, _, w) in identities.items()})  # fmt: skip
    assert np.array_equal(alone["codes"], res["codes"]) and np.array_equal(alone["labels"], res["labels"])
    assert np.array_equal(alone["embedding"], res["embedding"]) and alone["disentanglement"] == back["disentanglement"]
    few = evaluate_codes("M", tmp_path / "m.pt", tmp_path / "m.json",
                         {n: w["train_weights"] for n, (_, _, w) in identities.items()}, tsne_points=6)  # fmt: skip
    assert few["embedding"].shape == (6, 2) and np.bincount(few["labels"][few["embedding_index"]]).tolist() == [3, 3]
    assert np.array_equal(few["codes"], res["codes"]) and few["disentanglement"] == back["disentanglement"]
    save_model_codes(few, tmp_path / "few")
    save_model_evaluation(bare, tmp_path / "few")
    kept = load_model_evaluation(tmp_path / "few")
    assert np.array_equal(kept["embedding_index"], few["embedding_index"])
    write_report([kept], {n: w["test_residual_mm"] for n, (_, _, w) in identities.items()}, tmp_path / "few_report")
    assert (tmp_path / "few_report/tsne.png").stat().st_size > 1000
    save_model_codes(alone, tmp_path / "split")
    merged = load_model_evaluation(tmp_path / "split")
    assert np.array_equal(merged["codes"], back["codes"]) and np.array_equal(merged["embedding"], back["embedding"])
    assert merged["disentanglement"] == back["disentanglement"] and merged["cross"] == back["cross"]
    split = write_report([merged], {n: w["test_residual_mm"] for n, (_, _, w) in identities.items()},
                         tmp_path / "split_report")  # fmt: skip
    assert split["disentanglement"] == gathered["disentanglement"] and split["table"] == gathered["table"]
    # bad input names the file: another model's codes in the folder, a single-identity model, missing weights
    other = {**alone, "name": "N"}
    save_model_codes(other, tmp_path / "split")
    with pytest.raises(InputError, match="codes.json.*holds the disentanglement of model N"):
        load_model_evaluation(tmp_path / "split")
    with pytest.raises(InputError, match="m.json.*whose blendweights were not given"):
        evaluate_codes("M", tmp_path / "m.pt", tmp_path / "m.json", {"a": identities["a"][2]["train_weights"]})
    with pytest.raises(InputError, match="w_a.npz: identity a: train_weights has shape .3, 5., the model takes 2"):
        evaluate_codes("M", tmp_path / "m.pt", tmp_path / "m.json", {n: np.zeros((3, 5)) for n in identities},
                       sources={"a": "w_a.npz", "b": "w_b.npz"})  # fmt: skip


def test_the_tsne_panel_embeds_an_equal_sample_of_every_style(tmp_path):
    """tsne_sample: n // S codes of each style, sorted, deterministic; every code for n = 0 or n >= their count.
    A stored sample's embedding is drawn with its own codes' labels, and a bad index is refused naming the file."""
    from physface.evaluate import _embedding_of, embed, tsne_sample

    labels = np.repeat([0, 1, 2], [50, 30, 5])
    idx = tsne_sample(labels, 30, seed=3)
    assert np.all(np.diff(idx) > 0) and np.bincount(labels[idx]).tolist() == [10, 10, 5]  # style 2 has only 5
    assert np.array_equal(idx, tsne_sample(labels, 30, seed=3)) and not np.array_equal(idx, tsne_sample(labels, 30))
    assert np.array_equal(tsne_sample(labels, 0), np.arange(85)) and np.array_equal(tsne_sample(labels, 85),
                                                                                    np.arange(85))  # fmt: skip
    codes = np.random.default_rng(0).normal(size=(85, 4)) + 4.0 * np.eye(4)[labels]
    emb, index = embed(codes, labels, points=30)
    assert emb.shape == (len(index), 2) and np.array_equal(index, tsne_sample(labels, 30))
    got = _embedding_of({"embedding": emb, "embedding_index": index}, labels, tmp_path / "codes.npz")
    assert np.array_equal(got["embedding_index"], index)
    old = _embedding_of({"embedding": np.zeros((85, 2))}, labels, "old.npz")  # an older file: every code embedded
    assert np.array_equal(old["embedding_index"], np.arange(85))
    assert len(index) == 25
    with pytest.raises(InputError, match="codes.npz: embedding has 20 points"):
        _embedding_of({"embedding": emb[:20], "embedding_index": index}, labels, tmp_path / "codes.npz")
    with pytest.raises(InputError, match="codes.npz: embedding has 25 points"):
        _embedding_of({"embedding": emb, "embedding_index": index + 80}, labels, tmp_path / "codes.npz")


def test_the_seeds_of_a_model_make_one_row_with_their_spread(tmp_path):
    """Table 1 over seeds: 'CSWL' and 'CSWL-seed1' are one row (mean of the seeds' means, sample std over them);
    the rig and one-seed models have no spread; the scatter pairs the first seed's models only."""
    import csv

    from physface.evaluate import scatter_pairs, seed_base, write_report

    assert [seed_base(n) for n in ("CSWL-seed1", "single-id0-seed12", "single-id0", "CSWL-seedx")] == [
        "CSWL", "single-id0", "single-id0", "CSWL-seedx"]  # fmt: skip
    rig = {"a": np.array([0.5, 0.7])}
    res = lambda name, e, ids=("a",): {"name": name, "identities": list(ids), "frame_errors": np.asarray(e),  # noqa: E731
                                       "codes": None, "labels": None, "cross": []}  # fmt: skip
    results = [res("CSWL", [0.2, 0.4]), res("CSWL-seed1", [0.4, 0.6]), res("single-a", [0.3, 0.3]),
               res("single-a-seed1", [9.0, 9.0])]  # fmt: skip
    out = write_report(results, rig, tmp_path)
    rows = {r["method"]: r for r in csv.DictReader(open(tmp_path / "table1.csv"))}
    assert list(rows) == ["Linear Blendshape Rig", "CSWL", "single-a"]
    assert float(rows["CSWL"]["vertex_error_mm"]) == pytest.approx(0.4)  # (0.3 + 0.5) / 2
    assert float(rows["CSWL"]["seed_std_mm"]) == pytest.approx(np.std([0.3, 0.5], ddof=1), abs=1e-6)
    assert rows["CSWL"]["seeds"] == "2" and rows["Linear Blendshape Rig"]["seed_std_mm"] == ""
    assert float(rows["single-a"]["vertex_error_mm"]) == pytest.approx((0.3 + 9.0) / 2, abs=1e-6)
    assert "| CSWL | 0.4000 | 0.1414 | 2 |" in (tmp_path / "table1.md").read_text()
    assert out["table"][1] == ("CSWL", pytest.approx(0.4))
    pairs = scatter_pairs(results, rig)
    assert [(m.tolist(), s.tolist()) for m, s in pairs] == [([0.2, 0.4], [0.3, 0.3])]


def test_the_scatter_pairs_each_single_model_with_its_own_identity_frames():
    """Identities whose names sort otherwise than their training order (id10 before id2)."""
    from physface.evaluate import scatter_pairs

    rig = {"id2": np.zeros(3), "id10": np.zeros(2)}  # training order: id2 (frames 0-2), then id10 (3-4)
    multi = {"name": "CSWL", "identities": ["id2", "id10"], "frame_errors": np.arange(5.0)}
    singles = [
        {"name": "single-id10", "identities": ["id10"], "frame_errors": np.array([10.0, 11.0])},
        {"name": "single-id2", "identities": ["id2"], "frame_errors": np.array([20.0, 21.0, 22.0])},
    ]
    pairs = scatter_pairs([multi, *singles], rig)
    assert [(m.tolist(), s.tolist()) for m, s in pairs] == [
        ([3.0, 4.0], [10.0, 11.0]),
        ([0.0, 1.0, 2.0], [20.0, 21.0, 22.0]),
    ]
    assert scatter_pairs(singles, rig) == []

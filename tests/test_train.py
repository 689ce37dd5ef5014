"""Actuation training: the loss falls on a tiny two-identity problem, and a resumed run equals an uninterrupted one."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import box_surface
from physface.sim import ShapeTargetingSim, SimConfig
from physface.simulate import BoneAttachment
from physface.train import IdentityData, TrainConfig, Trainer
from physface.voxelize import VoxelizeConfig, voxelize


def _identity(name, size, T, seed):
    face = box_surface(size)
    skull = box_surface((size[0] - 2.0, size[1] - 2.0, 1.5), corner=(1.0, 1.0, 0.5))
    mesh, emb, _ = voxelize(face, skull, None, VoxelizeConfig(spacing_mm=2.0))
    bones = BoneAttachment.from_embedding(mesh, emb)
    sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-8), attachment=bones.W)
    rng = np.random.default_rng(seed)
    b = rng.random((T, 2))
    S1 = np.diag([0.15, -0.075, -0.075])  # contraction/elongation modes, volume preserving
    S2 = np.array([[0, 0.1, 0], [0.1, 0, 0], [0, 0, 0]])
    S = b[:, 0, None, None] * S1 + b[:, 1, None, None] * S2
    A = torch.linalg.matrix_exp(torch.as_tensor(S))[:, None, None].expand(T, mesh.n_hexes, 8, 3, 3).contiguous()
    x, _, _ = sim.forward(A, bones.targets(None, T))
    W = emb["face"].matrix(mesh.hexes, mesh.n_nodes)
    frames = np.stack([W @ xi for xi in x.numpy()])
    jaws = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
    return IdentityData(name=name, hexmesh=mesh, embedding=emb, faces=emb.faces["face"], jaw_frame=np.eye(4),
                        frames_face=frames, frames_jaw=jaws, weights=b, lattice_fit=x.numpy())  # fmt: skip


@pytest.fixture(scope="module")
def identities():
    return [_identity("a", (8.0, 6.0, 6.0), 6, 0), _identity("b", (10.0, 6.0, 6.0), 6, 1)]


def _config(**kw):
    base = dict(steps=20, lr=3e-3, lr_final=3e-3, identities_per_step=2, frames_per_identity=3, w_act=1e-3,
                network=dict(width=32, depth=2, code_width=16, style_dim=4, omega0=3.0),
                simulate=dict(rtol=1e-7), val_sequences=0)  # fmt: skip
    base.update(kw)
    return TrainConfig.from_dict(base)


def test_loss_falls(identities):
    tr = Trainer(identities, _config())
    first = [tr.train_step()["position"] for _ in range(3)]
    for _ in range(14):
        rec = tr.train_step()
    last = [tr.train_step()["position"] for _ in range(3)]
    assert np.mean(last) < 0.7 * np.mean(first), (first, last)
    assert rec["pd_iterations"] > 0 and rec["seconds_backward"] > 0


def test_resume_equals_uninterrupted(identities, tmp_path):
    cfg = _config(steps=6)
    a = Trainer(identities, cfg)
    for _ in range(6):
        a.train_step()
    b = Trainer(identities, cfg)
    for _ in range(3):
        b.train_step()
    torch.save(b.state(), tmp_path / "ckpt.pt")
    c = Trainer(identities, cfg)
    st = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    c.load_state(st)
    for pb, pc, saved in zip(b.ids, c.ids, st["caches"], strict=True):
        # the checkpoint keeps the warm starts of the frames training replaced, and only those
        assert pb.touched.any() and len(saved["frames"]) == pb.touched.sum()
        assert (pc.touched == pb.touched).all() and torch.equal(pc.cache, pb.cache)
    assert all(len(saved["frames"]) == 0 for saved in Trainer(identities, cfg).state()["caches"])
    for _ in range(3):
        c.train_step()
    for (n, pa), pc in zip(a.model.state_dict().items(), c.model.state_dict().values()):
        assert torch.allclose(pa, pc, atol=1e-5, rtol=1e-4), n


def test_a_checkpoint_of_other_settings_is_not_resumed(identities, tmp_path):
    from physface.train import run_training

    def run(cfg, name):
        out = [tmp_path / f"{name}.{ext}" for ext in ("pt", "json", "log.json")]
        return run_training(identities, cfg, "cpu", *out, checkpoint=tmp_path / "ckpt.pt")

    run(_config(steps=2, checkpoint_every=1, w_act=1e-2), "first")
    other = _config(steps=2, checkpoint_every=1)
    resumed, fresh = run(other, "second"), Trainer(identities, other)
    for _ in range(2):
        fresh.train_step()
    assert [r["step"] for r in resumed.history] == [0, 1]
    for (n, pa), pb in zip(fresh.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.allclose(pa, pb, atol=1e-6), n
    again = run(other, "second")  # same settings: resumes at the end, no further step
    assert again.step == 2 and len(again.history) == 2


def test_a_checkpoint_of_other_code_is_not_resumed(identities, tmp_path, monkeypatch, caplog):
    import physface.train as tr

    def run():
        out = [tmp_path / f"m.{ext}" for ext in ("pt", "json", "log.json")]
        caplog.clear()
        with caplog.at_level("INFO", logger="physface.train"):
            model = tr.run_training(identities, _config(steps=2, checkpoint_every=1), "cpu", *out,
                                    checkpoint=tmp_path / "ckpt.pt")  # fmt: skip
        return model, caplog.text

    assert tr.code_digest() == tr.code_digest() and len(tr.code_digest()) == 32
    assert "resumed" not in run()[1]
    assert "resumed from" in run()[1]  # the same code resumes the finished run
    monkeypatch.setattr(tr, "code_digest", lambda: "changed")
    again, text = run()  # other package source: starts afresh
    assert "other settings, inputs or code; starting afresh" in text and "resumed from" not in text
    assert again.step == 2
    assert '"code": "changed"' in torch.load(tmp_path / "ckpt.pt", weights_only=True)["fingerprint"]


@pytest.mark.parametrize("variant", ["N", "CS", "CSL", "CSW", "displacement"])
def test_variants_train_a_few_steps(identities, variant):
    tr = Trainer(identities, _config(variant=variant, steps=2))
    rec = [tr.train_step() for _ in range(2)]
    assert all(np.isfinite(r["position"]) for r in rec)
    assert (rec[-1]["pd_iterations"] > 0) == (variant != "displacement")


def test_single_identity_variants_refuse_several_identities(identities):
    with pytest.raises(ValueError, match="one identity"):
        Trainer(identities, _config(variant="single"))
    tr = Trainer(identities[:1], _config(variant="yang2022", steps=1))
    assert np.isfinite(tr.train_step()["position"])


def test_contact_fine_tuning_steps_through_the_contact_layer(identities, tmp_path):
    """train with contact from a trained model: the frames are solved by IPC (their states cached and
    intersection-free) and the step moves the weights; a model without lip masks is refused."""
    from dataclasses import replace as dc_replace

    from physface.train import run_training

    base = Trainer(identities, _config(steps=1))
    base.train_step()
    torch.save(base.model.state_dict(), tmp_path / "m.pt")
    (tmp_path / "m.json").write_text(__import__("json").dumps(base.meta()))
    with_lips = [dc_replace(d, lip_mask=np.ones(len(d.frames_face[0]), bool)) for d in identities]
    # every step sees all 6 frames of both identities, so its loss is one function of the weights: a small first
    # step along the gradient through the contact layer must lower it (a wrong gradient raises it)
    cfg = _config(steps=2, contact={"dhat_mm": 0.1}, lr=1e-4, lr_final=1e-4, frames_per_identity=6)
    tr = run_training(with_lips, cfg, "cpu", tmp_path / "o.pt", tmp_path / "o.json", tmp_path / "log.json",
                      tmp_path / "ck.pt", init_model=tmp_path / "m.pt", init_meta=tmp_path / "m.json")  # fmt: skip
    assert all(np.isfinite(r["position"]) and r["pd_iterations"] > 0 for r in tr.history)
    assert tr.history[1]["position"] < tr.history[0]["position"] - 1e-4, [r["position"] for r in tr.history]
    p = tr.ids[0]
    moved = np.abs(p.contact_cache - p.data.hexmesh.nodes).reshape(len(p.contact_cache), -1).max(1)
    assert (moved > 0).any() and not any(p.contact.has_intersections(x) for x in p.contact_cache)
    start = torch.load(tmp_path / "m.pt", weights_only=True)
    end = torch.load(tmp_path / "o.pt", weights_only=True)
    assert max(float((start[k] - end[k]).abs().max()) for k in start) > 0
    with pytest.raises(ValueError, match="lip mask"):
        Trainer(identities, cfg)


def test_jaw_supervision_is_the_mandible_point_distance(identities):
    """Tracked jaw = predicted jaw composed with a rotation by theta about an axis at distance r from the single
    mandible point: the supervision is the chord 2 r sin(theta / 2) [mm]; without mandible points it is the
    transforms' Frobenius distance, here ||Rz(theta) - I||_F = 2 sqrt(1 - cos theta)."""
    from physface.networks import jaw_to_identity

    tr = Trainer(identities[:1], _config())
    p, frames = tr.ids[0], torch.arange(4)
    with torch.no_grad():
        z = tr.model.code(p.weights[frames], tr.model.style_codes[0].expand(4, -1))
        pred = jaw_to_identity(tr.model.jaw_transform(z), p.jaw_frame).double()
    r, theta = 50.0, 0.02
    Rz = torch.eye(4, dtype=torch.float64)
    Rz[:2, :2] = torch.tensor([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    p.jaw_target = p.jaw_target.clone()
    p.jaw_target[frames] = pred @ Rz
    assert p.jaw_points is None  # the fixture has no mandible
    assert float(tr.jaw_loss(0, frames).detach()) == pytest.approx(2 * np.sqrt(1 - np.cos(theta)), rel=1e-5)
    p.jaw_points = torch.tensor([[r, 0.0, 7.0]], dtype=torch.float64)  # distance r from the z axis
    assert float(tr.jaw_loss(0, frames).detach()) == pytest.approx(2 * r * np.sin(theta / 2), rel=1e-5)


def _with_sequences(identities, fit: bool = False):
    """The identities with two performance sequences of 3 frames (the second one held out for validation) and,
    with ``fit``, their lattices (the simulated equilibria behind the captured faces), else none."""
    from dataclasses import replace as dc_replace

    return [dc_replace(d, sequence=np.repeat([0, 1], 3), lattice_fit=d.lattice_fit if fit else None)
            for d in identities]  # fmt: skip


def test_validation_split_holds_out_the_last_sequences():
    from physface.train import split_frames

    seq = np.array([4, 4, 1, 1, 7, 7, 7])  # labels in order of appearance, not sorted
    train, val = split_frames(seq, 7, 1)
    assert train.tolist() == [0, 1, 2, 3] and val.tolist() == [4, 5, 6]
    train, val = split_frames(seq, 7, 2)
    assert train.tolist() == [0, 1] and val.tolist() == [2, 3, 4, 5, 6]
    assert split_frames(None, 5, 0)[0].tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="1 performance sequence"):
        split_frames(None, 5, 1, "id9")


def test_training_never_simulates_a_validation_frame(identities):
    """Steps draw training frames only: the warm-start cache of the held-out frames stays at rest until a
    validation simulates them."""
    tr = Trainer(_with_sequences(identities), _config(val_sequences=1))
    for _ in range(4):
        tr.train_step()
    for p in tr.ids:
        assert torch.equal(p.cache[p.val_idx], p.sim.rest.expand(len(p.val_idx), -1, -1))
        assert not torch.equal(p.cache[p.train_idx], p.sim.rest.expand(len(p.train_idx), -1, -1))
    v = tr.validate()
    assert set(v) == {"val", "val_a", "val_b"} and v["val"] == pytest.approx((v["val_a"] + v["val_b"]) / 2)


def test_early_stop_keeps_the_best_model_and_divergence_names_the_step(identities):
    from physface.train import TrainingDiverged

    tr = Trainer(_with_sequences(identities), _config(val_sequences=1, patience=2, min_improvement=0.01))
    assert tr.after_validation(1.0) and tr.best["val"] == 1.0 and tr.stale == 0
    tr.step = 5
    assert not tr.after_validation(0.995)  # under the 1% gain: kept as the best, but patience runs
    assert tr.best == {"step": 5, "val": 0.995, "model": tr.best["model"]} and tr.stale == 1 and tr.stopped is None
    tr.after_validation(1.2)
    assert tr.stale == 2 and "early stop at step 5" in tr.stopped
    tr.step = 9
    with pytest.raises(TrainingDiverged, match="at step 9"):
        tr.after_validation(float("nan"))
    with pytest.raises(TrainingDiverged, match="at step 9"):
        tr.after_validation(10.0)  # more than 5x the best


def test_physics_informed_start_regresses_onto_the_inverted_actuations(identities):
    """The regression onto A* = S(F(lattice)) (no simulation) lowers its loss, and the simulated faces of the
    training frames come far closer to the capture than the untrained model's; the warm-start cache of training
    frames is the fit."""
    ids = _with_sequences(identities, fit=True)
    tr = Trainer(ids, _config(val_sequences=1, fit_steps=100, fit_lr=3e-3, steps=0, fit_points=512, fit_frames=3))
    p = tr.ids[0]
    assert p.fit_target.shape == (3, p.X.shape[0], 6) and tr.total_steps == 100 and tr.fitting
    assert torch.equal(p.cache[p.train_idx], torch.as_tensor(ids[0].lattice_fit[p.train_idx]))

    def train_error():
        with torch.no_grad():
            fr = [torch.as_tensor(q.train_idx) for q in tr.ids]
            return np.mean([float((tr.predict(k, f, warm=False)[0] - q.target[f]).norm(dim=-1).mean())
                            for k, (q, f) in enumerate(zip(tr.ids, fr))])  # fmt: skip

    e0 = train_error()
    losses = [tr.step_once()["fit"] for _ in range(100)]
    assert not tr.fitting and np.mean(losses[-10:]) < 0.7 * np.mean(losses[:10]), losses  # 0.45-0.56 over seeds 0-3
    e1 = train_error()
    assert e1 < 0.6 * e0, (e0, e1)
    with pytest.raises(ValueError, match="fitted lattices"):
        Trainer(_with_sequences(identities), _config(val_sequences=1, fit_steps=5))


def test_a_checkpoint_of_other_inputs_is_not_resumed_and_more_steps_continue(identities, tmp_path):
    """A finished run's checkpoint: the same run with the faces moved 5 mm starts afresh; the same inputs with
    more steps continue from where it ended."""
    from dataclasses import replace as dc_replace

    from physface.train import run_training

    def run(ids, cfg, name):
        out = [tmp_path / f"{name}.{ext}" for ext in ("pt", "json", "log.json")]
        return run_training(ids, cfg, "cpu", *out, checkpoint=tmp_path / "ckpt.pt", out_curve=tmp_path / "c.png")

    ids = _with_sequences(identities)
    first = run(ids, _config(steps=2, val_sequences=1, val_every=1), "first")
    # an end-to-end start is validated before its first step
    assert [r["phase"] for r in first.history] == ["validation"] + ["train", "validation"] * 2
    assert first.history[0]["step"] == 0
    assert (tmp_path / "c.png").stat().st_size > 1000
    moved = [dc_replace(d, frames_face=d.frames_face + 5.0) for d in ids]
    fresh = run(moved, _config(steps=2, val_sequences=1, val_every=1), "moved")
    assert [r["step"] for r in fresh.history if r["phase"] == "train"] == [0, 1]
    more = run(moved, _config(steps=3, val_sequences=1, val_every=1), "moved")
    assert [r["step"] for r in more.history if r["phase"] == "train"] == [0, 1, 2]
    meta = __import__("json").loads((tmp_path / "moved.json").read_text())
    assert meta["step"] == 3 and meta["best"]["step"] in (0, 1, 2, 3) and meta["val_frames"] == {"a": 3, "b": 3}


def _with_expressions(identities):
    """The identities with their two static expressions (b = e_1, e_2 simulated as the frames were)."""
    from dataclasses import replace as dc_replace

    out = []
    for d in identities:
        mesh = d.hexmesh
        bones = BoneAttachment.from_embedding(mesh, d.embedding)
        sim = ShapeTargetingSim(mesh, SimConfig(rtol=1e-8), attachment=bones.W)
        S = torch.tensor(np.array([np.diag([0.15, -0.075, -0.075]), [[0, 0.1, 0], [0.1, 0, 0], [0, 0, 0]]]))
        A = torch.linalg.matrix_exp(S)[:, None, None].expand(2, mesh.n_hexes, 8, 3, 3).contiguous()
        x, _, _ = sim.forward(A, bones.targets(None, 2))
        W = d.embedding["face"].matrix(mesh.hexes, mesh.n_nodes)
        faces = np.stack([W @ xi for xi in x.numpy()])
        jaws = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()  # the fixture has no mandible: any jaw will do
        c, s_ = np.cos(0.2), np.sin(0.2)
        jaws[0, 1:3, 1:3] = [[c, -s_], [s_, c]]
        jaws[1, :3, 3] = (0.0, 0.5, 1.0)
        out.append(dc_replace(d, expressions=(faces, jaws)))
    return out


def test_expression_basis_reproduces_the_static_expressions(identities):
    """With expression_basis and N_A's output zeroed, the model is the actuation rig: driven by b = e_k it
    simulates the k-th static expression (to the lattice fit's error), and the actuation regularizer, which acts
    on the network's part only, is exactly 0."""
    ids = _with_expressions(identities)
    tr = Trainer(ids, _config(expression_basis=True, variant="CS"))
    with torch.no_grad():
        tr.model.actuation.out.weight.zero_()
        tr.model.actuation.out.bias.zero_()
    for k, (p, d) in enumerate(zip(tr.ids, ids)):
        assert p.basis.shape == (2, p.X.shape[0], 6)
        faces = torch.as_tensor(d.expressions[0])
        moved = (faces - p.neutral[None]).norm(dim=-1).mean(1)  # each expression's mean motion
        with torch.no_grad():
            face, _, _ = tr.predict(k, torch.arange(2), weights=torch.eye(2), warm=False)
        err = (face - faces).norm(dim=-1).mean(1)
        assert (err < 0.05 * moved).all(), (err, moved)
        p.weights[:2] = torch.eye(2)
        assert float(tr.losses(k, torch.arange(2))["actuation"].detach()) == pytest.approx(0.0, abs=1e-6)
        with torch.no_grad():  # the jaw: N_B's output on the blend of the expressions' mandibles
            tr.model.jaw[-1].weight.zero_()
            tr.model.jaw[-1].bias.zero_()
            jaw = tr.constraints(k, torch.eye(2))[2]
        assert np.allclose(jaw.double().numpy(), d.expressions[1], atol=1e-6)
    with pytest.raises(ValueError, match="static expressions"):
        Trainer(identities, _config(expression_basis=True))


def test_basis_mixing_and_style_bases(identities, tmp_path):
    """basis_mixing: c = b + MLP_c(z) mixes the basis (a constant shift of c shows in the field); a training
    style's bases saved with the model and read back give the same styled basis; resampling is exact on
    coincident points and keeps a constant field."""
    from physface.train import load_bases, resample_basis, save_bases

    ids = _with_expressions(identities)
    net = dict(width=32, depth=2, code_width=16, style_dim=4, omega0=3.0, basis_mixing=True)
    tr = Trainer(ids, _config(expression_basis=True, variant="CS", network=net))
    p = tr.ids[0]
    with torch.no_grad():
        tr.model.actuation.out.weight.zero_()
        tr.model.actuation.out.bias.zero_()
        tr.model.mixing[-1].weight.zero_()
        tr.model.mixing[-1].bias.copy_(torch.tensor([0.5, 0.0]))
        Ac = tr.constraints(0, torch.zeros(1, 2))[1]
    from physface.layer import sym_from6

    assert torch.allclose(Ac[0], torch.eye(3) + sym_from6(0.5 * p.basis[0]), atol=1e-6)
    # own style: own basis; the other identity's style: its basis resampled at this one's points
    B, J = tr.styled_basis(0, {"a": 1.0})
    assert torch.equal(B, p.basis) and torch.equal(J, p.jaw_basis)
    B, J = tr.styled_basis(0, {"b": 1.0})
    q = tr.ids[1]
    assert B.shape == p.basis.shape and torch.equal(J, q.jaw_basis)
    assert torch.allclose(resample_basis(q.X, q.basis, q.X), q.basis)
    const = torch.ones(2, len(q.X), 6)
    assert torch.allclose(resample_basis(q.X, const, p.X), torch.ones(2, len(p.X), 6))
    save_bases(tmp_path / "bases.npz", tr.style_bases())
    stored = load_bases(tmp_path / "bases.npz", ["a", "b"], 2)
    tr.stored_bases = stored
    B2, J2 = tr.styled_basis(0, {"b": 1.0})
    assert torch.allclose(B2, B, atol=1e-3 * float(B.abs().max())) and torch.allclose(J2, J)
    with pytest.raises(ValueError, match="style"):
        tr.styled_basis(0, {"c": 1.0})
    from physface.io import InputError

    with pytest.raises(InputError, match="trained on"):
        load_bases(tmp_path / "bases.npz", ["a", "x"], 2)
    with pytest.raises(ValueError, match="static expressions"):
        Trainer(identities, _config(expression_basis=True))


def test_bad_expressions_name_the_file(tmp_path):
    from physface.io import InputError, save_npz
    from physface.train import load_expressions

    path = tmp_path / "expressions.npz"
    save_npz(path, {"face": np.zeros((3, 10, 3)), "mandible": np.tile(np.eye(4), (3, 1, 1))})
    face, jaw = load_expressions(path, 10, 3)
    assert face.shape == (3, 10, 3) and jaw.shape == (3, 4, 4)
    with pytest.raises(InputError, match=r"expressions.npz.*\(4,10,3\)"):
        load_expressions(path, 10, 4)  # the model has 4 blendweights
    save_npz(path, {"face": np.full((3, 10, 3), np.nan), "mandible": np.tile(np.eye(4), (3, 1, 1))})
    with pytest.raises(InputError, match="NaN"):
        load_expressions(path, 10, 3)
    assert load_expressions(None, 10, 3) is None


def test_a_corrupt_checkpoint_names_the_file_and_the_remedy(identities, tmp_path):
    """The checkpoint is read before any step: a truncated one is one sentence, and nothing else is written."""
    from physface.io import InputError
    from physface.train import run_training

    (tmp_path / "ck.pt").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(InputError, match="ck.pt: is not a readable checkpoint .*delete it to start afresh"):
        run_training(identities, _config(steps=1), "cpu", tmp_path / "m.pt", tmp_path / "m.json",
                     tmp_path / "log.json", tmp_path / "ck.pt")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.pt"]


class _RotateAndBend(torch.nn.Module):
    """An analytic map phi: material -> canonical, ``phi(x) = R0 x + (0, 0, kappa x0^2)`` (a rotation and a bend),
    with its exact Jacobian ``R0 + 2 kappa x0 e_z e_x^T``."""

    def __init__(self, R0: np.ndarray, kappa: float):
        super().__init__()
        self.register_buffer("R0", torch.as_tensor(R0, dtype=torch.float32))
        self.kappa = kappa

    def forward(self, x):
        y = x @ self.R0.T
        return y + self.kappa * torch.stack([torch.zeros_like(x[:, 0]), torch.zeros_like(x[:, 0]), x[:, 0] ** 2], -1)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        J = np.broadcast_to(self.R0.double().numpy(), (len(x), 3, 3)).copy()
        J[:, 2, 0] += 2 * self.kappa * x[:, 0]
        return J


@pytest.mark.parametrize("variant", ["N", "CS", "CSW"])
def test_the_canonical_space_and_the_warp_with_an_analytic_map(identities, variant):
    """N queries the network at the material Gauss points, CS at phi(X), CSW at phi(X) and warps the canonical
    actuation back as ``R^T A R`` with R = polar(d phi / dx) (Eq. 3); a transposed warp or a material-space
    fallback fails here."""
    from dataclasses import replace as dc_replace

    from scipy.linalg import polar
    from scipy.spatial.transform import Rotation

    R0 = Rotation.from_rotvec(np.deg2rad(40.0) * np.array([1.0, 1.0, 0.0]) / np.sqrt(2)).as_matrix()
    phi = _RotateAndBend(R0, kappa=0.01)
    data = [dc_replace(d, mapping=phi) for d in identities]
    tr = Trainer(data, _config(variant=variant, steps=0))
    p = tr.ids[0]
    G = p.data.hexmesh.gauss_points().reshape(-1, 3)
    want_X = G if variant == "N" else phi(torch.as_tensor(G, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(p.X.double().numpy(), want_X, atol=1e-4)
    a0 = torch.tensor([0.2, 0.0, -0.1, 0.0, 0.0, 0.15])  # canonical A - I: (xx, yy, zz, yz, xz, xy)
    tr.model.field = lambda X, m, b=None: a0.expand(m.shape[0], X.shape[-2], 6)
    with torch.no_grad():
        A = tr.constraints(0, p.weights[:2])[0].reshape(2, -1, 3, 3).numpy()
    Ac = np.eye(3) + np.array([[0.2, 0.15, 0.0], [0.15, 0.0, 0.0], [0.0, 0.0, -0.1]])
    if variant == "CSW":
        R = np.stack([polar(J)[0] for J in phi.jacobian(G)])
        want = np.einsum("nji,jk,nkl->nil", R, Ac, R)  # R^T Ac R per point
        transposed = np.einsum("nij,jk,nlk->nil", R, Ac, R)  # R Ac R^T: the wrong order
        assert np.abs(want - transposed).max() > 0.05  # the test tells the two apart
        assert p.R is not None and np.abs(np.linalg.det(R) - 1).max() < 1e-9
    else:
        want = np.broadcast_to(Ac, (len(G), 3, 3))
        assert p.R is None
    np.testing.assert_allclose(A[0], want, atol=1e-5)
    np.testing.assert_allclose(A[1], want, atol=1e-5)


def test_frame_components_are_what_the_basis_misses():
    """frame_components: frames made of the basis plus two hidden fields give two components that span exactly the
    hidden fields' part outside the basis, are orthogonal to the basis (Frobenius norm of the 3x3 actuations), and
    have coefficients of RMS 1 over the frames; more components than frames is refused."""
    from physface.io import InputError
    from physface.train import SYM6_WEIGHTS, frame_components

    g = torch.Generator().manual_seed(0)
    n, T = 50, 12
    basis = torch.randn(3, n, 6, generator=g)
    hidden = torch.randn(2, n, 6, generator=g)
    b, q = torch.rand(T, 3, generator=g), torch.randn(T, 2, generator=g)
    targets = torch.einsum("tk,kni->tni", b, basis) + torch.einsum("tj,jni->tni", q, hidden)
    P, q_fit = frame_components(basis, targets, 2)
    assert P.shape == (2, n, 6) and q_fit.shape == (T, 2)
    w = torch.tensor(SYM6_WEIGHTS).sqrt()

    def flat(a):
        return (a.double() * w.double()).reshape(len(a), -1)

    Bf, Pf, Hf, Xf = flat(basis), flat(P), flat(hidden), flat(targets)
    assert (Pf @ Bf.T).abs().max() < 1e-3 * Pf.norm() * Bf.norm(dim=1).max()
    # the frames less their basis fit lie in the components' span
    fit = torch.linalg.lstsq(torch.cat([Bf, Pf]).T, Xf.T).solution
    resid = Xf - fit.T @ torch.cat([Bf, Pf])
    assert resid.norm() < 1e-4 * Xf.norm(), float(resid.norm() / Xf.norm())
    # coefficients of the residuals on the components: RMS 1 each
    R = Xf - torch.linalg.lstsq(Bf.T, Xf.T).solution.T @ Bf
    coef = R @ Pf.T / (Pf * Pf).sum(1)
    assert torch.allclose(coef.pow(2).mean(0), torch.ones(2, dtype=coef.dtype), rtol=1e-3)
    assert torch.allclose(q_fit.double(), coef, atol=1e-3)  # and they are the frames' coefficients it returns
    assert torch.allclose(Xf @ Pf.T / (Pf * Pf).sum(1), coef, atol=1e-3)  # (the frames' own projections)
    # and the hidden fields' part outside the basis is in the components' span
    Hr = Hf - torch.linalg.lstsq(Bf.T, Hf.T).solution.T @ Bf
    Hres = Hr - torch.linalg.lstsq(Pf.T, Hr.T).solution.T @ Pf
    assert Hres.norm() < 1e-4 * Hr.norm()
    with pytest.raises(InputError, match="at least as many training frames"):
        frame_components(basis, targets, T + 1)


def test_basis_components_train_store_and_come_back(identities, tmp_path, caplog):
    """basis_components: the basis gains J rows from the training frames, weighed by J more mixing outputs that
    start at 0; a model read back without its training frames takes them from its stored bases (the same
    field), refuses to run without them, and an identity it was not trained on keeps zeros with a warning."""
    from dataclasses import replace as dc_replace

    from physface.io import InputError
    from physface.train import save_bases

    ids = [dc_replace(d, sequence=np.repeat([0, 1], 3), expressions=e.expressions)
           for d, e in zip(identities, _with_expressions(identities))]  # fmt: skip
    net = dict(width=32, depth=2, code_width=16, style_dim=4, omega0=3.0, basis_mixing=True, basis_components=2)
    cfg = _config(expression_basis=True, variant="CS", network=net, val_sequences=1, fit_steps=5, fit_points=64)
    tr = Trainer(ids, cfg)
    p = tr.ids[0]
    assert p.basis.shape == (4, p.X.shape[0], 6) and float(p.basis[2:].abs().max()) > 0
    b = p.weights[:2]
    with torch.no_grad():
        c = tr.model.mixing_weights(tr.model.code(b, tr.model.style_codes[0].expand(2, -1)), b)
    assert c.shape == (2, 4) and float((c[:, :2] - b).abs().max()) < 0.05 and float(c[:, 2:].abs().max()) < 0.05
    save_bases(tmp_path / "bases.npz", tr.style_bases())
    ev = Trainer(ids, cfg.for_evaluation())
    ev.model.load_state_dict(tr.model.state_dict())
    assert float(ev.ids[0].basis[2:].abs().max()) == 0.0
    with pytest.raises(InputError, match="basis_components"):
        ev.use_stored_components(tmp_path / "missing.npz")
    ev.use_stored_components(tmp_path / "bases.npz")
    for q, r in zip(ev.ids, tr.ids):
        assert torch.allclose(q.basis, r.basis, atol=2e-3 * float(r.basis.abs().max()))
    with torch.no_grad():
        A0, A1 = tr.constraints(0, b)[1], ev.constraints(0, b)[1]
    assert torch.allclose(A0, A1, atol=1e-3)
    other = Trainer([dc_replace(ids[0], name="c")], cfg.for_evaluation())
    other.net_config, other.style_names = tr.net_config, ["a", "b"]
    with caplog.at_level("WARNING", logger="physface.train"):
        other.use_stored_components(tmp_path / "bases.npz")
    assert "not one the model was trained on" in caplog.text and float(other.ids[0].basis[2:].abs().max()) == 0.0


def test_kernel_mixing_learns_a_nonlinear_map_and_round_trips(tmp_path):
    """KernelMixing.fit: on a map with pairwise and saturating terms (what a style does to the weights) the held-out
    error is far below the linear part's, the choice of width and ridge is made on the held frames only, and the
    stored arrays give back the same map; basis_weights recovers exact weights of frames built from the rows."""
    from physface.kernel_mixing import KernelMixing, MixingBlend, basis_weights
    from physface.train import SYM6_WEIGHTS

    rng = np.random.default_rng(0)
    T, K, R = 400, 4, 3
    b = rng.random((T, K))
    y = np.stack([b[:, 0] + 0.8 * b[:, 1] * b[:, 2], np.tanh(2 * b[:, 3]) - 0.5 * b[:, 0] ** 2,
                  b[:, 1] - b[:, 2] + 0.6 * b[:, 0] * b[:, 3]], 1)  # fmt: skip
    bt, yt = torch.as_tensor(b, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    m = KernelMixing.fit(bt[:350], yt[:350], np.arange(350) >= 300)
    lin = KernelMixing._solve(bt[:350].double(), yt[:350].double(), None, 0.1, np.inf)
    new = torch.as_tensor(rng.random((200, K)), dtype=torch.float32)
    yn = torch.stack([new[:, 0] + 0.8 * new[:, 1] * new[:, 2], torch.tanh(2 * new[:, 3]) - 0.5 * new[:, 0] ** 2,
                      new[:, 1] - new[:, 2] + 0.6 * new[:, 0] * new[:, 3]], 1)  # fmt: skip
    e_kernel = float(((m(new) - yn) ** 2).mean())
    e_lin = float(((lin(new.double()).float() - yn) ** 2).mean())
    assert e_kernel < 0.1 * e_lin, (e_kernel, e_lin)
    # with too few frames beside the held sequence (or none held) the map is the rig c = [b, 0], exactly
    rig = KernelMixing.fit(bt[:9], yt[:9], np.arange(9) >= 4)  # 4 frames beside the held ones, K + 1 = 5 weights
    assert torch.equal(rig(new), new[:, :R])
    assert torch.equal(KernelMixing.fit(bt, yt, np.zeros(T, bool))(new), new[:, :R])
    np.savez(tmp_path / "k.npz", **m.to_arrays("kernel_a_"))
    back = KernelMixing.from_arrays(np.load(tmp_path / "k.npz"), "kernel_a_")
    assert torch.allclose(back(new), m(new), atol=1e-5) and back.gamma == m.gamma
    assert KernelMixing.from_arrays(np.load(tmp_path / "k.npz"), "kernel_b_") is None
    assert torch.allclose(MixingBlend([(0.25, m), (0.75, m)])(new), m(new), atol=1e-6)
    # least-squares weights of the rows
    rows = torch.as_tensor(rng.normal(size=(R, 50, 6)), dtype=torch.float32)
    w = torch.as_tensor(rng.normal(size=(7, R)), dtype=torch.float32)
    y, gram = basis_weights(rows, torch.einsum("tr,rni->tni", w, rows))
    assert torch.allclose(y, w, atol=1e-4)
    flat = (rows.double() * torch.tensor(SYM6_WEIGHTS, dtype=torch.float64).sqrt()).reshape(R, -1)
    assert torch.allclose(gram, flat @ flat.T)


def test_kernel_mixing_trains_stores_and_drives_inference(tmp_path):
    """kernel_mixing: each identity's mixing is fitted to its training frames (the start is the kernel map, MLP_c's
    output 0), stored with the bases; a model read back takes it from there (the same actuations), refuses a bases
    file without it, naming the file, and a transferred style brings its own mixing."""
    from dataclasses import replace as dc_replace

    from physface.evaluate import in_style
    from physface.io import InputError
    from physface.kernel_mixing import KernelMixing
    from physface.train import save_bases

    # 4 sequences of 6 frames: the last validates, the one before chooses the kernel; A = expm(sum b_k S_k) is not
    # linear in b, so the fitted map is not the rig
    many = [_identity("a", (8.0, 6.0, 6.0), 24, 0), _identity("b", (10.0, 6.0, 6.0), 24, 1)]
    ids = [dc_replace(d, sequence=np.repeat([0, 1, 2, 3], 6), expressions=e.expressions)
           for d, e in zip(many, _with_expressions(many))]  # fmt: skip
    net = dict(width=32, depth=2, code_width=16, style_dim=4, omega0=3.0, basis_mixing=True)
    cfg = _config(expression_basis=True, kernel_mixing=True, variant="CS", network=net, val_sequences=1, fit_steps=2,
                  fit_points=64)  # fmt: skip
    tr = Trainer(ids, cfg)
    p = tr.ids[0]
    assert isinstance(p.kernel, KernelMixing) and p.kernel.anchors.shape == (len(p.train_idx), 2)
    b = p.weights[:3]
    for q in tr.ids:  # chosen on the held sequence: not the rig c = b
        assert float((q.kernel(b) - b).abs().max()) > 1e-4
    assert float((tr.ids[1].kernel(b) - p.kernel(b)).abs().max()) > 1e-4
    with torch.no_grad():
        c = tr.mixing(0, tr.model.code(b, tr.model.style_codes[0].expand(3, -1)), b)
    assert float((c - p.kernel(b)).abs().max()) < 0.05  # MLP_c starts near 0 over the kernel map
    with pytest.raises(InputError, match="missing.npz.*kernel_mixing"):
        ev = Trainer(ids, cfg.for_evaluation())
        ev.use_stored_components(tmp_path / "missing.npz")
    save_bases(tmp_path / "plain.npz", tr.style_bases())
    ev = Trainer(ids, cfg.for_evaluation())
    assert ev.ids[0].kernel is None
    with pytest.raises(InputError, match="plain.npz.*no kernel mixing"):
        ev.use_stored_components(tmp_path / "plain.npz")
    save_bases(tmp_path / "bases.npz", tr.style_bases(), tr.style_mixings())
    ev = Trainer(ids, cfg.for_evaluation())
    ev.model.load_state_dict(tr.model.state_dict())
    ev.use_stored_components(tmp_path / "bases.npz")
    with torch.no_grad():
        A0, A1 = tr.constraints(0, b)[1], ev.constraints(0, b)[1]
        assert torch.allclose(A0, A1, atol=1e-4)
        with in_style(ev, 0, "b"):
            assert torch.allclose(ev.ids[0].kernel(b), ev.ids[1].kernel(b), atol=1e-6)
        assert ev.ids[0].kernel is not None and torch.allclose(ev.ids[0].kernel(b), p.kernel(b), atol=1e-5)
    with pytest.raises(ValueError, match="needs expression_basis"):
        _config(kernel_mixing=True)

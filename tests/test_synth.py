"""The synthetic-identity generator: template lips, identity maps, ground-truth physics, styles, files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from physface.cli import main
from physface.io import load_npz
from physface.synth import SynthConfig, generate_identity, identity_physics, psi, psi_inverse, sample_style
from physface.synth import physics as ph
from physface.synth.identity import min_jacobian_det, sample_identity
from physface.synth.template import MOUTH_Y

torch.set_num_threads(min(2, torch.get_num_threads()))

ROOT = Path(__file__).resolve().parents[1]
TINY = {"n_train_frames": 4, "n_test_frames": 3, "sequence_frames": 2, "sim_spacing_mm": 12.0,
        "face_vertices": 1200, "bone_vertices": 400, "identities": {"train": ["id0", "id1"], "heldout": ["id2"]},
        "transfer_pairs": [["id0", "id1"]], "retarget_pairs": [["id0", "id2"]], "fps": 10.0,
        "pair_frames": 2}  # fmt: skip


@pytest.fixture(scope="module")
def cfg():
    return SynthConfig.from_dict(TINY)


@pytest.fixture(scope="module")
def phys(cfg):
    return {n: identity_physics(cfg, n) for n in ("id0", "id1")}


def _lip_gap(V, tpl):
    from scipy.spatial import cKDTree

    d, _ = cKDTree(V[tpl.upper_lip]).query(V[tpl.lower_lip])
    return d


def test_template_lips_are_separate_and_closer_than_a_cell(cfg, phys):
    tpl = cfg.build_template()
    assert tpl.upper_lip.any() and tpl.lower_lip.any()
    assert not (tpl.upper_lip & tpl.lower_lip).any()
    assert np.array_equal(tpl.lip_mask, tpl.upper_lip | tpl.lower_lip)
    gap = _lip_gap(tpl.face_vertices, tpl)
    assert 0 < gap.min() < min(2.0, cfg.sim_spacing_mm)  # vertex to vertex: the slit plus a mesh edge
    import trimesh

    for name, (V, F) in tpl.meshes().items():
        assert trimesh.Trimesh(V, F, process=False).is_watertight, name
    # the voxelized lattice keeps the lips apart: opening the jaw pulls the lower lip away, the upper stays
    p = phys["id0"]
    jaw = ph.jaw_transforms(p.frame, np.array([0.2]), np.array([0.0]))
    face, _ = p.solve(np.zeros((1, ph.M_MUSCLES)), jaw)
    rest = p.meshes["face"][0]
    move = np.linalg.norm(face[0] - rest, axis=1)
    assert move[tpl.lower_lip].mean() > 4.0
    assert move[tpl.upper_lip].mean() < 0.8 * move[tpl.lower_lip].mean()
    centre = np.abs(tpl.face_vertices[:, 0]) < 10.0  # the mouth opens in the middle

    def opening(V):  # lowest point of the upper lip above the highest of the lower lip [mm]
        return V[tpl.upper_lip & centre, 1].min() - V[tpl.lower_lip & centre, 1].max()

    opened = psi_inverse(sample_identity(cfg.seed, "id0"), face[0])  # back in the canonical space
    assert 0 < opening(tpl.face_vertices) < 1.5 and opening(opened) > opening(tpl.face_vertices) + 1.0


def test_identities_correspond_and_are_smooth_non_folding_maps(cfg, phys):
    tpl = cfg.build_template()
    X = tpl.face_vertices
    for name in ("id0", "id1"):
        V, F = phys[name].meshes["face"]
        assert np.array_equal(F, tpl.face_faces)
        assert np.linalg.norm(V - X, axis=1).mean() > 1.0  # really a different face
        prm = sample_identity(cfg.seed, name)
        assert np.abs(psi_inverse(prm, psi(prm, X)) - X).max() < 1e-6
        Q = np.random.default_rng(0).uniform(X.min(0), X.max(0), (5000, 3))
        assert min_jacobian_det(prm, np.concatenate([X, Q])) > 0.3
    assert np.abs(phys["id0"].meshes["face"][0] - phys["id1"].meshes["face"][0]).max() > 1.0


def test_actuation_volume_preserving_and_identity_at_rest(cfg, phys):
    G = phys["id0"].G
    st = sample_style(cfg, "id0")
    a0, ang0, pro0 = st(np.zeros((1, cfg.n_expressions)))
    assert not a0.any() and not ang0.any() and not pro0.any()
    assert torch.equal(ph.actuation(a0, G), torch.eye(3, dtype=torch.float64).expand(1, G.shape[1], 3, 3))
    a, _, _ = st(np.random.default_rng(1).uniform(0, 1, (3, cfg.n_expressions)))
    A = ph.actuation(a, G)
    assert (torch.linalg.det(A) - 1).abs().max() < 1e-9
    assert torch.allclose(A, A.transpose(-1, -2), atol=1e-12)
    assert (A - torch.eye(3, dtype=torch.float64)).abs().max() > 0.1  # and it does something


def test_symmetric_exponential_matches_the_general_one_at_every_scale():
    """sym_expm (Taylor series with scaling and squaring on 6 components) against torch's general expm, from
    tiny to large exponents (several squarings), and exactly I at 0."""
    gen = torch.Generator().manual_seed(3)
    for scale in (1e-8, 0.05, 0.5, 3.0):
        S = scale * torch.randn(4, 500, 3, 3, generator=gen, dtype=torch.float64)
        S = S + S.transpose(-1, -2)
        A, B = ph.sym_expm(S), torch.linalg.matrix_exp(S)
        assert ((A - B).abs().amax((-1, -2)) / B.abs().amax((-1, -2))).max() < 1e-13, scale
    assert torch.equal(ph.sym_expm(torch.zeros(2, 3, 3, dtype=torch.float64)), torch.eye(3).double().expand(2, 3, 3))


def test_styles_differ_and_are_nonlinear(cfg, phys):
    """The same b = e_k gives different expressions on two identities (compared in the template)."""
    names = ph.expression_names(cfg.n_expressions)
    ks = [names.index(n) for n in ("mouthSmile_L", "mouthPucker", "browDown_L")]
    E = np.eye(cfg.n_expressions)[ks]
    disp = {}
    for name, p in phys.items():
        a, g, pr = sample_style(cfg, name)(E)
        face, _ = p.solve(a, ph.jaw_transforms(p.frame, g, pr))
        prm = sample_identity(cfg.seed, name)
        disp[name] = psi_inverse(prm, face.reshape(-1, 3)).reshape(face.shape) - cfg.build_template().face_vertices
    for i in range(len(ks)):
        d0, d1 = disp["id0"][i], disp["id1"][i]
        mag = np.linalg.norm(d0, axis=1).mean()
        assert mag > 0.05
        assert np.linalg.norm(d0 - d1, axis=1).mean() > 0.25 * mag
    # the style map is not linear in b
    st = sample_style(cfg, "id0")
    b1, b2 = np.zeros((1, cfg.n_expressions)), np.zeros((1, cfg.n_expressions))
    b1[0, ks[0]], b2[0, ks[1]] = 0.5, 0.5
    lin = st(b1)[0] + st(b2)[0]
    assert np.abs(st(b1 + b2)[0] - lin).max() > 1e-3 or np.abs(st(2 * b1)[0] - 2 * st(b1)[0]).max() > 1e-3


def test_truth_lips_pressed_together_are_solved_with_contact():
    """A jaw closed beyond rest presses the lower lip through the upper one without contact; with synth.contact
    that frame is solved with IPC (intersection-free, the lips moved apart) and the other frames of the sequence,
    warm-started as before, come out as without contact."""
    from physface.contact import surface_intersections, without_rest_intersections

    angle = np.array([0.1, -0.1, 0.1])  # open, closed beyond rest, open again
    faces, infos = {}, {}
    for key, contact in (("free", None), ("ipc", {})):
        phys = identity_physics(SynthConfig.from_dict({**TINY, "contact": contact}), "id0")
        jaw = ph.jaw_transforms(phys.frame, angle, np.zeros(3))
        faces[key], infos[key] = phys.solve(np.zeros((3, ph.M_MUSCLES)), jaw, np.zeros(3, np.int64))
    tri = without_rest_intersections(phys.meshes["face"][0], phys.meshes["face"][1])
    assert surface_intersections(faces["free"], tri)["intersecting"].tolist() == [False, True, False]
    assert surface_intersections(faces["ipc"], tri)["intersecting"].tolist() == [False, False, False]
    assert infos["ipc"]["contact"].tolist() == [False, True, False] and not infos["free"]["contact"].any()
    assert not infos["ipc"]["contact_unconverged"].any()
    moved = np.linalg.norm(faces["ipc"] - faces["free"], axis=-1)
    assert moved[1].max() > 0.5 and moved[1][~phys.lip_mask].mean() < moved[1][phys.lip_mask].mean()
    assert np.array_equal(faces["ipc"][[0, 2]], faces["free"][[0, 2]])


def test_determinism(tmp_path):
    small = {**TINY, "n_expressions": 3, "contact_sheet": False, "n_train_frames": 2, "n_test_frames": 2}
    a = generate_identity(SynthConfig.from_dict(small), "id1")
    b = generate_identity(SynthConfig.from_dict(small), "id1")
    c = generate_identity(SynthConfig.from_dict({**small, "seed": 7}), "id1")
    for part in ("capture", "truth"):
        for fname, arrays in getattr(a, part).items():
            for k, v in arrays.items():
                assert np.array_equal(v, getattr(b, part)[fname][k], equal_nan=v.dtype.kind == "f"), (fname, k)
    assert not np.allclose(a.capture["face.npz"]["vertices"], c.capture["face.npz"]["vertices"])
    assert not np.allclose(a.capture["expressions.npz"]["face"], c.capture["expressions.npz"]["face"])


def test_a_longer_capture_starts_with_the_shorter_ones_sequences():
    """More training frames add sequences after the default's (workflow/configs/long_capture.yaml): the first ones
    and the test curves are unchanged, and every sequence is a new draw."""
    from physface.synth.generate import sample_curves

    short = SynthConfig.from_dict({**TINY, "n_train_frames": 6, "sequence_frames": 3})
    long = SynthConfig.from_dict({**TINY, "n_train_frames": 12, "sequence_frames": 3})
    (b_s, seq_s), (b_l, seq_l) = sample_curves(short, "id0", "train"), sample_curves(long, "id0", "train")
    assert b_l.shape == (12, short.n_expressions) and np.array_equal(seq_l, np.arange(12) // 3)
    assert np.array_equal(b_l[:6], b_s) and np.array_equal(seq_l[:6], seq_s)
    assert not np.allclose(b_l[6:9], b_l[9:12]) and not np.allclose(b_l[6:9], b_s[3:6])
    assert np.array_equal(sample_curves(short, "id0", "test")[0], sample_curves(long, "id0", "test")[0])


def test_only_synth_and_evaluation_touch_truth():
    """No stage but the generator and the evaluation (physface/evaluate.py and the evaluate* commands) may
    reference an identity's truth/ folder."""
    pkg = ROOT / "tools" / "physface"
    pattern = re.compile(r"""['"]truth['"/]|truth/|truth_dir|out[-_]truth|/\s*['"]truth""")

    def allowed(p):
        if p.parts[0] == "synth" or p.as_posix() == "cli/synth.py":
            return True
        return p.as_posix() == "evaluate.py" or (p.parts[0] == "cli" and re.fullmatch(r"evaluate(_\w+)?\.py", p.name))

    offenders = []
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(pkg)
        if pattern.search(path.read_text()) and not allowed(rel):
            offenders.append(rel.as_posix())
    assert offenders == []
    assert pattern.search((pkg / "cli" / "synth.py").read_text())  # the scan does see a reference
    assert allowed(Path("cli/evaluate_cross.py")) and not allowed(Path("cli/infer.py"))
    assert not allowed(Path("train.py"))


@pytest.mark.parametrize(
    "patch, key",
    [({"n_expressions": 0}, "n_expressions"), ({"n_train_frames": -1}, "n_train_frames"),
     ({"seed": 1.5}, "seed"), ({"bogus": 1}, "bogus"), ({"noise_mm": -0.1}, "noise_mm"),
     ({"sim_spacing_mm": 0}, "sim_spacing_mm"), ({"identities": {"train": ["a"]}}, "identities"),
     ({"transfer_pairs": [["id0", "nobody"]]}, "transfer_pairs"), ({"template": {"source": "scan"}}, "template"),
     ({"template": {"source": "ict", "bones": "b"}}, "template.facekit"),
     ({"template": {"source": "procedural", "bogus": 1}}, "template"),
     ({"template": {"source": "ict", "facekit": "f", "bones": "b", "rest_jaw_open": 1.0}}, "rest_jaw_open"),
     ({"contact": {"dhat_mm": 0}}, "dhat_mm"), ({"contact": {"bogus": 1}}, "bogus"), ({"contact": 1}, "contact")],
)  # fmt: skip
def test_bad_config_values_are_refused(patch, key):
    with pytest.raises(ValueError, match=key):
        SynthConfig.from_dict({**TINY, **patch})
    import json

    r = CliRunner().invoke(main, ["synth", "--identity", "id0", "--config", json.dumps({**TINY, **patch}),
                                  "--out-capture", "c", "--out-truth", "t"])  # fmt: skip
    assert r.exit_code == 2 and key in r.output


def test_cli_unknown_identity(tmp_path):
    import json

    r = CliRunner().invoke(main, ["synth", "--identity", "id9", "--config", json.dumps(TINY), "--out-capture",
                                  str(tmp_path / "c"), "--out-truth", str(tmp_path / "t")])  # fmt: skip
    assert r.exit_code == 2 and "id9" in r.output
    assert not (tmp_path / "c").exists() and not (tmp_path / "t").exists()


# keys of the capture format (data_layout.md, "The capture format")
CAPTURE_KEYS = {
    "face.npz": {"vertices", "faces"}, "skull.npz": {"vertices", "faces"}, "mandible.npz": {"vertices", "faces"},
    "template.npz": {"face_vertices", "skull_vertices", "mandible_vertices", "jaw_origin", "jaw_axis"},
    "meta.npz": {"lip_mask", "jaw_origin", "jaw_axis", "jaw_frame", "expression_names", "fps"},
    "expressions.npz": {"face", "mandible"}, "train.npz": {"face", "mandible", "sequence"},
    "test.npz": {"face", "mandible", "sequence"},
}  # fmt: skip


def test_cli_writes_exactly_the_listed_files(tmp_path):
    import json

    from physface.synth import CAPTURE_FILES, TRUTH_FILES

    cap, tru = tmp_path / "results/id0/capture", tmp_path / "results/id0/truth"
    r = CliRunner().invoke(main, ["synth", "--identity", "id0", "--config", json.dumps(TINY), "--out-capture",
                                  str(cap), "--out-truth", str(tru), "--no-progress"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in cap.iterdir()) == sorted(CAPTURE_FILES)
    assert sorted(p.name for p in tru.iterdir()) == sorted(TRUTH_FILES)
    assert set(CAPTURE_FILES) == set(CAPTURE_KEYS) | {"contact_sheet.png"}
    K = TINY.get("n_expressions", 20)
    face = load_npz(cap / "face.npz")
    V = len(face["vertices"])
    for fname, keys in CAPTURE_KEYS.items():
        d = load_npz(cap / fname)
        assert set(d) == keys | {"schema_version"}, fname
        for k, v in d.items():
            if v.dtype.kind == "f":
                assert np.isfinite(v).all(), (fname, k)
    ex, tr, te, meta = (load_npz(cap / f) for f in ("expressions.npz", "train.npz", "test.npz", "meta.npz"))
    assert ex["face"].shape == (K, V, 3) and ex["mandible"].shape == (K, 4, 4)
    assert tr["face"].shape == (TINY["n_train_frames"], V, 3) and te["face"].shape == (TINY["n_test_frames"], V, 3)
    assert tr["sequence"].tolist() == [0, 0, 1, 1] and tr["sequence"].dtype == np.int64
    assert meta["lip_mask"].dtype == bool and meta["lip_mask"].shape == (V,)
    assert meta["expression_names"].shape == (K,) and meta["expression_names"][0] == "jawOpen"
    R = tr["mandible"][:, :3, :3]
    assert np.allclose(np.linalg.det(R), 1.0) and np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    jaw_open = ex["mandible"][0]  # jawOpen rotates about the hinge: the jaw origin stays put
    o = meta["jaw_origin"]
    assert np.allclose(jaw_open[:3, :3] @ o + jaw_open[:3, 3], o + meta["jaw_frame"][:3, 2] * (
        load_npz(tru / "expressions.npz")["jaw_protrusion"][0]), atol=1e-9)  # fmt: skip
    tt = load_npz(tru / "test.npz")
    assert tt["blendweights"].shape == (TINY["n_test_frames"], K)
    assert tt["contact"].dtype == bool and tt["contact"].shape == (TINY["n_test_frames"],)
    # the capture is the truth plus noise (and lip pushes on the recorded frames only)
    clean = tt["face_clean"]
    diff = te["face"] - clean
    ok = ~tt["interpenetrated"]
    assert 0.0 < np.abs(diff[ok]).std() < 0.2
    # the pair truth covers the first pair_frames test frames (transfer: this identity's own test curves)
    tf, rt = load_npz(tru / "transfer.npz"), load_npz(tru / "retarget.npz")
    assert tf["face"].shape == (1, TINY["pair_frames"], V, 3)
    assert np.array_equal(tf["blendweights"][0], tt["blendweights"][: TINY["pair_frames"]])
    assert rt["sources"].tolist() == ["id2"] and rt["face"].shape == (1, TINY["pair_frames"], V, 3)
    from PIL import Image

    assert Image.open(cap / "contact_sheet.png").size[0] > 200
    # the neutral meshes voxelize (the contract with physface voxelize)
    assert "vertices" in load_npz(cap / "skull.npz")
    assert abs(float(np.median(face["vertices"][meta["lip_mask"], 1])) - MOUTH_Y) < 8.0


def test_the_default_truth_lattice_is_one_anchored_piece():
    """The default id5's truth lattice (h = 6.5 mm): the lip surface cut a virtual copy off from every neighbour
    and bone there (the constructed case is in test_voxelize); whatever the count, the lattice must come out one
    piece, every piece anchored, and the simulator builds."""
    from physface.sim import ShapeTargetingSim, SimConfig
    from physface.simulate import BoneAttachment
    from physface.synth.generate import SynthConfig, identity_physics

    phys = identity_physics(SynthConfig(), "id5")
    assert phys.hexmesh.components()[0] == 1 and phys.report.n_unanchored_pieces == 0
    bones = BoneAttachment.from_embedding(phys.hexmesh, phys.embedding)
    ShapeTargetingSim(phys.hexmesh, SimConfig(), attachment=bones.W)  # raises on an unanchored piece


def test_the_two_parts_are_the_whole_identity():
    """part="train" and part="test" make the files of "all" between them, each exactly its own, with the same
    arrays: the test split's capture noise and pushed lips continue the one noise stream after the train split's
    draws (a wrong replay would shift the test noise by about noise_mm)."""
    from physface.synth import PARTS, part_files
    from physface.synth.generate import CAPTURE_FILES, TRUTH_FILES

    small = {**TINY, "n_expressions": 3, "contact_sheet": False, "interpenetration_fraction": 0.5}
    cfg = SynthConfig.from_dict(small)
    assert cfg.noise_mm > 0 and cfg.interpenetration_depth_mm > 0
    whole = generate_identity(cfg, "id0")
    parts = {p: generate_identity(cfg, "id0", part=p) for p in ("train", "test")}
    for kind, every in (("capture", CAPTURE_FILES), ("truth", TRUTH_FILES)):
        train, test = (set(part_files(p)[kind]) for p in ("train", "test"))
        assert not train & test and train | test == set(every) and set(part_files("all")[kind]) == set(every)
        assert set(getattr(whole, kind)) == set(every) - {"contact_sheet.png"}
        for p, own in (("train", train), ("test", test)):
            assert set(getattr(parts[p], kind)) == own - {"contact_sheet.png"}, (p, kind)
            for fname, arrays in getattr(parts[p], kind).items():
                ref = getattr(whole, kind)[fname]
                assert set(arrays) == set(ref), fname
                for k, v in arrays.items():
                    if v.dtype.kind == "f":  # the contact solve repeats to about 1e-12 mm, not bit for bit
                        assert np.allclose(v, ref[k], rtol=0, atol=1e-9, equal_nan=True), (p, fname, k)
                    else:
                        assert np.array_equal(v, ref[k]), (p, fname, k)
    pen = whole.truth["test.npz"]["interpenetrated"]
    assert pen.sum() == round(0.5 * len(pen)) and whole.truth["train.npz"]["interpenetrated"].any()
    assert "contact_sheet.png" in part_files("train")["capture"] and PARTS == ("all", "train", "test")
    from physface.cli.synth import command

    assert tuple(next(p for p in command.params if p.name == "part").type.choices) == PARTS
    with pytest.raises(ValueError, match="unknown part"):
        generate_identity(cfg, "id0", part="pairs")


def test_cli_part_test_writes_the_test_files_alone(tmp_path):
    import json

    cap, tru = tmp_path / "capture", tmp_path / "truth"
    r = CliRunner().invoke(main, ["synth", "--identity", "id0", "--config", json.dumps({**TINY, "n_expressions": 3}),
                                  "--part", "test", "--out-capture", str(cap), "--out-truth", str(tru),
                                  "--no-progress"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in cap.iterdir()) == ["test.npz"]
    assert sorted(p.name for p in tru.iterdir()) == ["retarget.npz", "test.npz", "transfer.npz"]
    assert load_npz(cap / "test.npz")["face"].shape[0] == TINY["n_test_frames"]
    assert load_npz(tru / "transfer.npz")["sources"].tolist() == ["id1"]

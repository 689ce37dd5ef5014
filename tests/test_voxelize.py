"""Voxelization: box cell counts, exact embedding, virtual copies across thin gaps, bones, the ICT head."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import box_surface, concat_surfaces, make_two_blocks
from physface.cli import main
from physface.io import InputError, save_surface
from physface.voxelize import VoxelizeConfig, voxelize, write_vtu

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def embedded(hexmesh, surf):
    """Positions sum_k w_k nodes[hexes[hex, k]] of an embedded surface, (V,3)."""
    return np.einsum("vk,vkc->vc", surf.weights, hexmesh.nodes[hexmesh.hexes[surf.hex]])


def check_embedding(hexmesh, surf, V, tol=1e-6):
    assert np.allclose(surf.weights.sum(axis=1), 1.0, atol=1e-12)
    assert surf.weights.min() >= 0.0 and surf.weights.max() <= 1.0
    err = np.linalg.norm(embedded(hexmesh, surf) - V, axis=1)
    assert err.max() < tol, f"max reproduction error {err.max():.3g} mm"


@pytest.mark.parametrize(
    "extents, expected",
    [
        ((10.0, 6.0, 4.0), 5 * 3 * 2),  # faces on lattice planes: exactly the box's cells
        ((9.0, 5.0, 3.0), 5 * 3 * 2),  # partial cells (1 mm of 2) at the far side are kept too
    ],
)
def test_box_cell_count_and_exact_embedding(extents, expected):
    V, F = box_surface(extents)
    t = time.perf_counter()
    hexmesh, emb, report = voxelize((V, F), None, None, VoxelizeConfig(spacing_mm=2.0))
    print(f"box {extents}: {report.n_cells} cells in {time.perf_counter() - t:.3f} s")
    assert report.n_cells == expected == hexmesh.n_hexes
    assert report.n_virtual_copies == 0 and report.n_components == 1
    nx, ny, nz = (int(np.ceil(e / 2.0)) for e in extents)
    assert hexmesh.n_nodes == (nx + 1) * (ny + 1) * (nz + 1)
    # the cells are the box's: ijk 1..n along each axis (one padding cell below)
    assert np.array_equal(np.unique(hexmesh.ijk[:, 0]), np.arange(1, nx + 1))
    check_embedding(hexmesh, emb["face"], V)
    assert emb["face"].attached.all() and (emb["face"].clamp_mm == 0).all()
    # every hex has the cell's geometry: corner 6 - corner 0 = (h, h, h)
    X = hexmesh.nodes[hexmesh.hexes]
    assert np.allclose(X[:, 6] - X[:, 0], 2.0)
    assert np.allclose(X[:, 0], hexmesh.origin + 2.0 * hexmesh.ijk)


def test_box_finer_sampling_same_cells():
    V, F = box_surface((7.0, 5.0, 3.0))
    counts = [voxelize((V, F), None, None, VoxelizeConfig(spacing_mm=2.0, subsamples=s))[2].n_cells for s in (2, 6)]
    assert counts == [4 * 3 * 2, 4 * 3 * 2]


@pytest.mark.parametrize("gap", [0.2, 0.0])
def test_thin_gap_splits_cells(gap):
    hexmesh, emb = make_two_blocks(gap)
    n, labels = hexmesh.components()
    assert n == 2
    n_cells = len(np.unique(hexmesh.ijk, axis=0))
    # x cells [4, 6] straddle the gap at x = 5: 2 x 2 of them, each duplicated
    assert hexmesh.n_hexes - n_cells == 4
    face = emb["face"]
    assert len(set(labels[face.hex[:8]])) == 1 and len(set(labels[face.hex[8:]])) == 1
    assert labels[face.hex[0]] != labels[face.hex[8]]
    V = np.concatenate([box_surface((5.0, 4.0, 4.0))[0], box_surface((5.0, 4.0, 4.0), (5.0 + gap, 0, 0))[0]])
    check_embedding(hexmesh, face, V)
    # the two copies of a duplicated cell have the same geometry but no node in common
    _, inv, cnt = np.unique(hexmesh.ijk, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    duplicated = np.flatnonzero(cnt == 2)
    assert len(duplicated) == 4 and cnt.max() == 2
    for c in duplicated:
        a, b = np.flatnonzero(inv == c)
        assert np.allclose(hexmesh.nodes[hexmesh.hexes[a]], hexmesh.nodes[hexmesh.hexes[b]])
        assert not set(hexmesh.hexes[a]) & set(hexmesh.hexes[b])


def test_gap_wider_than_a_cell_needs_no_copies():
    a = box_surface((4.0, 4.0, 4.0))
    b = box_surface((4.0, 4.0, 4.0), corner=(8.0, 0.0, 0.0))
    hexmesh, _, report = voxelize(concat_surfaces(a, b), None, None, VoxelizeConfig(spacing_mm=2.0))
    assert report.n_virtual_copies == 0 and report.n_components == 2 and report.n_cells == 16


def test_bone_inside_box():
    face = box_surface((12.0, 12.0, 12.0))
    bone = box_surface((4.0, 4.0, 4.0), corner=(4.0, 4.0, 4.0))
    hexmesh, emb, report = voxelize(face, bone, None, VoxelizeConfig(spacing_mm=2.0))
    # 6^3 cells minus the 2^3 cells filled by the bone
    assert report.n_cells == 6**3 - 2**3 == hexmesh.n_hexes
    centres = hexmesh.origin + 2.0 * (hexmesh.ijk + 0.5)
    assert not ((centres > 4.0) & (centres < 8.0)).all(axis=1).any()
    sk = emb["skull"]
    assert sk.attached.all() and report.surfaces["skull"]["n_clamped"] == 0
    check_embedding(hexmesh, sk, bone[0])
    check_embedding(hexmesh, emb["face"], face[0])
    assert report.n_components == 1


def test_bone_crossing_the_surface_is_clamped():
    face = box_surface((12.0, 12.0, 12.0))
    bone = box_surface((4.0, 4.0, 16.0), corner=(4.0, 4.0, 2.0))  # pokes 6 mm out of the top
    hexmesh, emb, report = voxelize(face, None, bone, VoxelizeConfig(spacing_mm=2.0))
    md = emb["mandible"]
    outside = bone[0][:, 2] > 12.0
    assert (~md.attached == outside).all()
    assert report.surfaces["mandible"]["n_clamped"] == 4
    assert np.isclose(report.surfaces["mandible"]["max_clamp_mm"], 6.0)
    check_embedding(hexmesh, md, np.minimum(bone[0], [99, 99, 12.0]))


def test_open_surface_uses_winding_numbers():
    V, F = box_surface((10.0, 6.0, 4.0))
    top = np.isclose(V[F][:, :, 2], 4.0).all(axis=1)
    hexmesh, emb, report = voxelize((V, F[~top]), None, None, VoxelizeConfig(spacing_mm=2.0))
    cells = {tuple(c) for c in hexmesh.ijk.tolist()}
    box = {(i, j, k) for i in range(1, 6) for j in range(1, 4) for k in range(1, 3)}
    # the hole's winding number is 1/2: cells just above it may count, nothing further out
    assert box <= cells and all(k <= 3 for _, _, k in cells), sorted(cells - box)
    assert report.n_components == 1 and report.n_cells <= 30 + 15
    check_embedding(hexmesh, emb["face"], V)


def test_shell_depth_limits_tissue():
    V, F = box_surface((20.0, 20.0, 20.0))
    full = voxelize((V, F), None, None, VoxelizeConfig(spacing_mm=2.0))[2].n_cells
    shell = voxelize((V, F), None, None, VoxelizeConfig(spacing_mm=2.0, shell_depth_mm=3.0))[2].n_cells
    assert full == 1000
    # cells whose centre lies within 3 + sqrt(3) mm of a face: the outer 2 layers (centres 1 and 3 mm deep)
    assert shell == 1000 - 6**3


def test_library_errors():
    V, F = box_surface((10.0, 10.0, 10.0))
    with pytest.raises(InputError, match="face.obj.*budget"):
        voxelize((V, F), None, None, VoxelizeConfig(spacing_mm=0.5, max_cells=1000), paths={"face": "face.obj"})
    far = box_surface((4.0, 4.0, 4.0), corner=(50.0, 0.0, 0.0))
    with pytest.raises(InputError, match="jaw.obj.*inside the face"):
        voxelize((V, F), None, far, VoxelizeConfig(spacing_mm=2.0), paths={"mandible": "jaw.obj"})
    with pytest.raises(ValueError, match="spacing_mm"):
        VoxelizeConfig(spacing_mm=0.0)
    with pytest.raises(ValueError, match="unknown"):
        VoxelizeConfig.from_dict({"spacing_mm": 1.0, "spacing": 2.0})
    flat = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="no soft tissue"):
        voxelize(flat, None, None, VoxelizeConfig(spacing_mm=1.0), paths={"face": "flat.obj"})


def test_vtu_opens_in_pyvista(tmp_path):
    import pyvista as pv

    hexmesh, _ = make_two_blocks(0.2)
    path = tmp_path / "lattice.vtu"
    write_vtu(path, hexmesh, cell_data={"label": hexmesh.components()[1]})
    grid = pv.read(path)
    assert grid.n_cells == hexmesh.n_hexes and grid.n_points == hexmesh.n_nodes
    assert set(np.asarray(grid.celltypes)) == {pv.CellType.HEXAHEDRON}
    assert np.array_equal(np.asarray(grid.cell_data["ijk"]), hexmesh.ijk)
    assert np.asarray(grid.cell_data["copy"]).max() == 1
    assert np.allclose(grid.points, hexmesh.nodes)
    assert [p.name for p in tmp_path.iterdir()] == ["lattice.vtu"]


# ------------------------------------------------------------------------------------------------- CLI


def _write_obj(path, V, F):
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    return str(path)


def _run(tmp_path, *args):
    out = [
        "--out-hexmesh",
        str(tmp_path / "out" / "hexmesh.npz"),
        "--out-embedding",
        str(tmp_path / "out" / "embedding.npz"),
        "--out-vtu",
        str(tmp_path / "out" / "lattice.vtu"),
        "--out-report",
        str(tmp_path / "out" / "report.json"),
    ]
    return CliRunner().invoke(main, ["voxelize", *args, *out, "--no-progress"])


def test_cli_writes_all_outputs(tmp_path):
    from physface.embedding import Embedding
    from physface.lattice import HexMesh

    V, F = box_surface((1.0, 0.6, 0.4))  # in cm
    face = _write_obj(tmp_path / "face.obj", V, F)
    res = _run(tmp_path, "--face", face, "--units-scale", "10", "--config", '{"spacing_mm": 2.0, "subsamples": 3}')
    assert res.exit_code == 0, res.output
    hexmesh = HexMesh.from_npz(tmp_path / "out" / "hexmesh.npz")
    emb = Embedding.from_npz(tmp_path / "out" / "embedding.npz", n_hexes=hexmesh.n_hexes)
    assert hexmesh.n_hexes == 30
    assert np.array_equal(emb.faces["face"], F)
    check_embedding(hexmesh, emb["face"], V * 10)
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert rep["n_cells"] == 30 and rep["config"]["subsamples"] == 3
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "embedding.npz",
        "hexmesh.npz",
        "lattice.vtu",
        "report.json",
    ]


def _cli_error_cases(tmp_path):
    V, F = box_surface((10.0, 10.0, 10.0))
    face = _write_obj(tmp_path / "face.obj", V, F)
    Vn = V.copy()
    Vn[3, 1] = np.nan
    nan = str(tmp_path / "nan_face.npz")  # libigl's OBJ reader refuses "nan" before our check sees it
    save_surface(nan, Vn, F)
    far = _write_obj(tmp_path / "far_jaw.obj", *box_surface((4.0, 4.0, 4.0), corner=(50.0, 0.0, 0.0)))
    return {
        "missing": (["--face", str(tmp_path / "nope.obj"), "--spacing-mm", "2"], "nope.obj"),
        "nan": (["--face", nan, "--spacing-mm", "2"], "nan_face.npz: 1 vertices have NaN"),
        "spacing0": (["--face", face, "--spacing-mm", "0"], "face.obj"),
        "budget": (["--face", face, "--spacing-mm", "0.5", "--max-cells", "1000"], "face.obj"),
        "bone": (["--face", face, "--mandible", far, "--spacing-mm", "2"], "far_jaw.obj"),
        "config": (["--face", face, "--config", '{"spacing_mm": 2, "bogus": 1}'], "bogus"),
    }


@pytest.mark.parametrize("case", ["missing", "nan", "spacing0", "budget", "bone", "config"])
def test_cli_errors_name_the_file_and_write_nothing(tmp_path, case):
    args, name = _cli_error_cases(tmp_path)[case]
    res = _run(tmp_path, *args)
    assert res.exit_code != 0
    assert name in res.output, res.output
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


# ------------------------------------------------------------------------------------------- real data


def _ict_inputs():
    from physface.io import load_surface

    ict = DATA / "ict_facekit" / "FaceXModel" / "generic_neutral_mesh.obj"
    bones = DATA / "artisynth_jaw_bones"
    if not ict.is_file() or not (bones / "coarse_alignment_to_ict.json").is_file():
        pytest.skip(f"real data not present under {DATA} (ICT-FaceKit and ArtiSynth jaw bones)")
    V, F = load_surface(ict, scale=10.0)  # cm -> mm
    n_face = 14062  # face, head/neck, mouth socket, eye sockets: vertices [0, 14062) (UPSTREAM_README.md)
    face = (V[:n_face], F[(F < n_face).all(axis=1)])
    al = json.loads((bones / "coarse_alignment_to_ict.json").read_text())
    R, t, s = np.asarray(al["R"]), np.asarray(al["t_cm"]), float(al["scale_cm_per_mm"])

    def place(name):
        Vb, Fb = load_surface(bones / name)
        return 10.0 * (s * Vb @ R.T + t), Fb  # p_ict_cm = s R p_mm + t, then cm -> mm

    return face, place("maxilla.obj"), place("jaw.obj")


def test_ict_head_with_artisynth_bones():
    face, skull, mandible = _ict_inputs()
    t = time.perf_counter()
    hexmesh, emb, report = voxelize(
        face, skull, mandible, VoxelizeConfig(spacing_mm=4.0, subsamples=4, shell_depth_mm=15.0)
    )
    seconds = time.perf_counter() - t
    f = emb["face"]
    err = np.linalg.norm(embedded(hexmesh, f) - face[0], axis=1)
    n_clamped = int((~f.attached).sum())
    msg = (
        f"ICT at h = 4 mm: {report.n_cells} cells, {report.n_hexes} hexes ({report.n_virtual_copies} virtual "
        f"copies), {report.n_nodes} nodes, {report.n_components} components, face clamped {n_clamped}, "
        f"skull attached {report.surfaces['skull']['n_attached']}/{len(skull[0])}, mandible attached "
        f"{report.surfaces['mandible']['n_attached']}/{len(mandible[0])}, {seconds:.1f} s"
    )
    print(msg)
    # a 15 mm shell under ~0.2 m^2 of skin, mouth and eye sockets: ~3 litres, ~50k cells of 64 mm^3
    assert 20_000 < report.n_cells < 120_000, msg
    assert report.n_virtual_copies > 0, msg
    assert err[f.attached].max() < 1e-6, msg
    # the skin vertices in the single-hex slivers that a bone vertex alone held (they turned freely about it) are
    # clamped onto the kept lattice: 22 of 14062
    assert n_clamped <= 0.002 * len(f.hex), msg
    # one piece: the slivers at the bones and the open neck are held or dropped
    assert report.n_components == 1 and report.n_unanchored_pieces > 0, msg
    # bones cross the mouth cavity: a part of them lies outside the tissue, the rest is attached
    for name in ("skull", "mandible"):
        r = report.surfaces[name]
        assert 0.2 * r["n_vertices"] < r["n_attached"] < r["n_vertices"], msg


def test_tissue_that_no_bone_holds_is_dropped_or_refused_by_the_simulator(caplog):
    """Two separate blocks of tissue, a bone inside one only. By default voxelize drops the piece no bone holds
    (a warning counts it; its surface is clamped onto the kept lattice) and the simulator factors what is left;
    with unanchored=keep it reports the piece (a real head's neck may be meant for fixed nodes), and a simulator
    held by the bones alone refuses it with one sentence instead of failing in the factorization."""
    from physface.sim import ShapeTargetingSim, SingularLattice
    from physface.simulate import BoneAttachment

    a = box_surface((6.0, 6.0, 6.0))
    b = box_surface((6.0, 6.0, 6.0), corner=(20.0, 0.0, 0.0))
    bone = box_surface((2.0, 2.0, 2.0), corner=(2.0, 2.0, 2.0))
    with caplog.at_level("WARNING"):
        mesh, emb, report = voxelize(concat_surfaces(a, b), bone, None, VoxelizeConfig(spacing_mm=2.0),
                                     paths={"face": "two.obj"})  # fmt: skip
    assert (report.n_hexes, report.n_components, report.n_unanchored_pieces, report.n_unanchored_hexes) == \
        (26, 1, 1, 27)  # fmt: skip  (the bone fills the middle cell of the kept block)
    assert "two.obj: dropped 1 of 2 pieces of tissue (27 hexes; largest 27) that no bone (skull) holds" in caplog.text
    f = emb["face"]
    Vb = concat_surfaces(a, b)[0]
    assert f.attached[: len(a[0])].all() and not f.attached[len(a[0]) :].any()  # the dropped block's vertices
    assert f.hex.max() < mesh.n_hexes and mesh.hexes.max() < mesh.n_nodes
    assert emb["skull"].attached.all() and emb["skull"].hex.max() < mesh.n_hexes
    err = np.linalg.norm(embedded(mesh, f) - Vb, axis=1)
    assert err[f.attached].max() < 1e-6 and err[~f.attached].min() > 10.0  # kept exact, dropped clamped (14 mm off)
    ShapeTargetingSim(mesh, attachment=BoneAttachment.from_embedding(mesh, emb).W)  # factors: not singular
    caplog.clear()
    with caplog.at_level("WARNING"):
        mesh, emb, report = voxelize(concat_surfaces(a, b), bone, None,
                                     VoxelizeConfig(spacing_mm=2.0, unanchored="keep"),
                                     paths={"face": "two.obj"})  # fmt: skip
    assert (report.n_components, report.n_unanchored_pieces, report.n_unanchored_hexes) == (2, 1, 27)
    assert "two.obj: 1 of 2 pieces of tissue (27 hexes; largest 27) are held by no bone (skull)" in caplog.text
    with pytest.raises(SingularLattice, match="1 of 2 lattice pieces have neither fixed nodes nor bone"):
        ShapeTargetingSim(mesh, attachment=BoneAttachment.from_embedding(mesh, emb).W)
    _, _, report = voxelize(a, bone, None, VoxelizeConfig(spacing_mm=2.0))
    assert (report.n_components, report.n_unanchored_pieces) == (1, 0)


@pytest.mark.parametrize("held", [False, True])
def test_a_piece_the_bones_hold_at_one_point_turns_freely_and_is_dropped(held, caplog):
    """Two blocks of tissue, the skull inside one. The mandible is a long tetrahedron whose base lies in that block
    and whose apex lies in the other block: the only bone point there. The bones hold their embedded vertices by
    springs and the shape-targeting energy is blind to rotations, so that block turns freely about the apex: the
    exact Hessian has three zero eigenvalues, which stall the adjoint's conjugate gradients. voxelize drops the
    block (a warning counts it); with a 3 mm mandible box inside it instead, it is held and kept."""
    from physface.sim import ShapeTargetingSim
    from physface.simulate import BoneAttachment

    a = box_surface((6.0, 6.0, 6.0))
    b = box_surface((6.0, 6.0, 6.0), corner=(20.0, 0.0, 0.0))
    skull = box_surface((2.0, 2.0, 2.0), corner=(2.0, 2.0, 2.0))
    if held:
        mandible = box_surface((3.0, 3.0, 3.0), corner=(21.5, 1.5, 1.5))
    else:
        tet = np.array([[1.0, 1.0, 4.5], [5.0, 1.0, 4.5], [3.0, 5.0, 4.5], [23.1, 3.1, 3.1]])
        mandible = (tet, np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]]))

    def smallest_eigenvalues(mesh, emb):
        bones = BoneAttachment.from_embedding(mesh, emb)
        sim = ShapeTargetingSim(mesh, attachment=bones.W)
        A = torch.eye(3, dtype=torch.float64).expand(1, mesh.n_hexes, 8, 3, 3)
        _, _, eq = sim.forward(A, torch.as_tensor(bones.rest)[None], x0=sim.rest[None])
        return np.linalg.eigvalsh(sim.assemble_hessian(eq, 0).toarray())[:4]

    with caplog.at_level("WARNING"):
        mesh, emb, report = voxelize(concat_surfaces(a, b), skull, mandible, VoxelizeConfig(spacing_mm=2.0),
                                     paths={"face": "two.obj"})  # fmt: skip
    if held:
        assert (report.n_components, report.n_unanchored_pieces) == (2, 0), report
        assert smallest_eigenvalues(mesh, emb)[0] > 1e-2
        return
    assert (report.n_components, report.n_unanchored_pieces, report.n_unanchored_hexes) == (1, 1, 27), report
    assert "two.obj: dropped 1 of 2 pieces of tissue (27 hexes; largest 27) that no bone (skull, mandible) holds" \
        in caplog.text  # fmt: skip
    assert smallest_eigenvalues(mesh, emb)[0] > 1e-2
    mesh, emb, report = voxelize(concat_surfaces(a, b), skull, mandible,
                                 VoxelizeConfig(spacing_mm=2.0, unanchored="keep"))  # fmt: skip
    assert (report.n_components, report.n_unanchored_pieces) == (2, 1)
    lo = smallest_eigenvalues(mesh, emb)
    assert np.abs(lo[:3]).max() < 1e-9 and lo[3] > 1e-2, lo  # the block's three free rotations about the apex


def test_face_connected_pieces():
    """Hexes sharing a face are one piece; sharing only an edge or a node, they are one piece through nodes and two
    through faces."""
    from physface.lattice import HexMesh

    cube = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)], np.float64)
    for shift, faces in (((1, 0, 0), 1), ((1, 1, 0), 2), ((1, 1, 1), 2)):
        nodes, index = np.concatenate([cube, cube + shift]), {}
        keys = [tuple(p) for p in nodes]
        ids = np.array([index.setdefault(k, len(index)) for k in keys])
        uniq = np.array(list(index))
        mesh = HexMesh(nodes=uniq, hexes=ids.reshape(2, 8), spacing=1.0, origin=np.zeros(3),
                       ijk=np.array([[0, 0, 0], shift]))  # fmt: skip
        assert mesh.components()[0] == 1
        assert mesh.components(through="face")[0] == faces
    with pytest.raises(ValueError, match="through must be node or face"):
        mesh.components(through="edge")


def test_a_virtual_copy_cut_off_in_its_cell_is_merged_into_the_anchored_copy():
    """A 0.6 mm speck of tissue 0.4 mm outside a boxed face, inside one of the face's boundary cells: that cell
    holds two pieces, the speck linked to no neighbour and no bone. It is merged into the cell's anchored copy
    (one piece, nothing left unanchored) instead of floating free."""
    face = box_surface((13.0, 8.0, 8.0))  # ends half way through the cells x in [12, 14]
    speck = box_surface((0.6, 0.6, 0.6), corner=(13.4, 2.6, 2.6))  # in the cell [12, 14] x [2, 4] x [2, 4]
    bone = box_surface((4.0, 4.0, 4.0), corner=(4.0, 2.0, 2.0))
    hexmesh, emb, report = voxelize(concat_surfaces(face, speck), bone, None,
                                    VoxelizeConfig(spacing_mm=2.0, subsamples=8))  # fmt: skip
    assert report.n_merged_pieces == 1, report
    assert report.n_components == 1 and report.n_unanchored_pieces == 0
    check_embedding(hexmesh, emb["face"], concat_surfaces(face, speck)[0])

"""ICT-FaceKit identities as captures: the head region of an identity of the FaceKit's morphable model, its 53
expressions, the mandible tracked from the lower teeth, the shared CT-derived bones (ArtiSynth's skull cap,
maxilla and mandible) fitted into the generic head and warped onto the identity, the lip mask from the mouth's
boundary loop, and performances from Live Link Face recordings driving the FaceKit's linear rig.

The FaceKit's files are in cm, +y up, +z forward; everything here is in mm in that frame. The FaceKit has no
performance captures and no per-identity style: its expression deltas are the same for every identity, so
performances are its linear rig driven by the recordings (a capture with a linear rig for its truth).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import capture_import as ci
from .io import InputError, load_surface

log = logging.getLogger("physface.ict")

CM = 10.0
"""mm per cm (the FaceKit's unit)."""
TISSUE = (0, 14062)
"""Vertices of the tissue surface: face, head and neck, mouth socket, eye sockets (UPSTREAM_README.md)."""
FACE_AREA = (0, 9409)
"""The face area proper (its boundary loops are the eyes', the mouth's and the outer one)."""
OUTER = (0, 11248)
"""Face, head and neck: the outer skin (the volume the bones must stay inside)."""
LOWER_TEETH = (19247, 21451)
"""The lower teeth: they move with the mandible alone."""
CONDYLES_MM = np.array([[48.2, 30.3, 48.2], [-48.2, 30.3, 48.2]])
"""Condyle centres of ArtiSynth's jaw.obj in its own frame [mm] (its README)."""


@dataclass(frozen=True)
class ICTConfig:
    """Settings of ``physface import-ict`` (config key ``import_ict``)."""

    fps: float = 10.0
    """Frame rate of the performance frames (the 60 fps recordings are subsampled)."""
    max_frames_per_recording: int = 200
    """At most this many frames of each recording (evenly strided after the subsampling)."""
    test_recordings: int = 1
    """The last this many recordings are the test split."""
    lip_band_mm: float = 6.0
    """Lip mask: face vertices within this distance (along the surface) of the mouth's boundary loop."""
    bone_margin_mm: float = 2.0
    """Least tissue depth of a bone vertex under the outer skin after the fit."""
    skull_parts: tuple = ("maxilla.obj", "cranium.obj")
    """ArtiSynth meshes merged into the skull (the upper bone)."""
    mandible_part: str = "jaw.obj"
    """ArtiSynth mesh of the mandible."""
    expressions: tuple | None = None
    """The capture's static expressions (its blendshape basis), in this order: FaceKit names, or ``name=a+b``
    for the sum of FaceKit expressions a and b (e.g. ``mouthPress=mouthPress_L+mouthPress_R``, to match another
    data set's unsided names); None: all 53. The performances are driven by all 53 either way, so a smaller basis
    leaves a linear-rig residual, as a real capture does."""

    @classmethod
    def from_dict(cls, d: dict | None) -> ICTConfig:
        from .config import build_config

        cfg = build_config(cls, d, "import_ict")
        if not (cfg.fps > 0 and cfg.max_frames_per_recording >= 1 and cfg.test_recordings >= 0):
            raise ValueError("fps > 0, max_frames_per_recording >= 1 and test_recordings >= 0 are required")
        if not (cfg.lip_band_mm > 0 and cfg.bone_margin_mm >= 0):
            raise ValueError("lip_band_mm > 0 and bone_margin_mm >= 0 are required")
        return replace(cfg, skull_parts=tuple(cfg.skull_parts),
                       expressions=None if cfg.expressions is None else tuple(cfg.expressions))  # fmt: skip


@dataclass
class FaceKit:
    """The FaceKit's generic neutral, identity modes and expressions (mm, all 26,719 vertices)."""

    neutral: np.ndarray  # (V,3)
    faces: np.ndarray  # (F,3)
    modes: np.ndarray  # (M,V,3) identity mode deltas (each file is neutral + one std-dev of the mode)
    expression_names: list
    expressions: np.ndarray  # (K,V,3) expression deltas


def read_facekit(folder, n_modes: int, names: list[str] | None = None) -> FaceKit:
    """The FaceKit's files from its FaceXModel folder (as the upstream repository lays them out); of its
    expressions only ``names`` when given (None: all)."""
    folder = Path(folder)
    idx = folder / "vertex_indices.json"
    if not idx.is_file():
        raise InputError(idx, "not found: --facekit must be ICT-FaceKit's FaceXModel folder")
    listed = json.loads(idx.read_text()).get("expressions")
    if not listed:
        raise InputError(idx, "has no 'expressions' list")
    missing = sorted(set(names or ()) - set(listed))
    if missing:
        raise InputError(idx, f"lists no expression {', '.join(missing)}")
    names = listed if names is None else [n for n in listed if n in names]
    V0, F = load_surface(folder / "generic_neutral_mesh.obj", scale=CM)

    def delta(path):
        V, Fk = load_surface(path, scale=CM)
        ci.check_topology(path, Fk, F, len(V), len(V0), folder / "generic_neutral_mesh.obj")
        return V - V0

    modes = np.stack([delta(folder / f"identity{i:03d}.obj") for i in range(n_modes)]) if n_modes else \
        np.zeros((0,) + V0.shape)  # fmt: skip
    E = np.stack([delta(folder / f"{n}.obj") for n in names])
    return FaceKit(V0, F, modes, list(names), E)


def capture_basis(kit: FaceKit, specs) -> tuple[list[str], np.ndarray]:
    """(names, expression deltas (K,V,3)) of the capture's basis from ICTConfig.expressions (None: the FaceKit's)."""
    if specs is None:
        return list(kit.expression_names), kit.expressions
    names, deltas = [], []
    index = {n: k for k, n in enumerate(kit.expression_names)}
    for spec in specs:
        name, sep, parts = str(spec).partition("=")
        parts = parts.split("+") if sep else [name]
        missing = [q for q in parts if q.strip() not in index]
        if missing or not name:
            raise InputError(None, f"import_ict.expressions: {spec!r} names {missing or 'nothing'}, not FaceKit "
                                   f"expressions ({', '.join(kit.expression_names[:4])}, ...)")  # fmt: skip
        names.append(name.strip())
        deltas.append(sum(kit.expressions[index[q.strip()]] for q in parts))
    if len(set(names)) != len(names):
        raise InputError(None, f"import_ict.expressions: names repeat ({names})")
    return names, np.stack(deltas)


def region_mesh(V: np.ndarray, F: np.ndarray, lo_hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = lo_hi
    return V[lo:hi], F[((F >= lo) & (F < hi)).all(axis=1)] - lo


def read_coefficients(path_or_list, n_available: int) -> np.ndarray:
    """Identity coefficients from a JSON file (``identity_coefficients`` list, as the FaceKit's sample) or a list."""
    if isinstance(path_or_list, (str, Path)):
        p = Path(path_or_list)
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(p, f"cannot be read as JSON ({exc})") from exc
        c = d.get("identity_coefficients") if isinstance(d, dict) else d
        if c is None:
            raise InputError(p, "has no 'identity_coefficients' list")
        where = p
    else:
        c, where = path_or_list, None
    c = np.asarray(c, np.float64).ravel()
    if not np.isfinite(c).all():
        raise InputError(where, "identity coefficients hold NaN or infinite values")
    if np.any(c[n_available:]):
        log.warning("%s: coefficients %d-%d are dropped: the FaceKit folder holds %d identity modes", where or "the "
                    "coefficients", n_available, len(c) - 1, n_available)  # fmt: skip
    return np.pad(c[:n_available], (0, max(0, n_available - len(c))))


def outer_skin(V: np.ndarray, F: np.ndarray, closed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The outer skin (region OUTER) of a FaceKit mesh V (26719,3), F; ``closed``: the face area's holes (the mouth
    and the eyes) capped (capture_import.cap_holes), so that bone behind the lips or the eyelids counts as inside
    the head (the open mouth makes the teeth's region look outside, and pushing it inside drags it into the lips)."""
    Vo, Fo = region_mesh(V, F, OUTER)
    if not closed:
        return Vo, Fo
    return ci.cap_holes(Vo, Fo, [lp for lp in ci.boundary_loops(Fo) if lp.max() < FACE_AREA[1]])


def fitted_generic_bones(kit: FaceKit, bones_dir, cfg: ICTConfig, closed: bool = False) -> dict:
    """ArtiSynth's bones fitted into the generic head: the coarse similarity (coarse_alignment_to_ict.json), then
    the skull cap moved to the middle of the head above the other bones and scaled until it lies inside
    (:func:`_fit_cap`), then every bone pushed smoothly to the margin under the outer skin (``closed``: the skin
    with its mouth and eyes capped, :func:`outer_skin`).
    Returns skull (V,F), mandible (V,F), condyles (2,3) and the fit report."""
    bones_dir = Path(bones_dir)
    al_path = bones_dir / "coarse_alignment_to_ict.json"
    if not al_path.is_file():
        raise InputError(al_path, "not found: --bones must be the ArtiSynth jaw bones folder")
    al = json.loads(al_path.read_text())
    R, t, s = np.asarray(al["R"], float), np.asarray(al["t_cm"], float), float(al["scale_cm_per_mm"])

    def place(P):
        return CM * (s * np.asarray(P) @ R.T + t)

    Vo, Fo = outer_skin(kit.neutral, kit.faces, closed)
    parts = []
    for name in (*cfg.skull_parts, cfg.mandible_part):
        V, F = load_surface(bones_dir / name)
        V = place(V)
        parts.append((name, V, F))
    if "cranium.obj" in cfg.skull_parts:  # the coarse alignment leaves the cap too big and off: refit it
        k = list(cfg.skull_parts).index("cranium.obj")
        top = max(p[1][:, 1].max() for p in parts if p[0] != "cranium.obj")
        name, V, F = parts[k]
        parts[k] = (name, _fit_cap(V, Vo, Fo, top, cfg.bone_margin_mm), F)
    moved, rep = ci.push_inside([p[1] for p in parts], Vo, Fo, cfg.bone_margin_mm)
    skull_V = np.concatenate([moved[i] for i in range(len(cfg.skull_parts))])
    offs = np.cumsum([0] + [len(p[1]) for p in parts[: len(cfg.skull_parts)]])
    skull_F = np.concatenate([parts[i][2] + offs[i] for i in range(len(cfg.skull_parts))])
    return {"skull": (skull_V, skull_F), "mandible": (moved[-1], parts[-1][2]), "condyles": place(CONDYLES_MM),
            "report": rep}  # fmt: skip


def _fit_cap(V, Vo, Fo, top_y, margin, fraction=0.97):
    """The skull cap moved to the middle of the head above ``top_y`` (the other bones' top; bounding-box centre of
    the skin there) and scaled (bisection) until ``fraction`` of its vertices lie ``margin`` under the skin."""
    scalp = Vo[Vo[:, 1] > top_y]
    c = 0.5 * (scalp.min(0) + scalp.max(0))
    c[1] = 0.5 * (top_y + scalp[:, 1].max())
    V = V - 0.5 * (V.min(0) + V.max(0))
    lo, hi = 0.3, 1.2
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        d, _ = ci.skin_depth(Vo, Fo, c + mid * V)
        lo, hi = (mid, hi) if (d >= margin).mean() >= fraction else (lo, mid)
    return c + lo * V


def identity_bones(generic: dict, V_generic: np.ndarray, V_identity: np.ndarray, Fo: np.ndarray,
                   margin_mm: float) -> tuple[dict, dict]:  # fmt: skip
    """The generic bones warped onto an identity (a smooth thin-plate warp from the generic outer skin to the
    identity's), then pushed under its skin to the margin."""
    warp = ci.smooth_warp(V_generic, V_identity)
    skull, mand = warp(generic["skull"][0]), warp(generic["mandible"][0])
    (skull, mand), rep = ci.push_inside([skull, mand], V_identity, Fo, margin_mm)
    return {"skull": (skull, generic["skull"][1]), "mandible": (mand, generic["mandible"][1]),
            "condyles": warp(generic["condyles"])}, rep  # fmt: skip


def recording_weights(paths, names: list[str], fps: float, max_frames: int) -> list[np.ndarray]:
    """Per Live Link recording its blendweights (T,K) on the FaceKit's names, subsampled to ``fps``."""
    from .livelink import read_recording, to_rig

    out = []
    for p in paths:
        rec = read_recording(p)
        W, dropped, _ = to_rig(rec, names, p)
        if dropped:
            log.info("%s: columns without a FaceKit expression dropped: %s", p, ", ".join(dropped))
        t = rec.time_s - rec.time_s[0]
        picks = np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, 1.0 / fps))
        picks = np.unique(np.clip(picks, 0, len(t) - 1))
        if len(picks) > max_frames:
            picks = picks[np.linspace(0, len(picks) - 1, max_frames).round().astype(int)]
        out.append(np.clip(W[picks], 0.0, 1.0))
    return out


def facekit_identity(facekit_dir, coefficients, names: list[str] | None = None) -> tuple[FaceKit, np.ndarray,
                                                                                          np.ndarray]:  # fmt: skip
    """(the FaceKit with the expressions ``names`` (None: all), the identity's coefficients, its vertices (V,3))
    for coefficients as :func:`read_coefficients` takes them."""
    n_modes = len(list(Path(facekit_dir).glob("identity[0-9][0-9][0-9].obj")))
    kit = read_facekit(facekit_dir, n_modes, names)
    c = read_coefficients(coefficients, len(kit.modes))
    return kit, c, kit.neutral + np.einsum("m,mvc->vc", c, kit.modes[: len(c)])


@dataclass
class ICTHead:
    """One FaceKit identity's head [mm] with what a capture needs besides its frames (:func:`ict_head`)."""

    face: tuple
    """The tissue surface (V,F) (the region TISSUE: face, head and neck, mouth and eye sockets)."""
    skull: tuple
    mandible: tuple
    generic: dict
    """:func:`fitted_generic_bones` on the generic head."""
    condyles: np.ndarray
    """(2,3) the condyle centres on this head."""
    hinge: dict
    """The jaw hinge on this head (capture_import.hinge_from_expressions): origin, axis, expression, angle."""
    generic_hinge: dict
    """The same on the generic head."""
    frame: np.ndarray
    """(4,4) the jaw frame: x the hinge, z forward."""
    expressions_mandible: np.ndarray
    """(K,4,4) the mandible per expression, from the lower teeth."""
    mouth_loop: np.ndarray
    """Vertex indices of the face's boundary loop that moves most with the jaw opening (the mouth)."""
    lip_mask: np.ndarray
    """(V,) bool: the lip band around the mouth loop, shrunk until it does not intersect itself at rest."""
    report: dict
    """What was measured: expression_mandible, bones, jaw_hinge, lip_mask (import_report.json's keys)."""


def ict_head(kit: FaceKit, bones_dir, Vid: np.ndarray, names: list[str], deltas: np.ndarray, cfg: ICTConfig,
             bar=None, closed: bool = False) -> ICTHead:  # fmt: skip
    """The head of the identity Vid (V,3) of ``kit``: the mandible per expression (deltas (K,V,3), the lower teeth's
    Kabsch fit), ArtiSynth's bones fitted into the generic head and warped onto this one (kept under the outer
    skin, ``closed``: with its mouth and eyes capped, :func:`outer_skin`), the jaw hinge from the jaw opening's
    screw axis near the condyles, the tissue surface and its lip mask. ``bar``: a tqdm bar stepped over the three
    fits."""
    step = bar.set_postfix_str if bar is not None else (lambda _: None)
    done = bar.update if bar is not None else (lambda: None)
    rep: dict = {}
    teeth = slice(*LOWER_TEETH)
    mand_k, res_k = ci.track_rigid(Vid[teeth], (Vid[None] + deltas)[:, teeth])
    rep["expression_mandible"] = {"tracked_from": "the lower teeth (Kabsch)",
                                  "residual_mm": dict(zip(names, res_k.round(4).tolist())),
                                  "residual_mm_max": float(res_k.max())}  # fmt: skip

    # bones: fitted into the generic head, warped onto this identity
    step("bones into the generic head")
    generic = fitted_generic_bones(kit, bones_dir, cfg, closed)
    done()
    step("bones onto the identity")
    Vo_g, Fo = outer_skin(kit.neutral, kit.faces, closed)
    Vo_i, _ = outer_skin(Vid, kit.faces, closed)
    bones, brep = identity_bones(generic, Vo_g, Vo_i, Fo, cfg.bone_margin_mm)
    done()
    step("lip mask")
    face_area = np.zeros(len(Vo_g), bool)
    face_area[slice(*FACE_AREA)] = True
    th_g = ci.tissue_thickness(Vo_g, Fo, np.concatenate([generic["skull"][0], generic["mandible"][0]]), face_area)
    th_i = ci.tissue_thickness(Vo_i, Fo, np.concatenate([bones["skull"][0], bones["mandible"][0]]), face_area)
    rep["bones"] = {"generic_fit": generic["report"], "identity_fit": brep,
                    "face_tissue_median_mm": {"generic": float(np.median(th_g)),
                                              "identity": float(np.median(th_i))}}  # fmt: skip

    # jaw hinge from the jaw opening's screw axis, near the fitted condyles
    hinge = ci.hinge_from_expressions(names, mand_k, bones["condyles"])
    frame = ci.jaw_frame(hinge["origin"], hinge["axis"], np.array([0.0, 0.0, 1.0]))
    generic_mand = ci.track_rigid(kit.neutral[teeth], (kit.neutral[None] + deltas)[:, teeth])[0]
    g_hinge = ci.hinge_from_expressions(names, generic_mand, generic["condyles"])
    rep["jaw_hinge"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in hinge.items()}

    # the tissue surface and the lip mask
    V, F = region_mesh(Vid, kit.faces, TISSUE)
    Ffa = kit.faces[(kit.faces < FACE_AREA[1]).all(axis=1)]
    loops = ci.boundary_loops(Ffa)
    motion = np.linalg.norm(deltas[names.index(hinge["expression"]), : FACE_AREA[1]], axis=1)
    loop = max(loops, key=lambda lp: motion[lp].mean())
    lips, band = ci.safe_lip_mask(V, F, loop, cfg.lip_band_mm)
    done()
    rep["lip_mask"] = {"from": "the mouth's boundary loop of the face area", "loop_vertices": len(loop),
                       "band_mm": band, "n_vertices": int(lips.sum())}  # fmt: skip
    return ICTHead((V, F), bones["skull"], bones["mandible"], generic, bones["condyles"], hinge, g_hinge, frame,
                   mand_k, loop, lips, rep)  # fmt: skip


def build_ict_capture(facekit_dir, bones_dir, coefficients, recordings, cfg: ICTConfig, name: str = "",
                      progress: bool = False) -> ci.Capture:  # fmt: skip
    """One FaceKit identity as a capture (see the module docstring)."""
    from tqdm.auto import tqdm

    bar = tqdm(total=5, desc=f"import-ict {name}".strip(), unit="step", disable=not progress)
    bar.set_postfix_str("FaceKit")
    kit, c, Vid = facekit_identity(facekit_dir, coefficients)
    bar.update()
    if len(recordings) <= cfg.test_recordings:
        raise InputError(None, f"{len(recordings)} recording(s) given; test_recordings={cfg.test_recordings} leaves "
                               "none to train on")  # fmt: skip
    rep: dict = {"identity": name, "source": "ict", "coefficients": c.tolist()}
    names, deltas = capture_basis(kit, cfg.expressions)
    head = ict_head(kit, bones_dir, Vid, names, deltas, cfg, bar)
    rep.update(head.report)
    bar.set_postfix_str("performances")
    teeth = slice(*LOWER_TEETH)

    # performances: the recordings through the FaceKit's linear rig
    Ws = recording_weights(recordings, kit.expression_names, cfg.fps, cfg.max_frames_per_recording)
    splits = {}
    n_train = len(Ws) - cfg.test_recordings
    for split, sel in (("train", range(n_train)), ("test", range(n_train, len(Ws)))):
        if not len(sel):
            continue
        W = np.concatenate([Ws[i] for i in sel])
        seq = np.concatenate([np.full(len(Ws[i]), i) for i in sel])
        full = Vid[None] + np.einsum("tk,kvc->tvc", W, kit.expressions)
        mand, res = ci.track_rigid(Vid[teeth], full[:, teeth])
        splits[split] = (full[:, TISSUE[0] : TISSUE[1]], mand, seq)
        rep[f"{split}_frames"] = {"n": len(W), "recordings": [str(recordings[i]) for i in sel],
                                  "mandible_residual_mm_max": float(res.max())}  # fmt: skip
    if "test" not in splits:  # no test recording: the last training recording's frames are also the test split
        splits["test"] = splits["train"]

    Vg, _ = region_mesh(kit.neutral, kit.faces, TISSUE)
    generic, g_hinge = head.generic, head.generic_hinge
    template = {"face_vertices": Vg, "skull_vertices": generic["skull"][0], "mandible_vertices": generic["mandible"][0],
                "jaw_origin": g_hinge["origin"], "jaw_axis": g_hinge["axis"]}  # fmt: skip
    cap = ci.Capture(face=head.face, skull=head.skull, mandible=head.mandible, template=template,
                     expression_names=names, expressions_face=(Vid[None] + deltas)[:, TISSUE[0] : TISSUE[1]],
                     expressions_mandible=head.expressions_mandible, lip_mask=head.lip_mask, jaw_frame=head.frame,
                     fps=cfg.fps, splits=splits, report=rep)  # fmt: skip
    cap.check(facekit_dir)
    bar.update()
    bar.close()
    return cap

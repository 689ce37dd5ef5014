"""Numbers that show the inference effects are physical (paper 5.2-5.4; method.md section 3).

- IPC: frames whose face surface intersects with and without contact (and which regions touch), time per frame,
  the vertex-error change.
- Friction: how far the upper lip slides tangentially over the lower lip while they touch, with vs. without
  friction.
- Paralysis: the paralysed region's displacement from neutral against the same region unparalysed, and the
  healthy region's.
- Osteotomy: the chin surface follows the reshaped mandible: its distance to the bone stays what it was on the
  original bone while the chin itself moves with the bone.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .infer import region_mask
from .io import InputError


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V,3) of one surface."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def lip_sliding(face: np.ndarray, faces: np.ndarray, upper: np.ndarray, lower: np.ndarray,
                contact_mm: float) -> dict:  # fmt: skip
    """Tangential sliding of the upper lip over the lower lip while they touch.

    For each pair of consecutive frames and each upper-lip vertex within ``contact_mm`` of the lower lip in both,
    the motion of the vertex relative to its nearest lower-lip vertex (fixed from the earlier frame), projected
    on the lower lip's tangent plane. Returns mean sliding per frame [mm] over those vertex-frames, their count,
    and the summed sliding per contact vertex over the sequence [mm].
    """
    ui, li = np.flatnonzero(upper), np.flatnonzero(lower)
    slides = []
    for t in range(1, len(face)):
        tree = cKDTree(face[t - 1][li])
        d0, j = tree.query(face[t - 1][ui])
        d1 = np.linalg.norm(face[t][ui] - face[t][li[j]], axis=1)
        touch = (d0 < contact_mm) & (d1 < contact_mm)
        if not touch.any():
            continue
        n = vertex_normals(face[t - 1], faces)[li[j[touch]]]
        rel = (face[t][ui[touch]] - face[t - 1][ui[touch]]) - (face[t][li[j[touch]]] - face[t - 1][li[j[touch]]])
        tang = rel - (rel * n).sum(1, keepdims=True) * n
        slides.append(np.linalg.norm(tang, axis=1))
    s = np.concatenate(slides) if slides else np.zeros(0)
    return {"sliding_mm_per_frame": float(s.mean()) if len(s) else 0.0, "contact_vertex_frames": int(len(s))}


def paralysis_effect(face_para: np.ndarray, face_ref: np.ndarray, neutral: np.ndarray, mask: np.ndarray) -> dict:
    """Mean displacement from neutral [mm] inside (paralysed) and outside (healthy) ``mask``, paralysed run vs.
    the same drive unparalysed, and their ratios (1: unaffected, 0: no motion)."""
    dp = np.linalg.norm(face_para - neutral, axis=-1)
    dr = np.linalg.norm(face_ref - neutral, axis=-1)
    out = {"paralysed_mm": float(dp[:, mask].mean()), "paralysed_reference_mm": float(dr[:, mask].mean()),
           "healthy_mm": float(dp[:, ~mask].mean()), "healthy_reference_mm": float(dr[:, ~mask].mean())}  # fmt: skip
    out["paralysed_ratio"] = out["paralysed_mm"] / max(out["paralysed_reference_mm"], 1e-12)
    out["healthy_ratio"] = out["healthy_mm"] / max(out["healthy_reference_mm"], 1e-12)
    return out


def _posed(vertices: np.ndarray, jaw: np.ndarray) -> np.ndarray:
    return vertices @ jaw[:3, :3].T + jaw[:3, 3]


def osteotomy_effect(face_ost: np.ndarray, face_ref: np.ndarray, jaw_ost: np.ndarray, jaw_ref: np.ndarray,
                     mandible: tuple[np.ndarray, np.ndarray], scale: float, about: np.ndarray, neutral: np.ndarray,
                     chin_mm: float = 10.0) -> dict:  # fmt: skip
    """How the chin follows a mandible scaled by ``scale`` about ``about``.

    Chin vertices: face vertices within ``chin_mm`` of the rest mandible. Per frame, each one's distance to the
    posed bone surface (libigl point-to-mesh), osteotomy run on the scaled bone vs. the original run on the
    original bone. Returns the mean bone shift under the chin, the mean chin shift, and the mean change of the
    chin-to-bone distance [mm].
    """
    import igl

    V, F = np.asarray(mandible[0], np.float64), np.asarray(mandible[1], np.int64)
    d_rest = np.sqrt(igl.point_mesh_squared_distance(neutral, V, F)[0])
    chin = d_rest < chin_mm
    if not chin.any():
        raise InputError(None, f"no face vertex lies within {chin_mm} mm of the mandible")
    Vs = about + scale * (V - about)
    d_ref, d_ost, bone_shift = [], [], []
    for t in range(len(face_ref)):
        Vr, Vo = _posed(V, jaw_ref[t]), _posed(Vs, jaw_ost[t])
        sq_r, _, closest = igl.point_mesh_squared_distance(face_ref[t][chin], Vr, F)
        d_ref.append(np.sqrt(sq_r))
        d_ost.append(np.sqrt(igl.point_mesh_squared_distance(face_ost[t][chin], Vo, F)[0]))
        # the bone shift under each chin vertex: its closest original-bone point mapped through the osteotomy
        rest_pt = (closest - jaw_ref[t][:3, 3]) @ jaw_ref[t][:3, :3]
        moved = _posed(about + scale * (rest_pt - about), jaw_ost[t])
        bone_shift.append(np.linalg.norm(moved - closest, axis=1))
    d_ref, d_ost, bone_shift = np.array(d_ref), np.array(d_ost), np.array(bone_shift)
    chin_shift = np.linalg.norm(face_ost[:, chin] - face_ref[:, chin], axis=-1)
    return {"chin_vertices": int(chin.sum()), "bone_shift_mm": float(bone_shift.mean()),
            "chin_shift_mm": float(chin_shift.mean()), "follow_ratio": float(chin_shift.mean() / bone_shift.mean()),
            "distance_original_mm": float(d_ref.mean()), "distance_osteotomy_mm": float(d_ost.mean()),
            "distance_change_mm": float(np.abs(d_ost - d_ref).mean())}  # fmt: skip


def lip_halves(neutral: np.ndarray, lip_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower lip vertex masks (the lip mask split at the lips' mean height)."""
    return lip_mask & region_mask("upper", neutral, lip_mask), lip_mask & region_mask("lower", neutral, lip_mask)


def _load_run(folder) -> tuple[dict, dict, dict | None]:
    """report.json, anim.npz and (when written) anim_noipc.npz of one ``physface infer`` output folder."""
    from pathlib import Path

    from .io import InputError, load_json, load_npz

    folder = Path(folder)
    if not (folder / "report.json").is_file():
        raise InputError(folder / "report.json", "file not found (not a physface infer output folder)")
    report = load_json(folder / "report.json", what="infer report")
    anim = load_npz(folder / "anim.npz", required=("face", "faces", "jaw", "neutral"))
    noipc = load_npz(folder / "anim_noipc.npz") if (folder / "anim_noipc.npz").is_file() else None
    return report, anim, noipc


TASKS = ("reconstruct", "transfer", "retarget", "friction", "paralysis", "osteotomy", "press", "finetuned")


def summarize_identity(infer_dir, lip_mask: np.ndarray, mandible: tuple[np.ndarray, np.ndarray],
                       test_face: np.ndarray | None, contact_mm: float = 1.0) -> dict:  # fmt: skip
    """The effect numbers of one identity's infer runs (sub-folders reconstruct, transfer, retarget, friction,
    paralysis, osteotomy of ``infer_dir``; absent ones are skipped)."""
    from pathlib import Path

    from .contact import surface_intersections, without_rest_intersections

    infer_dir = Path(infer_dir)
    runs = {t: _load_run(infer_dir / t) for t in TASKS if (infer_dir / t / "report.json").is_file()}
    out: dict = {}
    for task, (rep, anim, _) in runs.items():
        out[task] = {k: rep[k] for k in ("ipc", "noipc") if k in rep}
        out[task]["run"] = rep.get("run", {})
    if "reconstruct" not in runs:
        return out
    rep, ref, _ = runs["reconstruct"]
    faces = ref["faces"]
    T = len(ref["face"])
    if test_face is not None:
        hits = surface_intersections(test_face[:T], without_rest_intersections(ref["neutral"], faces), lip_mask)
        out["capture_intersecting_frames"] = int(hits["intersecting"].sum())
        out["capture_intersecting_regions"] = {k: int(v.sum()) for k, v in hits.items() if k != "intersecting"}
    if "ipc" in rep and "error_mm" in rep.get("noipc", {}):
        out["reconstruct"]["error_change_mm"] = rep["ipc"]["error_mm"] - rep["noipc"]["error_mm"]
        if "finetuned" in runs and "error_mm" in runs["finetuned"][0].get("ipc", {}):
            # the paper's Fig. 16: (a) before IPC, (b) with IPC, (c) fine-tuned with IPC, then solved with IPC
            out["fig16"] = {"before_ipc_mm": rep["noipc"]["error_mm"], "with_ipc_mm": rep["ipc"]["error_mm"],
                            "finetuned_with_ipc_mm": runs["finetuned"][0]["ipc"]["error_mm"]}  # fmt: skip
    neutral = ref["neutral"]
    upper, lower = lip_halves(neutral, lip_mask)
    if "friction" in runs:
        frep, fr, _ = runs["friction"]
        # the frictionless run with the same drive: the press example when friction was run on pressed lips
        pressed = frep.get("run", {}).get("jaw_close_deg")
        base = runs["press"][1] if pressed is not None and "press" in runs else ref
        n = len(fr["face"])
        out["friction"]["effect"] = {
            "coefficient": frep.get("run", {}).get("friction"),
            "compared_with": "press" if base is not ref else "reconstruct",
            "with": lip_sliding(fr["face"], faces, upper, lower, contact_mm),
            "without": lip_sliding(base["face"][:n], faces, upper, lower, contact_mm),
            "contact_mm": contact_mm,
        }
    if "paralysis" in runs:
        prep, pa, _ = runs["paralysis"]
        region = prep.get("run", {}).get("paralysis")
        mask = region_mask(region, neutral, lip_mask)
        out["paralysis"]["effect"] = {"region": region, **paralysis_effect(pa["face"], ref["face"][: len(pa["face"])],
                                                                           neutral, mask)}  # fmt: skip
    if "osteotomy" in runs:
        orep, oa, _ = runs["osteotomy"]
        r = orep.get("run", {})
        n = len(oa["face"])
        out["osteotomy"]["effect"] = {"scale": r.get("osteotomy_scale"), **osteotomy_effect(
            oa["face"], ref["face"][:n], oa["jaw"], ref["jaw"][:n], mandible, r["osteotomy_scale"],
            np.asarray(r["osteotomy_about"]), neutral)}  # fmt: skip
    return out


SUMMARY_COLUMNS = ("identity", "task", "frames", "capture_intersecting_frames", "noipc_intersecting_frames",
                   "ipc_intersecting_frames", "noipc_lips", "noipc_skin", "noipc_lips_skin", "ipc_lips", "ipc_skin",
                   "ipc_lips_skin", "noipc_seconds_per_frame", "ipc_seconds_per_frame", "noipc_error_mm",
                   "ipc_error_mm", "ipc_min_distance_mm", "ipc_unconverged_frames")  # fmt: skip


def summary_rows(summary: dict) -> list[dict]:
    """One row (:data:`SUMMARY_COLUMNS`) per identity and infer task of :func:`summarize_identity` results."""
    rows = []
    for name, s in summary.items():
        for task in TASKS:
            if task not in s:
                continue
            r = {"identity": name, "task": task, "frames": s[task].get("noipc", {}).get("frames")}
            if task == "reconstruct":
                r["capture_intersecting_frames"] = s.get("capture_intersecting_frames")
            for run in ("noipc", "ipc"):
                d = s[task].get(run, {})
                r[f"{run}_intersecting_frames"] = d.get("intersecting_frames")
                for k in ("lips", "skin", "lips_skin"):
                    r[f"{run}_{k}"] = d.get("intersecting_regions", {}).get(k)
                r[f"{run}_seconds_per_frame"] = d.get("seconds_per_frame")
                r[f"{run}_error_mm"] = d.get("error_mm")
            r["ipc_min_distance_mm"] = s[task].get("ipc", {}).get("min_distance_mm")
            r["ipc_unconverged_frames"] = s[task].get("ipc", {}).get("unconverged_frames")
            rows.append(r)
    return rows


def summary_csv(summary: dict) -> str:
    """:func:`summary_rows` as CSV text (empty fields where a run lacks the figure)."""
    fmt = lambda v: "" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))  # noqa: E731
    return ",".join(SUMMARY_COLUMNS) + "\n" + "".join(
        ",".join(fmt(r.get(c)) for c in SUMMARY_COLUMNS) + "\n" for r in summary_rows(summary))


def summary_markdown(summary: dict) -> str:
    """Two markdown tables of :func:`summarize_identity` results per identity: contact, then the effects."""

    def get(d, *keys, fmt="{:.3f}"):
        for k in keys:
            if not isinstance(d, dict) or k not in d:
                return "-"
            d = d[k]
        return fmt.format(d) if isinstance(d, float) else str(d)

    def touching(r):  # frames per touching region, without IPC; with IPC
        return "; ".join(" / ".join(get(r, run, "intersecting_regions", k) for k in ("lips", "skin", "lips_skin"))
                         for run in ("noipc", "ipc"))  # fmt: skip

    out = ["| Identity | Task | Frames | Intersecting frames, whole face (capture / no IPC / IPC) | Touching, no IPC; "
           "IPC (lips / skin / lips-skin) | s per frame (no IPC / IPC) | Error mm (no IPC / IPC) | Min distance mm "
           "| Unconverged IPC frames |",
           "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, s in summary.items():
        for task in TASKS:
            if task not in s:
                continue
            r = s[task]
            cap = get(s, "capture_intersecting_frames") if task == "reconstruct" else "-"
            out.append(f"| {name} | {task} | {get(r, 'noipc', 'frames')} | {cap} / "
                       f"{get(r, 'noipc', 'intersecting_frames')} / {get(r, 'ipc', 'intersecting_frames')} | "
                       f"{touching(r)} | "
                       f"{get(r, 'noipc', 'seconds_per_frame')} / {get(r, 'ipc', 'seconds_per_frame')} | "
                       f"{get(r, 'noipc', 'error_mm')} / {get(r, 'ipc', 'error_mm')} | "
                       f"{get(r, 'ipc', 'min_distance_mm', fmt='{:.4f}')} | "
                       f"{get(r, 'ipc', 'unconverged_frames')} |")  # fmt: skip
    out += ["", "| Identity | Error mm before IPC (a) | with IPC (b) | fine-tuned with IPC (c) |", "|---|---|---|---|"]
    for name, s in summary.items():
        f = s.get("fig16", {})
        out.append(f"| {name} | {get(f, 'before_ipc_mm', fmt='{:.4f}')} | {get(f, 'with_ipc_mm', fmt='{:.4f}')} | "
                   f"{get(f, 'finetuned_with_ipc_mm', fmt='{:.4f}')} |")  # fmt: skip
    out += ["", "| Identity | Lip sliding mm/frame (friction / none) | Paralysed side ratio | Healthy side ratio "
            "| Osteotomy: bone shift / chin shift / distance change mm |", "|---|---|---|---|---|"]  # fmt: skip
    for name, s in summary.items():
        f = s.get("friction", {}).get("effect", {})
        p = s.get("paralysis", {}).get("effect", {})
        o = s.get("osteotomy", {}).get("effect", {})
        out.append(f"| {name} | {get(f, 'with', 'sliding_mm_per_frame', fmt='{:.4f}')} / "
                   f"{get(f, 'without', 'sliding_mm_per_frame', fmt='{:.4f}')} | {get(p, 'paralysed_ratio')} | "
                   f"{get(p, 'healthy_ratio')} | {get(o, 'bone_shift_mm')} / {get(o, 'chin_shift_mm')} / "
                   f"{get(o, 'distance_change_mm')} |")  # fmt: skip
    return "\n".join(out) + "\n"

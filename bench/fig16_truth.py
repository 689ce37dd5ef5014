"""Fig. 16 against the synthetic truth: does contact (and fine-tuning with it) correct the captured data?

    python bench/fig16_truth.py RUN_DIR [id0 id1 ...]

The synthetic captures have the lower lip pushed into the upper one on a few frames (``synth.interpenetration_*``,
a tracking artefact); ``truth/test.npz`` keeps the faces without it (``face_clean``) and marks those frames
(``interpenetrated``). Per identity, the reconstruction of its test frames by the inference model (a) without
contact (``infer/reconstruct/anim_noipc.npz``), (b) with IPC (``infer/reconstruct/anim.npz``) and (c) fine-tuned
with IPC in the loop, then with IPC (``infer/finetuned/anim.npz``): mean per-vertex distance to the capture (what
the infer summary reports) and to the clean truth, the latter also on the pushed frames alone and on the lip
mask alone, and the frames whose whole face self-intersects. Needs the DAG's ``reconstruct`` and ``finetuned``
infer runs of the identities.

With ``synth.contact`` (the default) the truth's own lips were solved with IPC where its contact-free
equilibrium intersected (``contact`` in truth/test.npz): the error to the clean truth on those frames, and the
frames where the truth itself intersects (none then), come as two more columns.
"""

from __future__ import annotations

import sys

import numpy as np

COLUMNS = ("capture", "clean truth", "clean, pushed frames", "clean, lips", "clean, truth-contact frames",
           "intersecting frames")
COUNT = len(COLUMNS) - 1  # the column of frame counts


def scores(run: str, name: str) -> dict[str, tuple]:
    r = f"{run}/results/{name}"
    cap = np.load(f"{r}/capture/test.npz")["face"]
    truth = np.load(f"{r}/truth/test.npz")
    clean, pushed = truth["face_clean"], truth["interpenetrated"]
    lips = np.load(f"{r}/capture/meta.npz")["lip_mask"].astype(bool)
    out = {}
    for key, path in (("a", "reconstruct/anim_noipc"), ("b", "reconstruct/anim"), ("c", "finetuned/anim")):
        anim = np.load(f"{r}/infer/{path}.npz")
        face = anim["face"]
        T = len(face)
        to_cap = np.linalg.norm(face - cap[:T], axis=-1)
        to_clean = np.linalg.norm(face - clean[:T], axis=-1)
        on_pushed = to_clean[pushed[:T]].mean() if pushed[:T].any() else np.nan
        touching = truth["contact"][:T] if "contact" in truth else np.zeros(T, bool)
        on_touching = to_clean[touching].mean() if touching.any() else np.nan
        n_int = int(anim["intersecting"].sum())
        out[key] = (to_cap.mean(), to_clean.mean(), on_pushed, to_clean[:, lips].mean(), on_touching, n_int)
    return out


def truth_intersections(run: str, name: str) -> tuple[int, int]:
    """(frames where the clean test truth's whole face intersects itself, frames solved with contact)."""
    from physface.contact import surface_intersections, without_rest_intersections

    r = f"{run}/results/{name}"
    face = np.load(f"{r}/capture/face.npz")
    truth = np.load(f"{r}/truth/test.npz")
    tri = without_rest_intersections(face["vertices"], face["faces"])
    hits = surface_intersections(truth["face_clean"], tri)["intersecting"]
    return int(hits.sum()), int(truth["contact"].sum()) if "contact" in truth else 0


def main(run: str, names: list[str]) -> None:
    rows = {name: scores(run, name) for name in names}
    print("| identity | " + " | ".join(f"{c}: (a) / (b) / (c)" for c in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for name, row in [*rows.items(), ("mean", None)]:
        cells = []
        for j in range(len(COLUMNS)):
            vals = [row[k][j] for k in "abc"] if row else [np.mean([r[k][j] for r in rows.values()]) for k in "abc"]
            cells.append(" / ".join((f"{v:.0f}" if row else f"{v:.1f}") if j == COUNT else f"{v:.4f}" for v in vals))
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\n| identity | the clean truth's intersecting test frames | its frames solved with contact |\n|---|---|---|")
    for name in names:
        print(f"| {name} | " + " | ".join(str(v) for v in truth_intersections(run, name)) + " |")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:] or [f"id{i}" for i in range(6)])

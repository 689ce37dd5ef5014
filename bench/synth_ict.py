"""What a synthetic identity on an ICT-FaceKit head (synth.template source ict) looks like: how far each expression
moves the face, whether the jaw opening parts the lips, where the bones lie, the truth lattice.

    python bench/synth_ict.py --capture RUN/id0/capture --truth RUN/id0/truth [--log RUN/id0/synth.log]

Per expression: mean, 99th percentile and max displacement [mm] over the outer skin (the FaceKit's face, head and
neck, vertices [0, 11248)) and the jaw angle. The jaw opening: mean displacement of the upper and lower lip-mask
vertices within 8 mm of the mouth's middle, and of the chin. Bones: the fraction of each bone's vertices inside the
face (winding numbers), and how many lie outside the outer skin with its mouth and eyes capped (as the bone fit
sees it; outside only through the mouth cap: teeth between the parted lips). With --log, the generator's line of PD
iterations and time. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import re

import numpy as np
from physface import capture_import as ci
from physface.ict import FACE_AREA, OUTER
from physface.io import load_npz


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--capture", required=True)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--log", default=None, help="the synth command's log (-v): PD iterations and seconds")
    args = ap.parse_args()
    cap = {n: load_npz(f"{args.capture}/{n}.npz") for n in ("face", "skull", "mandible", "meta", "expressions")}
    tru = {n: load_npz(f"{args.truth}/{n}.npz") for n in ("identity", "expressions", "hexmesh", "test")}
    V, F = cap["face"]["vertices"], cap["face"]["faces"]
    skin = np.arange(len(V)) < OUTER[1]
    d = np.linalg.norm(cap["expressions"]["face"] - V[None], axis=-1)[:, skin]
    angle = np.degrees(tru["expressions"]["jaw_angle"])
    out = {"face_vertices": len(V), "hexes": len(tru["hexmesh"]["hexes"]),
           "spacing_mm": float(tru["hexmesh"]["spacing_mm"]), "expressions": {}}  # fmt: skip
    for k, name in enumerate(cap["meta"]["expression_names"]):
        out["expressions"][str(name)] = {"mean_mm": round(float(d[k].mean()), 3),
                                         "p99_mm": round(float(np.percentile(d[k], 99)), 2),
                                         "max_mm": round(float(d[k].max()), 2),
                                         "jaw_deg": round(float(angle[k]), 2)}  # fmt: skip
    # the jaw opening: lips at the mouth's middle
    k = list(cap["meta"]["expression_names"]).index("jawOpen")
    move = np.linalg.norm(cap["expressions"]["face"][k] - V, axis=1)
    up, low = tru["identity"]["upper_lip"], tru["identity"]["lower_lip"]
    face_area = np.arange(len(V)) < FACE_AREA[1]
    mid = face_area & (np.abs(V[:, 0] - V[up | low, 0].mean()) < 8.0)
    chin = face_area & (V[:, 1] < V[low, 1].mean() - 25.0) & (V[:, 2] > V[low, 2].mean() - 15.0)
    out["jawOpen"] = {"jaw_deg": round(float(angle[k]), 2),
                      "upper_lip_middle_mm": round(float(move[up & mid].mean()), 2),
                      "lower_lip_middle_mm": round(float(move[low & mid].mean()), 2),
                      "chin_mm": round(float(move[chin].mean()), 2)}  # fmt: skip
    # bones against the face and the capped outer skin
    Fo = F[(F < OUTER[1]).all(axis=1)]
    loops = [lp for lp in ci.boundary_loops(Fo) if lp.max() < FACE_AREA[1]]
    Vc, Fc = ci.cap_holes(V[: OUTER[1]], Fo, loops)
    caps = np.arange(OUTER[1], len(Vc))
    out["bones"] = {}
    for name in ("skull", "mandible"):
        B = cap[name]["vertices"]
        depth, C = ci.skin_depth(Vc, Fc, B)
        outside = depth < 0
        via_cap = np.linalg.norm(C[outside][:, None] - Vc[caps][None], axis=-1).min(axis=1, initial=np.inf) < 30.0
        inside = float((ci.winding_inside(V, F, B) > 0.5).mean())
        out["bones"][name] = {"vertices": len(B), "inside_face": round(inside, 3),
                              "outside_capped_skin": int(outside.sum()), "outside_not_by_a_cap": int((~via_cap).sum()),
                              "min_depth_mm": round(float(depth.min()), 2)}  # fmt: skip
    test = np.linalg.norm(tru["test"]["face_clean"] - V[None], axis=-1)
    out["test_frames_mean_motion_mm"] = round(float(test.mean()), 3)
    if args.log:
        text = open(args.log).read()
        m = re.search(r"(\d+) frames simulated \(PD iterations mean ([\d.]+), max (\d+)\) in ([\d.]+) s total", text)
        if m:
            out["frames"], out["pd_iterations_mean"], out["pd_iterations_max"] = int(m[1]), float(m[2]), int(m[3])
            out["seconds_total"] = float(m[4])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

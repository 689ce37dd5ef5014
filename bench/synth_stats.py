"""Statistics of the synthetic data: timing, lattice size, how different the styles are, how nonlinear.

    python bench/synth_stats.py --out /tmp/synth_stats id0 id1 [--config '{"...": ...}']

Per identity: generation time and lattice size; style difference = mean per-vertex distance [mm] between two
identities' versions of the same expression, both mapped to the template (X = psi^-1(x)), vs. the expression's
own mean displacement; nonlinearity = error [mm] of the best linear blendshape fit of the (noise-free) test
frames in the identity's own basis of K expressions (weights in [0,1], scipy.optimize.lsq_linear).
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402
import torch  # noqa: E402
from physface.synth import SynthConfig, generate_identity, psi_inverse, sample_identity  # noqa: E402
from scipy.optimize import lsq_linear  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("identities", nargs="+")
    ap.add_argument("--config", default="{}")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="also write each identity's files under OUT/{identity}/")
    ap.add_argument("--from", dest="src", default=None, help="only compare styles, from files under FROM/{identity}/")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = SynthConfig.from_dict(json.loads(args.config))
    res, canon = {}, {}
    for name in args.identities if args.src else []:
        from physface.io import load_npz
        from physface.synth.identity import IdentityParams

        E = load_npz(f"{args.src}/{name}/capture/expressions.npz")["face"]
        prm = IdentityParams.from_arrays(load_npz(f"{args.src}/{name}/truth/identity.npz"))
        X = load_npz(f"{args.src}/{name}/capture/template.npz")["face_vertices"]
        canon[name] = psi_inverse(prm, E.reshape(-1, 3)).reshape(E.shape) - X
    for name in [] if args.src else args.identities:
        t0 = time.perf_counter()
        out = generate_identity(cfg, name)
        st = dict(out.stats, wall_s=time.perf_counter() - t0)
        print(json.dumps({"timing": st}), flush=True)
        if args.out:
            out.write(f"{args.out}/{name}/capture", f"{args.out}/{name}/truth")
        V0 = out.capture["face.npz"]["vertices"]
        E = out.capture["expressions.npz"]["face"]  # (K,V,3)
        clean = out.truth["test.npz"]["face_clean"]
        noisy = out.capture["test.npz"]["face"]
        B = (E - V0).reshape(len(E), -1).T  # (3V,K)
        errs, errs_noisy = [], []
        for f, fn in zip(clean, noisy):
            r = lsq_linear(B, (f - V0).ravel(), bounds=(0, 1))
            errs.append(np.linalg.norm((B @ r.x).reshape(-1, 3) - (f - V0), axis=1).mean())
            errs_noisy.append(np.linalg.norm(fn - f, axis=1).mean())
        st["linear_fit_error_mm"] = float(np.mean(errs))
        st["linear_fit_error_max_frame_mm"] = float(np.max(errs))
        st["capture_noise_mean_mm"] = float(np.mean(errs_noisy))
        st["test_motion_mean_mm"] = float(np.linalg.norm(clean - V0, axis=2).mean())
        prm = sample_identity(cfg, name)
        canon[name] = psi_inverse(prm, E.reshape(-1, 3)).reshape(E.shape) - out.capture["template.npz"]["face_vertices"]
        res[name] = st
        print(json.dumps({name: st}), flush=True)
    names = list(canon)
    pairs = {}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            a, b = canon[names[i]], canon[names[j]]
            diff = np.linalg.norm(a - b, axis=2).mean(axis=1)  # (K,)
            mag = 0.5 * (np.linalg.norm(a, axis=2).mean(axis=1) + np.linalg.norm(b, axis=2).mean(axis=1))
            pairs[f"{names[i]}-{names[j]}"] = {
                "style_diff_mm_mean": float(diff.mean()),
                "expression_magnitude_mm_mean": float(mag.mean()),
                "ratio_per_expression": (diff / np.maximum(mag, 1e-9)).round(2).tolist(),
            }
    print(json.dumps({"pairs": pairs}, indent=1))


if __name__ == "__main__":
    main()

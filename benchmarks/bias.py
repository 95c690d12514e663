"""Step 3 before and after: two-step versus the ellipse (paper) and centroid (exact) models.

Ground truth from ``heikkila_cli.synth``: each dot's area centroid from supersampled
coverage of its distorted image, plus Gaussian noise (default 0.005 px), is taken as the
observation — an ideal centroid detector (image-based detection is not in this chain).
Camera: 1280 × 960, f = 8 mm = 1600 px, k1·f² = −0.144, small p1, p2.
Scenarios: a planar 4 × 11 grid in 12 views at tilts of 30–60° (dots ≈ 25–64 px), and one
view of a 3-D corner target with three or two perpendicular faces (8 × 8 dots per face).

For each: step 2 (DLT + LM, k3 fixed), then step 3 with the ellipse model, the centroid
model (1 and 2 recursive cycles) and the centroid model in joint mode. Prints f error,
u0/v0 error with their σ, and the residual RMS.

Run: python benchmarks/bias.py [--noise 0.005] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import bias_scenarios  # noqa: E402

from heikkila_cli.model.circles import correct_bias  # noqa: E402
from heikkila_cli.model.estimate import calibrate, fixed_set  # noqa: E402

METHODS = (
    ("ellipse (paper)", "ellipse", "recursive", 1),
    ("centroid", "centroid", "recursive", 1),
    ("centroid ×2", "centroid", "recursive", 2),
    ("centroid joint", "centroid", "joint", 1),
)


def rows(sc):
    fixed = fixed_set(2)
    t0 = time.perf_counter()
    r = calibrate(sc.views, sc.sensor, fixed=fixed).result
    out = [("two-step", r, time.perf_counter() - t0)]
    for label, model, mode, its in METHODS:
        t0 = time.perf_counter()
        bc = correct_bias(sc.views, sc.sensor, r.params, r.poses, sc.radius, model=model, mode=mode,
                          iterations=its, fixed=fixed)
        out.append((label, bc.result, time.perf_counter() - t0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--noise", type=float, default=0.005, help="observation noise, px (σ per coordinate)")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    args = ap.parse_args()
    builders = (
        lambda s: bias_scenarios.planar(n_views=12, noise=args.noise, seed=s),
        lambda s: bias_scenarios.corner(noise=args.noise, seed=s, faces=3),
        lambda s: bias_scenarios.corner(noise=args.noise, seed=s, faces=2),
    )
    for seed in args.seeds:
        for build in builders:
            sc = build(seed)
            T = sc.truth
            n = sum(v.n for v in sc.views)
            print(f"\n{sc.name}: {len(sc.views)} view(s), {n} dots of {sc.diameters_px.min():.0f}–"
                  f"{sc.diameters_px.max():.0f} px, noise {sc.noise_px} px, seed {seed}")
            print(f"{'method':<16} {'f err %':>10} {'σ_f %':>8} {'u0 err px':>10} {'σ_u0':>7} "
                  f"{'v0 err px':>10} {'σ_v0':>7} {'RMS px':>8} {'time s':>7}")
            for label, res, dt in rows(sc):
                p, s = res.params, res.std
                print(f"{label:<16} {100 * (p[1] / T[1] - 1):>+10.5f} {100 * s[1] / T[1]:>8.5f} "
                      f"{p[2] - T[2]:>+10.4f} {s[2]:>7.4f} {p[3] - T[3]:>+10.4f} {s[3]:>7.4f} "
                      f"{res.rms_px:>8.5f} {dt:>7.2f}")


if __name__ == "__main__":
    main()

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

With ``--images`` (needs ``heikkila_cli.detect``): the planar scenario as 8-bit images
(blur σ 0.7 px, noise 1 grey level) through ``detect_target``, then the same table.

Run: python benchmarks/bias.py [--noise 0.005] [--seeds 0 1 2] [--images]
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


def image_scenario(seed: int = 0):
    """Rendered images → detect_target → observations (the planar scenario's geometry)."""
    from heikkila_cli import synth
    from heikkila_cli.detect import detect_target
    from heikkila_cli.model.estimate import ViewData
    from heikkila_cli.targets import CircleGrid

    grid = CircleGrid("asymmetric-circle-grid", 11, 4, 20.0, 6.0)
    dots = synth.dots_from_target(grid)
    S, T = bias_scenarios.SENSOR, bias_scenarios.TRUTH
    poses = synth.generate_poses(S, T, dots, 12, seed=seed, tilt_range_deg=(30.0, 60.0), fill=0.8)
    opts = synth.RenderOptions(blur_sigma=0.7, noise_sigma=1.0)
    views, errs, diam = [], [], []
    for k, (rvec, t) in enumerate(poses):
        rr = synth.render_view(dots, rvec, t, T, S, opts, seed=seed * 100 + k)
        det = detect_target(rr.image, grid)
        if not det.found:
            raise RuntimeError(f"view {k}: {det.reason}")
        pos = {int(i): j for j, i in enumerate(rr.truth.ids)}
        j = np.array([pos[int(i)] for i in det.ids])
        errs.append(det.centre - rr.truth.centroid_px[j])
        diam.append(2 * np.sqrt(rr.truth.area_px[j] / np.pi))
        views.append(ViewData(f"view{k:02d}", det.ids, grid.object_points()[det.ids], det.centre,
                              grid.normals()[det.ids]))
    e = np.concatenate(errs)
    sc = bias_scenarios.Scenario("rendered images → detect, planar grid, tilts 30–60°", S, T, 6.0,
                                 grid.as_dict(), views, poses, np.concatenate(diam), float("nan"))
    return sc, float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def print_table(sc, seed, note=""):
    T = sc.truth
    n = sum(v.n for v in sc.views)
    print(f"\n{sc.name}: {len(sc.views)} view(s), {n} dots of {sc.diameters_px.min():.0f}–"
          f"{sc.diameters_px.max():.0f} px, {note or f'noise {sc.noise_px} px'}, seed {seed}")
    print(f"{'method':<16} {'f err %':>10} {'σ_f %':>8} {'u0 err px':>10} {'σ_u0':>7} "
          f"{'v0 err px':>10} {'σ_v0':>7} {'RMS px':>8} {'time s':>7}")
    for label, res, dt in rows(sc):
        p, s = res.params, res.std
        print(f"{label:<16} {100 * (p[1] / T[1] - 1):>+10.5f} {100 * s[1] / T[1]:>8.5f} "
              f"{p[2] - T[2]:>+10.4f} {s[2]:>7.4f} {p[3] - T[3]:>+10.4f} {s[3]:>7.4f} "
              f"{res.rms_px:>8.5f} {dt:>7.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--noise", type=float, default=0.005, help="observation noise, px (σ per coordinate)")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--images", action="store_true", help="also the image-based chain (needs detect)")
    args = ap.parse_args()
    builders = (
        lambda s: bias_scenarios.planar(n_views=12, noise=args.noise, seed=s),
        lambda s: bias_scenarios.corner(noise=args.noise, seed=s, faces=3),
        lambda s: bias_scenarios.corner(noise=args.noise, seed=s, faces=2),
    )
    for seed in args.seeds:
        for build in builders:
            print_table(build(seed), seed)
        if args.images:
            sc, det_rms = image_scenario(seed)
            print_table(sc, seed, f"detection error vs. true centroids {det_rms:.4f} px RMS")

if __name__ == "__main__":
    main()

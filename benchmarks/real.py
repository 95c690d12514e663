"""Steps 2 and 3 on random view subsets of real and rendered sets, side by side with
``cv2.calibrateCamera`` on the same points and the same model.

For each set: ``--subsets`` (≥ 40) seeded random subsets of 3–12 views, calibrated with the
library's defaults (what ``heikkila calibrate`` runs: k1, k2, p1, p2, k3 fixed) and then
bias-corrected (what ``heikkila correct-bias`` runs: centroid model, recursive, one cycle),
and with OpenCV (``CALIB_FIX_K3``: the same model, free aspect, no skew; tight criteria)
on the same points — for step 3, on the points our correction produced. Checks per subset
that we never fail where OpenCV returns and that our final cost Σ|r|² is not above
OpenCV's (relative 1e-9). Prints a table of iterations and times.

Sets: the two abhijit sets of ``../shared/real-images`` (detected here; skipped cleanly when
absent), ``sample_data/planar`` (12 rendered images, detected here) and a point-level
long-lens, nearly face-on scene like the real sets (tests/solver_scenes.py).

Run: python benchmarks/real.py [--subsets 40] [--seed 0] [--sets NAME ...]
Exit status 1 when a check fails.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import cv2  # noqa: E402

from heikkila_cli.model.estimate import MAX_ITER, ViewData, calibrate  # noqa: E402

CANDIDATES = [os.path.join(ROOT, "..", "shared", "real-images"), os.path.join(ROOT, "..", "..", "shared", "real-images")]
REAL = next((os.path.normpath(p) for p in CANDIDATES if os.path.isdir(p)), os.path.normpath(CANDIDATES[0]))
REAL_SETS = {
    "abhijit_acircles_4x11": {"type": "asymmetric-circle-grid", "rows": 11, "cols": 4, "spacing_mm": 20.0,
                              "dot_radius_mm": 10.2, "polarity": "dark-on-light"},
    "abhijit_circles_5x6": {"type": "symmetric-circle-grid", "rows": 6, "cols": 5, "spacing_mm": 20.0,
                            "dot_radius_mm": 5.2, "polarity": "dark-on-light"},
}
REL = 1e-9


def _detect(images, target, camera, out):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, "-m", "heikkila_cli", "detect", "--target", target, "--camera", camera,
                    *images, "-o", out, "-q"], check=True, env=env)


def _load(path):
    from heikkila_cli.artefacts import load_observations

    obs = load_observations(path)
    views = [ViewData(v.name, v.ids, v.object, v.image, v.normal) for v in obs.good_views]
    return views, obs.sensor, obs.dot_radius_mm


def load_sets(workdir, wanted):
    import yaml

    sets = []
    if os.path.isdir(REAL):
        cam = os.path.join(workdir, "camera_640.yaml")
        with open(cam, "w") as fh:
            yaml.safe_dump({"name": "real-640", "image_size": [640, 480], "sensor_size_mm": [640.0, 480.0]}, fh)
        for name, tgt in REAL_SETS.items():
            if wanted and name not in wanted:
                continue
            tpath = os.path.join(workdir, f"{name}.yaml")
            with open(tpath, "w") as fh:
                yaml.safe_dump(dict(tgt, name=name), fh)
            folder = os.path.join(REAL, name, "images")
            out = os.path.join(workdir, f"{name}.json")
            _detect(sorted(os.path.join(folder, f) for f in os.listdir(folder)), tpath, cam, out)
            sets.append((f"real {name}",) + _load(out))
    else:
        print(f"(no {REAL}: the real sets are skipped)")
    if not wanted or "planar" in wanted:
        folder = os.path.join(ROOT, "sample_data", "planar")
        out = os.path.join(workdir, "planar.json")
        _detect(sorted(os.path.join(folder, f) for f in os.listdir(folder) if f.endswith(".png")),
                os.path.join(ROOT, "configs", "targets", "circles_11x8.yaml"),
                os.path.join(ROOT, "configs", "cameras", "sony.yaml"), out)
        sets.append(("rendered sample_data/planar",) + _load(out))
    if not wanted or "long-lens" in wanted:
        from solver_scenes import LONG_SENSOR, long_lens_views

        views, _ = long_lens_views(12, noise=0.2, seed=42)
        sets.append(("points long-lens (solver_scenes)", views, LONG_SENSOR, 5.0))
    return sets


def opencv(views, sensor, images=None):
    """cv2.calibrateCamera on the same points: (cost Σ|r|², seconds) or (None, seconds)."""
    obj = [v.object.reshape(-1, 1, 3).astype(np.float64) for v in views]
    img = [(v.image if images is None else im).reshape(-1, 1, 2).astype(np.float64)
           for v, im in zip(views, images or [None] * len(views))]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    t0 = time.perf_counter()
    try:
        rms, *_ = cv2.calibrateCamera(obj, img, sensor.image_size, None, None, flags=cv2.CALIB_FIX_K3, criteria=crit)
    except cv2.error:
        return None, time.perf_counter() - t0
    return rms**2 * sum(v.n for v in views), time.perf_counter() - t0


def cost(res):
    return float(sum(np.sum(r * r) for r in res.residuals))


def run_set(label, views, sensor, radius, n_subsets, seed):
    from heikkila_cli.model import circles

    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n_subsets):
        k = int(rng.integers(3, min(12, len(views)) + 1))
        sel = sorted(int(i) for i in rng.choice(len(views), k, replace=False))
        vs = [views[i] for i in sel]
        row = {"views": k, "fail": []}
        cv_cost, row["cv_s"] = opencv(vs, sensor)
        t0 = time.perf_counter()
        try:
            cal = calibrate(vs, sensor, fixed={"k3"}, max_iter=MAX_ITER)
            res = cal.result
            row["ours_s"] = time.perf_counter() - t0
            row["iter"], row["starts"], row["chosen"] = res.iterations, len([s for s in cal.starts if "cost_px2" in s]), cal.chosen
            if not res.converged:
                row["fail"].append("calibrate: " + res.message)
            row["excess"] = (cost(res) - cv_cost) / cv_cost if cv_cost else np.nan
        except ValueError as exc:
            row["ours_s"] = time.perf_counter() - t0
            row["fail"].append(f"calibrate: {exc}")
            rows.append(row)
            continue
        t0 = time.perf_counter()
        try:
            bc = circles.correct_bias(vs, sensor, res.params, res.poses, radius, fixed={"k3"}, max_iter=MAX_ITER)
            row["bias_s"] = time.perf_counter() - t0
            row["bias_iter"] = bc.result.iterations
            if not bc.result.converged:
                row["fail"].append("correct-bias: " + bc.result.message)
            cv_b, row["cv_bias_s"] = opencv(vs, sensor, [c.image for c in bc.corrected])
            row["bias_excess"] = (cost(bc.result) - cv_b) / cv_b if cv_b else np.nan
        except ValueError as exc:
            row["fail"].append(f"correct-bias: {exc}")
        if cv_cost is None:
            row["fail"] = [f + " (OpenCV failed too)" for f in row["fail"]]
        rows.append(row)
    return rows


def summarise(label, rows):
    fails = [r for r in rows if r["fail"] and not all("OpenCV failed too" in f for f in r["fail"])]
    exc = np.array([r.get("excess", np.nan) for r in rows])
    bexc = np.array([r.get("bias_excess", np.nan) for r in rows])
    worse = int(np.sum(exc > REL)) + int(np.sum(bexc > REL))
    lower = int(np.sum(exc < -REL))
    it = np.array([r["iter"] for r in rows if "iter" in r])
    bit = np.array([r["bias_iter"] for r in rows if "bias_iter" in r])
    multi = sum(1 for r in rows if r.get("starts", 1) > 1)
    won = sum(1 for r in rows if r.get("chosen") not in (None, "homographies"))
    t_ours = sum(r.get("ours_s", 0) for r in rows)
    t_cv = sum(r.get("cv_s", 0) for r in rows)
    print(f"{label:36s} {len(rows):4d} {len(fails):5d} {worse:5d} {lower:5d} {np.nanmax(exc):+10.1e} {np.nanmax(bexc):+10.1e} "
          f"{int(np.median(it)):4d}/{int(it.max()):4d} {int(np.median(bit)):4d}/{int(bit.max()):4d} {multi:3d}/{won:3d} "
          f"{t_ours:7.2f} {t_cv:7.2f} {t_ours / t_cv:6.2f}")
    for r in fails:
        print("    failed:", r["views"], "views:", "; ".join(r["fail"]))
    return not fails and worse == 0


def whole_set_figures(label, views, sensor):
    from heikkila_cli.model.crossval import cross_validate
    from heikkila_cli.model.warp import extent_of

    ext = extent_of(np.concatenate([v.object for v in views]))
    flat = calibrate(views, sensor, fixed={"k3"}).result
    bowed = calibrate(views, sensor, fixed={"k3"}, board_warp=True, warp_extent=ext).result
    cv_flat = cross_validate(views, sensor, fixed={"k3"}, k=5, seed=0)
    cv_warp = cross_validate(views, sensor, fixed={"k3"}, k=5, seed=0, board_warp=True)
    b, sd = bowed.warp, bowed.warp_std
    print(f"{label:36s} {len(views):5d} {flat.rms_px:9.4f} {bowed.rms_px:9.4f} {100 * (bowed.rms_px / flat.rms_px - 1):+6.1f}% "
          f"{b[0]:+7.3f} ± {sd[0]:.3f} {b[1]:+7.3f} ± {sd[1]:.3f} {cv_flat.inflation:10.2f} {cv_warp.inflation:10.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subsets", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sets", nargs="*", default=[], help="abhijit_acircles_4x11, abhijit_circles_5x6, planar, long-lens")
    args = ap.parse_args()
    print(f"cv2 {cv2.__version__}, numpy {np.__version__}; {args.subsets} subsets of 3-12 views per set, seed {args.seed}")
    with tempfile.TemporaryDirectory() as d:
        sets = load_sets(d, set(args.sets))
    print(f"{'set':36s} {'n':>4s} {'fail':>5s} {'worse':>5s} {'lower':>5s} {'max excess':>10s} {'bias exc.':>10s} "
          f"{'it med/max':>9s} {'bias it':>9s} {'multi/won':>7s} {'ours s':>7s} {'cv s':>7s} {'ratio':>6s}")
    ok = True
    for label, views, sensor, radius in sets:
        ok &= summarise(label, run_set(label, views, sensor, radius, args.subsets, args.seed))
    print("columns: fail = we failed where OpenCV returned; worse/lower = final cost above/below OpenCV's by more "
          f"than {REL:g} relative (step 2 and step 3); max excess = max (ours − OpenCV)/OpenCV, step 2, step 3; "
          "it = LM iterations of the kept start; multi/won = subsets that ran further starts / where one of them won; "
          "times: step 2 total, ours vs OpenCV, ratio ours/OpenCV")
    print()
    print("Board warp and cross-validation on the whole sets (calibrate with and without --board-warp; "
          "cross-validate, 5 random splits + even/odd):")
    print(f"{'set':36s} {'views':>5s} {'RMS flat':>9s} {'RMS warp':>9s} {'change':>7s} {'bow x mm':>14s} {'bow y mm':>14s} "
          f"{'infl. flat':>10s} {'infl. warp':>10s}")
    for label, views, sensor, _ in sets:
        whole_set_figures(label, views, sensor)
    print("all checks passed" if ok else "CHECKS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Our detector against cv2.findCirclesGrid on the same synthetic images, in one process.

Accuracy: rendered views (synth, exact coverage) of the 11×8 symmetric grid on the paper's
camera (768 × 576, tilts 0–60°, blur σ 0.5–1.5 px, noise σ 2, dots ~10–30 px) and of the
4×11 asymmetric and a 5×4 symmetric grid on a 1280 × 1024 camera (dots ~30–100 px, some
above OpenCV's default blob maxArea = 5000 px²). For each detector: views found and the RMS
of the centres against the truth (the area centroid of each dot's image), over the points
each found; OpenCV's order is matched to the truth up to the target's symmetries.

Speed: 20 images of 2448 × 2048 px (the 11×8 grid, 12 mm lens with distortion), time per
image for each detector (median of --repeat runs per image, interleaved), and the ratio.

Run: python benchmarks/detect.py [--repeat 3] [--views-5mp 20]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import cv2  # noqa: E402

from heikkila_cli import synth  # noqa: E402
from heikkila_cli.detect import detect_target  # noqa: E402
from heikkila_cli.model.camera import Sensor  # noqa: E402
from heikkila_cli.targets import CircleGrid, planar_symmetries  # noqa: E402

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
TABLE1 = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])
BIG = Sensor((1280, 1024), (1280.0, 1024.0), None, "big")
BIG_PARAMS = np.array([1.0, 1500.0, 641.2, 509.7, -4.0e-8, 0.0, 0.0, 0.0, 0.0])
MV5 = Sensor((2448, 2048), (8.4456, 7.0656), 12.0, "mv5mp")
MV5_PARAMS = np.array([1.0, 12.0, 1227.3, 1019.8, -2.0e-3, 1.0e-5, 0.0, 1.5e-5, -2.0e-5])

SYM = CircleGrid("symmetric-circle-grid", 8, 11, 20.0, 5.0)
ASYM = CircleGrid("asymmetric-circle-grid", 11, 4, 20.0, 5.0)
SMALL = CircleGrid("symmetric-circle-grid", 4, 5, 20.0, 5.0)


def render(target, sensor, params, pose, blur, seed, noise=2.0):
    o = synth.RenderOptions(blur_sigma=blur, noise_sigma=noise)
    r = synth.render_view(synth.dots_from_target(target), *pose, params, sensor, o, seed=seed)
    return r.image, r.truth.centroid_px, r.truth.area_px


def accuracy_views():
    views = []
    blurs = [0.5, 0.8, 1.0, 1.2, 1.5]
    k = 0
    for fill in (0.45, 0.6, 0.8):
        poses = synth.generate_poses(SONY, TABLE1, SYM, 6, seed=40 + k, tilt_range_deg=(0.0, 60.0), fill=fill)
        for pose in poses:
            views.append((SYM, *render(SYM, SONY, TABLE1, pose, blurs[k % 5], seed=k)))
            k += 1
    for fill in (0.8, 0.9):
        for pose in synth.generate_poses(BIG, BIG_PARAMS, ASYM, 3, seed=50 + k, tilt_range_deg=(0.0, 60.0), fill=fill):
            views.append((ASYM, *render(ASYM, BIG, BIG_PARAMS, pose, blurs[k % 5], seed=k)))
            k += 1
    for pose in synth.generate_poses(BIG, BIG_PARAMS, SMALL, 4, seed=60, tilt_range_deg=(0.0, 50.0), fill=0.85):
        views.append((SMALL, *render(SMALL, BIG, BIG_PARAMS, pose, blurs[k % 5], seed=k)))
        k += 1
    return views


def opencv_detectors():
    raised = cv2.SimpleBlobDetector_Params()
    raised.maxArea = 1e8
    return {"cv2 default": None, "cv2 maxArea=1e8": cv2.SimpleBlobDetector_create(raised)}


def run_opencv(img, tg, blob):
    flag = cv2.CALIB_CB_ASYMMETRIC_GRID if tg.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    if blob is None:
        ok, c = cv2.findCirclesGrid(img, tg.pattern_size, flags=flag)
    else:
        ok, c = cv2.findCirclesGrid(img, tg.pattern_size, flags=flag, blobDetector=blob)
    return ok, (c.reshape(-1, 2) if ok else None)


def opencv_errors(c, truth, tg):
    best = None
    for perm in planar_symmetries(tg.object_points()):
        e = c - truth[perm]
        if best is None or np.abs(e).max() < np.abs(best).max():
            best = e
    return best


def accuracy(views):
    rows = {}
    names = ["ours"] + list(opencv_detectors())
    dets = opencv_detectors()
    big_views = sum(1 for v in views if v[3].max() > 5000)
    for name in names:
        found, errs, found_big, wrong = 0, [], 0, 0
        for tg, img, truth, area in views:
            if name == "ours":
                d = detect_target(img, tg)
                ok, e = d.found, (d.centre - truth[d.ids]) if d.found else None
            else:
                ok, c = run_opencv(img, tg, dets[name])
                e = opencv_errors(c, truth, tg) if ok else None
            if ok and np.hypot(*e.T).max() > 1.0:
                wrong += 1  # a grid was reported, but not this one (wrong blobs or order)
                continue
            if ok:
                found += 1
                found_big += int(area.max() > 5000)
                errs.append(e)
        e = np.vstack(errs) if errs else np.zeros((0, 2))
        rms = float(np.sqrt(np.mean(np.sum(e * e, axis=1)))) if len(e) else float("nan")
        mx = float(np.hypot(*e.T).max()) if len(e) else float("nan")
        rows[name] = (found, len(views), found_big, big_views, rms, mx, len(e), wrong)
    return rows


def speed(n_views, repeat):
    poses = synth.generate_poses(MV5, MV5_PARAMS, SYM, n_views, seed=7, tilt_range_deg=(0.0, 60.0), fill=0.8)
    images = []
    for k, pose in enumerate(poses):
        img, truth, area = render(SYM, MV5, MV5_PARAMS, pose, 1.0, seed=1000 + k)
        images.append((img, truth, area))
    dets = opencv_detectors()
    times = {"ours": [], **{n: [] for n in dets}}
    found = {n: 0 for n in times}
    errs = {n: [] for n in times}
    for img, truth, area in images:
        per = {n: [] for n in times}
        for _ in range(repeat):
            t0 = time.perf_counter()
            d = detect_target(img, SYM)
            per["ours"].append(time.perf_counter() - t0)
            for n, blob in dets.items():
                t0 = time.perf_counter()
                ok, c = run_opencv(img, SYM, blob)
                per[n].append(time.perf_counter() - t0)
        for n in times:
            times[n].append(float(np.median(per[n])))
        if d.found and np.hypot(*(d.centre - truth[d.ids]).T).max() <= 1.0:
            found["ours"] += 1
            errs["ours"].append(d.centre - truth[d.ids])
        for n, blob in dets.items():
            ok, c = run_opencv(img, SYM, blob)
            if ok:
                e = opencv_errors(c, truth, SYM)
                if np.hypot(*e.T).max() <= 1.0:
                    found[n] += 1
                    errs[n].append(e)
    diam = 2 * np.sqrt(np.concatenate([a for _, _, a in images]) / np.pi)
    return times, found, errs, (float(diam.min()), float(diam.max()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--views-5mp", type=int, default=20)
    args = ap.parse_args(argv)

    views = accuracy_views()
    diam = 2 * np.sqrt(np.concatenate([v[3] for v in views]) / np.pi)
    print(f"accuracy: {len(views)} synthetic views, tilts 0-60 deg, blur 0.5-1.5 px, noise 2 grey levels, "
          f"dot diameters {diam.min():.0f}-{diam.max():.0f} px")
    print(f"{'detector':<18} {'views found':>12} {'wrong':>6} {'big-dot views':>14} {'points':>7} {'RMS px':>9} "
          f"{'max px':>9}")
    for name, (found, n, fb, nb, rms, mx, npts, wrong) in accuracy(views).items():
        print(f"{name:<18} {found:>5} of {n:<5} {wrong:>6} {fb:>6} of {nb:<5} {npts:>7} {rms:>9.4f} {mx:>9.4f}")
    print("(views found: the right grid with every point within 1 px of the truth; wrong: a grid was reported\n"
          " but some point is more than 1 px off, i.e. wrong blobs or order; RMS over the points of the found views)")

    times, found, errs, (dmin, dmax) = speed(args.views_5mp, args.repeat)
    print()
    print(f"speed: {args.views_5mp} images of 2448 x 2048 px (11x8 grid, dots {dmin:.0f}-{dmax:.0f} px), "
          f"median of {args.repeat} runs per image, one process")
    print(f"{'detector':<18} {'ms / image':>11} {'ratio':>7} {'found':>7} {'RMS px':>9}")
    base = float(np.mean(times["ours"]))
    for n in times:
        t = float(np.mean(times[n]))
        e = np.vstack(errs[n]) if errs[n] else np.zeros((0, 2))
        rms = float(np.sqrt(np.mean(np.sum(e * e, axis=1)))) if len(e) else float("nan")
        print(f"{n:<18} {1000 * t:>11.1f} {t / base:>7.2f} {found[n]:>3}/{len(times[n]):<3} {rms:>9.4f}")
    print("(ratio: time per image relative to ours; > 1 means slower than ours)")


if __name__ == "__main__":
    main()

"""Time step 2 (our block LM) against cv2.calibrateCamera on the same planar data.

Both start from their own initialisation and solve the equivalent model (k1, k2, p1, p2,
fixed k3 = 0, free aspect ratio). Prints time per calibration, the ratio and the RMS each
reached. Run: python benchmarks/calibrate.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

import cv2  # noqa: E402
from synthetic import SONY, TABLE1, planar_views  # noqa: E402

from heikkila_cli.model.estimate import calibrate  # noqa: E402


def bench(n_views: int, repeat: int) -> dict:
    views, _ = planar_views(TABLE1, n_views=n_views, noise=0.05, seed=1)
    obj = [v.object.reshape(-1, 1, 3).astype(np.float32) for v in views]
    img = [v.image.reshape(-1, 1, 2).astype(np.float32) for v in views]
    t_ours, t_cv = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = calibrate(views, SONY, fixed={"k3"}).result
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rms_cv, *_ = cv2.calibrateCamera(obj, img, SONY.image_size, None, None, flags=cv2.CALIB_FIX_K3)
        t_cv.append(time.perf_counter() - t0)
    return {
        "views": n_views,
        "points": sum(v.n for v in views),
        "ours_s": min(t_ours),
        "opencv_s": min(t_cv),
        "rms_ours": res.rms_px,
        "rms_cv": rms_cv,
        "iterations": res.iterations,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--views", type=int, nargs="*", default=[20, 50, 200])
    args = ap.parse_args()
    print(f"cv2 {cv2.__version__}, numpy {np.__version__}, {os.cpu_count()} cores")
    print(f"{'views':>6} {'points':>7} {'ours s':>9} {'OpenCV s':>9} {'OpenCV/ours':>12} {'RMS ours':>10} {'RMS OpenCV':>11} {'iter':>5}")
    for n in args.views:
        r = bench(n, args.repeat)
        print(
            f"{r['views']:>6} {r['points']:>7} {r['ours_s']:>9.3f} {r['opencv_s']:>9.3f} {r['opencv_s'] / r['ours_s']:>12.2f} "
            f"{r['rms_ours']:>10.5f} {r['rms_cv']:>11.5f} {r['iterations']:>5}"
        )


if __name__ == "__main__":
    main()

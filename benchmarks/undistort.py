"""Point undistortion: ours (inverse model, hybrid) against cv2.undistortPoints.

On the same N (default 1 000 000) uniform random measured pixels over the whole image,
for the Table 1 "sony" camera and for a strong-distortion one (k1 at 3×):

* ``inverse``: eqs 21–22 (40 × 40 tie grid, eq 24);
* ``hybrid``: inverse model start, then certified Newton to 1e-10 px (also with 2 threads):
  a Newton and a chord step for every point in one SIMD pass, the general Newton for the
  few points these do not certify;
* ``cv2 default``: ``cv2.undistortPoints(pts, K, d, P=K)`` with its default criteria
  (5 fixed-point iterations, no convergence check);
* ``cv2 20 it``: the same with ``criteria=(COUNT, 20, 0)``.

The reference is our exact Newton with a 1e-12 px bound.  Times are medians of
``--repeat`` interleaved runs (wall clock, one process; the machine may be shared, so
compare the ratios of one run).  Errors are the length of (result − reference) in pixels.

Run: python benchmarks/undistort.py [--n 1000000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import cv2  # noqa: E402

from heikkila_cli.opencv import opencv_parameters  # noqa: E402
from heikkila_cli.model import inverse as inv  # noqa: E402
from heikkila_cli.model.camera import IDX, Sensor  # noqa: E402

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
TABLE1 = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])


def best_time(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run(name, params, n, repeat, seed):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.5, SONY.width - 0.5, n)
    v = rng.uniform(-0.5, SONY.height - 0.5, n)
    pts = np.stack([u, v], axis=1).reshape(-1, 1, 2)
    K, d = opencv_parameters(params, SONY)
    model = inv.fit_inverse(params, SONY).model
    ref_u, ref_v, ok, _ = inv.undistort_pixels(u, v, params, SONY, "exact", tol_px=1e-12)
    assert ok.all(), "reference did not converge everywhere"

    def ours(method, workers=1):
        def f():
            r = inv.undistort_pixels(u, v, params, SONY, method, model, workers=workers)
            return r[0], r[1]
        return f

    def ocv(criteria=None):
        def f():
            if criteria is None:
                o = cv2.undistortPoints(pts, K, d, P=K)
            else:
                o = cv2.undistortPoints(pts, K, d, P=K, criteria=criteria)
            o = o.reshape(-1, 2)
            return o[:, 0], o[:, 1]
        return f

    cases = [
        ("cv2 default", ocv()),
        ("cv2 20 it", ocv((cv2.TERM_CRITERIA_COUNT, 20, 0))),
        ("ours inverse", ours("inverse")),
        ("ours hybrid", ours("hybrid")),
        ("ours hybrid 2 thr", ours("hybrid", 2)),
    ]
    rows = {}
    # interleave the repeats so that machine load affects all alike
    times = {k: [] for k, _ in cases}
    outs = {}
    for _ in range(repeat):
        for k, fn in cases:
            t, o = best_time(fn, 1)
            times[k].append(t)
            outs[k] = o
    best = {k: float(np.median(t)) for k, t in times.items()}
    for k, _ in cases:
        a, b = outs[k]
        e = np.hypot(a - ref_u, b - ref_v)
        rows[k] = (best[k] / n * 1e9, float(np.nanmax(e)), float(np.sqrt(np.nanmean(e * e))),
                   int(np.count_nonzero(~np.isfinite(e))))
    base_t, base_max = rows["cv2 default"][0], rows["cv2 default"][1]
    print(f"\n{name}: {n} points, max distortion correction "
          f"{float(np.hypot(ref_u - u, ref_v - v).max()):.2f} px")
    print(f"{'method':<20}{'ns/point':>10}{'time ×cv2':>11}{'max err px':>13}{'rms err px':>13}"
          f"{'cv2 max/max':>13}{'nan':>6}")
    for k, (t, mx, rms, nn) in rows.items():
        ratio = base_max / mx if mx > 0 else np.inf
        print(f"{k:<20}{t:>10.1f}{t / base_t:>11.2f}{mx:>13.3e}{rms:>13.3e}{ratio:>13.3g}{nn:>6}")
    _, _, ok, it = inv.undistort_pixels(u, v, params, SONY, "hybrid", model)
    print(f"hybrid: {int(ok.sum())} of {n} certified to 1e-10 px; points per Newton iteration count "
          f"{dict(enumerate(np.bincount(it).tolist()))}")
    return rows


def measure(n=300_000, repeat=5, seed=1) -> list[dict]:
    """Rows for benchmarks/all.py: per-point time of ours against cv2.undistortPoints."""
    out = []
    p = TABLE1.copy()
    p[IDX["k1"]] *= 3.0
    for name, params in (("Table 1", TABLE1), ("k1 = 3 × Table 1", p)):
        r = run(name, params, n, repeat, seed)
        cv, cv20 = r["cv2 default"], r["cv2 20 it"]
        for ours, base, label in (("ours hybrid", cv, "default"), ("ours hybrid", cv20, "20 iterations"),
                                  ("ours hybrid 2 thr", cv, "default"), ("ours inverse", cv, "default")):
            out.append({"work": f"undistort points, {ours[5:]} ({name}), per point",
                        "ours_s": r[ours][0] * 1e-9, "opencv_s": base[0] * 1e-9,
                        "note": f"cv2.undistortPoints {label}; max error ours {r[ours][1]:.1e} px, "
                                f"OpenCV {base[1]:.1e} px"})
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    print(f"OpenCV {cv2.__version__}, numpy {np.__version__}, {os.cpu_count()} cores")
    run("Table 1 (sony)", TABLE1, args.n, args.repeat, args.seed)
    p = TABLE1.copy()
    p[IDX["k1"]] *= 3.0
    run("strong: k1 = 3 × Table 1", p, args.n, args.repeat, args.seed)


if __name__ == "__main__":
    main()

"""Start-up and whole-command costs, cold (empty kernel cache: numba compiles) and warm
(kernels loaded from the on-disk cache), and image undistortion of a batch against
cv2.undistort.

* ``heikkila --help`` (imports neither numpy nor numba);
* the cost of the kernels alone in a fresh process: ``import numba`` and the first call
  of each kernel family (loaded from the cache, or compiled);
* ``heikkila run --force`` on the demo (sample_data/planar, 12 views) and each command
  of the cube pipeline (import-points, calibrate, correct-bias, fit-inverse, undistort);
* images: ``--images`` N rendered 768 × 576 views: our tables once (``remap_tables``)
  then ``cv2.remap`` per image, against ``cv2.undistort`` per image (which builds its
  maps every call), in this process, interleaved, medians.

Cold runs use a fresh ``NUMBA_CACHE_DIR``; warm runs reuse it.  Whole processes.

Run: python benchmarks/startup.py [--repeat 3] [--no-demo]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

KERNEL_PROBE = """
import os, sys, time
t0 = time.perf_counter()
import numpy as np
t1 = time.perf_counter()
import numba
t2 = time.perf_counter()
sys.path.insert(0, os.environ["HEIKKILA_PROBE_DIR"])
import trivial_kernel
trivial_kernel.add_one(1.0)  # numba's own first-call set-up, with a one-line kernel
t3 = time.perf_counter()
from heikkila_cli.model import inverse as inv
from heikkila_cli.model.camera import Sensor
from heikkila_cli.model.estimate import ViewData, refine
s = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
p = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])
t4 = time.perf_counter()
inv.undistort_pixels(np.ones(3), np.ones(3), p, s, "hybrid", inv.InverseModel(np.zeros(8), p, s))
t5 = time.perf_counter()
X = np.c_[np.mgrid[0:3, 0:3].reshape(2, -1).T * 20.0, np.zeros(9)]
uv = X[:, :2] * 0.9 + 300.0
refine([ViewData("a", np.arange(9), X, uv)], s, p, [(np.zeros(3), np.array([0, 0, 500.0]))], fixed={"k3"},
       max_iter=1)
t6 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t5 - t4, t6 - t5)
"""

TRIVIAL_KERNEL = """
import numba


@numba.njit(cache=True)
def add_one(x):
    return x + 1.0
"""


def _env(cache):
    e = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    e["NUMBA_CACHE_DIR"] = cache
    return e


def _time(args, cache, cwd=None) -> float:
    t = time.perf_counter()
    subprocess.run(args, check=True, env=_env(cache), cwd=cwd or REPO, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def _cold_warm(args, repeat, cwd=None) -> tuple[float, float]:
    cold, warm = [], []
    for _ in range(repeat):
        cache = tempfile.mkdtemp(prefix="heikkila-bench-numba-")
        try:
            cold.append(_time(args, cache, cwd))
            warm.append(_time(args, cache, cwd))
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    return statistics.median(cold), statistics.median(warm)


def kernels(repeat) -> list[dict]:
    """numba's own first-call set-up (a one-line cached kernel), then the first call of our
    undistortion and of LM's kernels (residuals + normal equations, Schur step), in fresh
    processes; cold with an empty cache, warm with the cache the cold run left."""
    out = {"cold": [], "warm": []}
    for _ in range(repeat):
        cache = tempfile.mkdtemp(prefix="heikkila-bench-numba-")
        try:
            with open(os.path.join(cache, "trivial_kernel.py"), "w") as fh:
                fh.write(TRIVIAL_KERNEL)
            env = dict(_env(cache), HEIKKILA_PROBE_DIR=cache)
            for k in ("cold", "warm"):
                p = subprocess.run([sys.executable, "-c", KERNEL_PROBE], check=True, env=env,
                                   capture_output=True, text=True)
                out[k].append([float(x) for x in p.stdout.split()])
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    med = {k: [statistics.median(c) for c in zip(*v)] for k, v in out.items()}
    return [{"work": f"kernels in a fresh process, {k}: numba's set-up, first call of undistort / of LM's kernels",
             "ours_s": med[k][2] + med[k][3] + med[k][4], "opencv_s": None,
             "note": f"{med[k][2]:.2f} (numba's first call, a one-line kernel) + {med[k][3]:.2f} + {med[k][4]:.2f} s; "
                     f"import numpy {med[k][0]:.2f} s, numba {med[k][1]:.2f} s"}
            for k in ("cold", "warm")]


def commands(repeat, demo=True) -> list[dict]:
    py = sys.executable
    rows = []
    t = statistics.median(_time([py, "-m", "heikkila_cli", "--help"], tempfile.gettempdir()) for _ in range(repeat))
    rows.append({"work": "heikkila --help", "ours_s": t, "opencv_s": None, "note": "numpy and numba not imported"})
    from heikkila_cli.cli.main import COMMANDS

    each = {name: statistics.median(_time([py, "-m", "heikkila_cli", name, "--help"], tempfile.gettempdir())
                                    for _ in range(repeat)) for name in COMMANDS}
    slowest = max(each, key=each.get)
    rows.append({"work": "heikkila COMMAND --help, the slowest command", "ours_s": each[slowest], "opencv_s": None,
                 "note": f"{slowest}; fastest {min(each.values()) * 1e3:.0f} ms ({len(each)} commands)"})
    with tempfile.TemporaryDirectory() as d:
        cam_cfg = os.path.join(REPO, "configs", "cameras", "sony.yaml")
        table = os.path.join(REPO, "sample_data", "cube", "cube_view.txt")
        pts = os.path.join(d, "pts.csv")
        with open(pts, "w") as fh:
            fh.write("u,v\n" + "".join(f"{u},{v}\n" for u in range(0, 768, 8) for v in range(0, 576, 8)))
        steps = [
            ("import-points", ["import-points", "--camera", cam_cfg, "--dot-radius", "3", table, "-o", f"{d}/obs.json"]),
            ("calibrate", ["calibrate", f"{d}/obs.json", "-o", f"{d}/cam_lm.json"]),
            ("correct-bias", ["correct-bias", f"{d}/obs.json", f"{d}/cam_lm.json", "-o", f"{d}/cam.json"]),
            ("fit-inverse", ["fit-inverse", f"{d}/cam.json", "-o", f"{d}/inv.json"]),
            ("undistort (6 912 points, hybrid)", ["undistort", f"{d}/cam.json", "--inverse", f"{d}/inv.json",
                                                  "--method", "hybrid", "--points", pts, "-o", f"{d}/out.csv"]),
        ]
        for name, args in steps:
            cold, warm = _cold_warm([py, "-m", "heikkila_cli", *args, "-q"], repeat)
            rows.append({"work": f"heikkila {name}, cube view", "ours_s": warm, "opencv_s": None,
                         "note": f"warm; cold (empty kernel cache) {cold:.2f} s"})
        if demo:
            args = [py, "-m", "heikkila_cli", "run", "--force", "--output-dir", f"{d}/demo", "-q"]
            cold, warm = _cold_warm(args, max(1, repeat // 2))
            rows.append({"work": "heikkila run (the demo: 12 views, all steps)", "ours_s": warm, "opencv_s": None,
                         "note": f"warm; cold (empty kernel cache) {cold:.2f} s"})
    return rows


def images(n=8, repeat=3) -> list[dict]:
    sys.path.insert(0, REPO)
    import cv2
    import numpy as np

    from heikkila_cli.opencv import opencv_parameters
    from heikkila_cli.model.camera import Sensor
    from heikkila_cli.model.remap import remap_tables, same_camera

    s = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
    p = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])
    imgs = [cv2.imread(os.path.join(REPO, "sample_data", "planar", f"view_{k:03d}.png"), cv2.IMREAD_UNCHANGED)
            for k in range(n)]
    K, d = opencv_parameters(p, s)
    remap_tables(p, s, same_camera(p, s))  # its kernel loaded (the kernel rows above time that)
    ours, theirs = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        mx, my = remap_tables(p, s, same_camera(p, s))
        a = [cv2.remap(im, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) for im in imgs]
        ours.append((time.perf_counter() - t) / n)
        t = time.perf_counter()
        b = [cv2.undistort(im, K, d) for im in imgs]
        theirs.append((time.perf_counter() - t) / n)
    diff = max(float(np.abs(x.astype(float) - y.astype(float))[20:-20, 20:-20].max()) for x, y in zip(a, b))
    return [{"work": f"undistort a batch of {n} images 768 × 576 (tables once, cv2.remap), per image",
             "ours_s": statistics.median(ours), "opencv_s": statistics.median(theirs),
             "note": f"cv2.undistort per image; largest grey-level difference inside the border {diff:.0f}"}]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-demo", action="store_true")
    args = ap.parse_args()
    for r in kernels(args.repeat) + commands(args.repeat, not args.no_demo) + images(repeat=args.repeat):
        extra = f", OpenCV {r['opencv_s']:.4f} s, ratio {r['ours_s'] / r['opencv_s']:.2f}" if r["opencv_s"] else ""
        print(f"{r['work']}: {r['ours_s']:.3f} s{extra}  ({r['note']})")


if __name__ == "__main__":
    main()

"""Peak memory of the point-table path: ``import-points`` of point tables, then
``calibrate`` of the observations artefact it writes, each as its own process.

The case: ``--points`` rows (default 10 M) split over ``--views`` planar views (default
10) of a square grid of dots, projected through the paper's Table 1 camera (the sony
config) with 0.05 px noise, written as ``X Y Z u v`` tables (Z = 0: the normals are
assumed).  Each command runs under ``/usr/bin/time -v``; its "Maximum resident set size"
is its peak memory.  Prints the machine and the date, one line per command (peak RSS, wall
time, bytes in and out) and the check of issue 31: ``calibrate`` of 10 M points under
``LIMIT_GB``.

Run: python benchmarks/memory.py [--points 10000000] [--views 10] [--keep DIR]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(REPO, "tests"))
sys.path.insert(0, REPO)

LIMIT_GB = 4.0  # issue 31: calibrate of a 10 M-point table under 4 GB
CHUNK_ROWS = 200_000  # rows formatted at a time while writing the tables


def build_case(d: str, n_points: int, n_views: int, seed: int = 1) -> list[str]:
    """Point tables ``view000.txt`` … in ``d``; their paths."""
    from synthetic import SONY, TABLE1, planar_poses

    from heikkila_cli.model.camera import project

    rng = np.random.default_rng(seed)
    poses = planar_poses(n_views, seed)
    per_view = np.full(n_views, n_points // n_views)
    per_view[: n_points % n_views] += 1
    paths = []
    for k, ((rvec, t), n) in enumerate(zip(poses, per_view)):
        side = int(np.ceil(np.sqrt(n)))
        i = np.arange(n)
        # the 11 × 8 grid's board (200 × 140 mm, centred near the origin), sampled densely
        X = np.column_stack([i % side * (200.0 / side) - 100.0, i // side * (140.0 / side) - 70.0, np.zeros(n)])
        uv = project(X, rvec, t, TABLE1, SONY) + rng.normal(0.0, 0.05, (n, 2))
        path = os.path.join(d, f"view{k:03d}.txt")
        with open(path, "w") as fh:
            for a in range(0, n, CHUNK_ROWS):
                b = min(a + CHUNK_ROWS, n)
                np.savetxt(fh, np.column_stack([X[a:b], uv[a:b]]), fmt="%.6f %.6f %g %.6f %.6f")
        paths.append(path)
    return paths


def peak_rss(argv: list[str], cwd: str) -> tuple[float, float]:
    """(peak resident set size in GB, wall seconds) of a command; exits on its failure."""
    t0 = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-v", *argv], cwd=cwd, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", "")))
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"{' '.join(argv)}: exit {p.returncode}\n{p.stderr[-3000:]}")
    kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1))
    return kb * 1024 / 1e9, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=10_000_000, help="rows in all (default 10 M)")
    ap.add_argument("--views", type=int, default=10, help="tables (views) they are split over")
    ap.add_argument("--keep", metavar="DIR", help="build the case in DIR and keep it (default: a temporary directory)")
    args = ap.parse_args()
    d = args.keep or tempfile.mkdtemp(prefix="heikkila-memory-")
    os.makedirs(d, exist_ok=True)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; Python {platform.python_version()}, "
          f"numpy {np.__version__}; {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    try:
        t0 = time.perf_counter()
        tables = build_case(d, args.points, args.views)
        size = sum(os.path.getsize(t) for t in tables)
        print(f"case: {args.points} points in {args.views} tables, {size / 1e9:.2f} GB of text "
              f"(built in {time.perf_counter() - t0:.0f} s)")
        py = [sys.executable, "-m", "heikkila_cli"]
        camera = os.path.join(REPO, "configs", "cameras", "sony.yaml")
        steps = [
            ("import-points", [*py, "import-points", "-q", "--camera", camera, *tables, "-o", "obs.json"], size),
            ("calibrate", [*py, "calibrate", "-q", "obs.json", "-o", "camera.json"], None),
        ]
        peaks = {}
        for name, argv, size_in in steps:
            size_in = size_in if size_in is not None else os.path.getsize(os.path.join(d, "obs.json"))
            gb, wall = peak_rss(argv, d)
            peaks[name] = gb
            print(f"{name:14s} peak RSS {gb:6.2f} GB  ({gb * 1e9 / size_in:4.1f}× its input of "
                  f"{size_in / 1e9:.2f} GB)  wall {wall:6.1f} s")
        ok = peaks["calibrate"] < LIMIT_GB
        print(f"calibrate of {args.points} points: {peaks['calibrate']:.2f} GB "
              f"{'<' if ok else '≥'} {LIMIT_GB:g} GB limit: {'PASS' if ok else 'FAIL'}"
              + ("" if args.points >= 10_000_000 else " (the limit is stated for 10 M points)"))
    finally:
        if not args.keep:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()

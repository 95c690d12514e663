"""Whole process: ``heikkila undistort`` on a CSV of N (default 1 000 000) points against a
script doing the same with numpy and OpenCV (np.loadtxt → cv2.undistortPoints → np.savetxt).

Both read the same ``id,u,v`` table (uniform random measured pixels, the Table 1 "sony"
camera) and write a table of the same columns with ``%.15g``; both are timed as whole
processes (interpreter start-up and imports included), interleaved, ``--repeat`` times;
the figures are medians.  Ours runs ``--method inverse`` (with a fitted inverse-model
artefact) and ``--method hybrid`` (certified to 1e-10 px).

Run: python benchmarks/undistort_cli.py [--n 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from heikkila_cli.artefacts import camera_to_dict, write_artefact  # noqa: E402
from heikkila_cli.model.camera import Sensor  # noqa: E402

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
TABLE1 = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])

OPENCV_SCRIPT = """
import sys
import numpy as np, cv2
K = np.array([[{fx!r}, 0, {cx!r}], [0, {fy!r}, {cy!r}], [0, 0, 1]])
d = np.array({d!r})
t = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)
o = cv2.undistortPoints(t[:, 1:3].reshape(-1, 1, 2), K, d, P=K).reshape(-1, 2)
np.savetxt(sys.argv[2], np.column_stack([t[:, 0], o]), fmt="%.15g", delimiter=",", header="id,u,v", comments="")
"""


def _env():
    e = dict(os.environ)
    e["PYTHONPATH"] = REPO + os.pathsep + e.get("PYTHONPATH", "")
    return e


def _run(args) -> float:
    t = time.perf_counter()
    subprocess.run(args, check=True, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def measure(n: int = 1_000_000, repeat: int = 3, seed: int = 1) -> list[dict]:
    from heikkila_cli.opencv import opencv_parameters

    with tempfile.TemporaryDirectory() as d:
        rng = np.random.default_rng(seed)
        u = rng.uniform(-0.5, SONY.width - 0.5, n)
        v = rng.uniform(-0.5, SONY.height - 0.5, n)
        pts = os.path.join(d, "pts.csv")
        np.savetxt(pts, np.column_stack([np.arange(n), u, v]), fmt=["%d", "%.12g", "%.12g"], delimiter=",",
                   header="id,u,v", comments="")
        cam = os.path.join(d, "camera.json")
        write_artefact(cam, camera_to_dict(SONY, TABLE1))
        inv = os.path.join(d, "inverse.json")
        py = sys.executable
        subprocess.run([py, "-m", "heikkila_cli", "fit-inverse", cam, "-o", inv, "-q"], check=True, env=_env())
        K, dist = opencv_parameters(TABLE1, SONY)
        script = os.path.join(d, "ocv.py")
        with open(script, "w") as fh:
            fh.write(OPENCV_SCRIPT.format(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], d=dist.tolist()))
        cases = {
            "opencv": [py, script, pts, os.path.join(d, "o_cv.csv")],
            "inverse": [py, "-m", "heikkila_cli", "undistort", cam, "--inverse", inv, "--method", "inverse",
                        "--points", pts, "-o", os.path.join(d, "o_inv.csv"), "-q", "--jobs", "1"],
            "hybrid": [py, "-m", "heikkila_cli", "undistort", cam, "--inverse", inv, "--method", "hybrid",
                       "--points", pts, "-o", os.path.join(d, "o_hyb.csv"), "-q", "--jobs", "1"],
        }
        _run(cases["hybrid"])  # compile the kernels once (the cache is warm from here on)
        times: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(repeat):
            for k, args in cases.items():
                times[k].append(_run(args))
        ref = np.loadtxt(os.path.join(d, "o_cv.csv"), delimiter=",", skiprows=1)
        rows = []
        for k in ("inverse", "hybrid"):
            ours = np.loadtxt(os.path.join(d, f"o_{k[:3]}.csv"), delimiter=",", skiprows=1)
            err = float(np.hypot(ours[:, 1] - ref[:, 1], ours[:, 2] - ref[:, 2]).max())
            rows.append({
                "work": f"undistort {n} points CSV → CSV, whole process, --method {k}",
                "ours_s": statistics.median(times[k]), "opencv_s": statistics.median(times["opencv"]),
                "note": f"max |ours − OpenCV default| {err:.2g} px",
            })
        return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    for r in measure(args.n, args.repeat):
        print(f"{r['work']}: ours {r['ours_s']:.2f} s, numpy + OpenCV script {r['opencv_s']:.2f} s, "
              f"ratio {r['ours_s'] / r['opencv_s']:.2f}  ({r['note']})")


if __name__ == "__main__":
    main()

"""Start-up and whole-command costs, each a whole process: wall time and CPU time (user +
system, from ``os.wait4``), and image undistortion of a batch against cv2.undistort.

The kernels are compiled ahead of time (``pip install .``), so a process' first call costs
what its second does: there is no cold/warm distinction left to measure, only start-up.

* ``heikkila --help`` (imports neither numpy nor the kernels) and the slowest
  ``heikkila COMMAND --help``;
* ``heikkila undistort`` of 2 points (CSV → CSV) against a cv2 script doing the same (read
  the CSV with numpy, ``cv2.undistortPoints``, write the CSV): CPU ratio;
* each command of the cube pipeline (import-points, a one-view calibrate, correct-bias,
  fit-inverse, undistort of 6 912 points);
* ``heikkila run`` on the demo (sample_data/planar, 12 views): the first run into an empty
  directory and then ``run --force``;
* images: ``--images`` N rendered 768 × 576 views: our tables once (``remap_tables``) then
  ``cv2.remap`` per image, against ``cv2.undistort`` per image (which builds its maps every
  call), in this process, interleaved, medians.

Run: python benchmarks/startup.py [--repeat 5] [--no-demo]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

CV2_SCRIPT = """
import sys
import cv2
import numpy as np
pts = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1, ndmin=2)
K = np.array([[1346.3, 0.0, 367.6], [0.0, 1341.0, 305.9], [0.0, 0.0, 1.0]])
d = np.array([-0.21, 0.36, -0.0011, -0.0005, 0.0])
out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, d, P=K).reshape(-1, 2)
np.savetxt(sys.argv[2], out, delimiter=",", header="u,v", comments="", fmt="%.17g")
"""


def _env():
    return dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _run(args, cwd=None, env=None) -> tuple[float, float]:
    """(wall, CPU) seconds of one whole process (the CPU of its user and system time, from
    os.wait4; ``env`` default: this environment with the repository on PYTHONPATH)."""
    t = time.perf_counter()
    p = subprocess.Popen(args, env=env or _env(), cwd=cwd or REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    err = p.stderr.read().decode()
    p.stderr.close()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, args))}: exit {p.returncode}\n{err}")
    return wall, ru.ru_utime + ru.ru_stime


def _median(args, repeat, cwd=None) -> tuple[float, float]:
    runs = [_run(args, cwd) for _ in range(repeat)]
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def row(work, wall, cpu, peer_cpu=None, note=""):
    return {"work": work, "wall_s": wall, "cpu_s": cpu, "peer_cpu_s": peer_cpu, "note": note}


def commands(repeat, demo=True) -> list[dict]:
    py = sys.executable
    rows = []
    tmp = tempfile.gettempdir()
    rows.append(row("heikkila --help", *_median([py, "-m", "heikkila_cli", "--help"], repeat, tmp),
                    note="numpy and the kernels not imported"))
    from heikkila_cli.cli.main import COMMANDS

    each = {name: _median([py, "-m", "heikkila_cli", name, "--help"], repeat, tmp) for name in COMMANDS}
    slowest = max(each, key=lambda k: each[k][0])
    rows.append(row("heikkila COMMAND --help, the slowest command", *each[slowest],
                    note=f"{slowest}; fastest {min(v[0] for v in each.values()) * 1e3:.0f} ms ({len(each)} commands)"))
    with tempfile.TemporaryDirectory() as d:
        cam_cfg = os.path.join(REPO, "configs", "cameras", "sony.yaml")
        table = os.path.join(REPO, "sample_data", "cube", "cube_view.txt")
        pts = os.path.join(d, "pts.csv")
        with open(pts, "w") as fh:
            fh.write("u,v\n" + "".join(f"{u},{v}\n" for u in range(0, 768, 8) for v in range(0, 576, 8)))
        two = os.path.join(d, "two.csv")
        with open(two, "w") as fh:
            fh.write("u,v\n100,200\n300,400\n")
        script = os.path.join(d, "cv2_undistort.py")
        with open(script, "w") as fh:
            fh.write(CV2_SCRIPT)
        steps = [
            ("import-points", ["import-points", "--camera", cam_cfg, "--dot-radius", "3", table, "-o", f"{d}/obs.json"]),
            ("calibrate (one view)", ["calibrate", f"{d}/obs.json", "-o", f"{d}/cam_lm.json"]),
            ("correct-bias", ["correct-bias", f"{d}/obs.json", f"{d}/cam_lm.json", "-o", f"{d}/cam.json"]),
            ("fit-inverse", ["fit-inverse", f"{d}/cam.json", "-o", f"{d}/inv.json"]),
            ("undistort (6 912 points, hybrid)", ["undistort", f"{d}/cam.json", "--inverse", f"{d}/inv.json",
                                                  "--method", "hybrid", "--points", pts, "-o", f"{d}/out.csv"]),
        ]
        for name, args in steps:
            rows.append(row(f"heikkila {name}, cube view", *_median([py, "-m", "heikkila_cli", *args, "-q"], repeat)))
        ours = _median([py, "-m", "heikkila_cli", "undistort", f"{d}/cam.json", "--points", two, "-o",
                        f"{d}/two_out.csv", "-q"], repeat)
        theirs = _median([py, script, two, f"{d}/two_cv2.csv"], repeat)
        rows.append(row("heikkila undistort of 2 points, CSV to CSV", *ours, theirs[1],
                        note=f"a cv2 script (numpy CSV, cv2.undistortPoints): wall {theirs[0]:.3f} s"))
        if demo:
            n = max(1, repeat // 2)
            first, again = [], []
            for k in range(n):
                out = f"{d}/demo{k}"
                first.append(_run([py, "-m", "heikkila_cli", "run", "--output-dir", out, "-q"]))
                again.append(_run([py, "-m", "heikkila_cli", "run", "--force", "--output-dir", out, "-q"]))
            f = (statistics.median(r[0] for r in first), statistics.median(r[1] for r in first))
            a = (statistics.median(r[0] for r in again), statistics.median(r[1] for r in again))
            rows.append(row("heikkila run (the demo: 12 views, all steps), first run", *f))
            rows.append(row("heikkila run --force (the demo again)", *a,
                            note=f"first run's CPU - this {f[1] - a[1]:+.2f} s"))
    return rows


def images(n=8, repeat=3) -> list[dict]:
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
    remap_tables(p, s, same_camera(p, s))  # first call outside the timing (allocations, OpenCV's threads)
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
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-demo", action="store_true")
    args = ap.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f}; medians of {args.repeat} runs (the demo {max(1, args.repeat // 2)})")
    for r in commands(args.repeat, not args.no_demo):
        extra = f", peer CPU {r['peer_cpu_s']:.3f} s, CPU ratio {r['cpu_s'] / r['peer_cpu_s']:.2f}" if r["peer_cpu_s"] else ""
        note = f"  ({r['note']})" if r["note"] else ""
        print(f"{r['work']}: wall {r['wall_s']:.3f} s, CPU {r['cpu_s']:.3f} s{extra}{note}")
    for r in images(repeat=args.repeat):
        print(f"{r['work']}: {r['ours_s']:.4f} s, OpenCV {r['opencv_s']:.4f} s, ratio "
              f"{r['ours_s'] / r['opencv_s']:.2f}  ({r['note']})")


if __name__ == "__main__":
    main()

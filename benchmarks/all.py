"""Every speed benchmark, one table of ratios (ours / OpenCV: below 1 is faster than OpenCV).

Runs, each side by side with its OpenCV equivalent on the same data:
``undistort.py`` (points, per point), ``undistort_cli.py`` (1 M points CSV → CSV, whole
process), ``calibrate.py`` (per call at 20, 200, 1000 views; whole process at 1000 views;
artefact I/O), ``detect.py`` (5-megapixel rendered images; the 640 × 480 sets, rendered and
real; per image), ``startup.py`` (``--help``, each command's whole process, wall and CPU, the
demo, images).  Prints the machine
and the date first, and a Markdown table (the README's speed tables come from it).

The accuracy benchmarks (``bias.py``, ``real.py``) print their own tables; ``--accuracy``
runs them after this one.

Run: python benchmarks/all.py [--quick] [--accuracy] [--skip detect]
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))


def machine() -> str:
    import Cython
    import cv2
    import numpy as np

    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        load = " load %.1f %.1f %.1f" % os.getloadavg()
    except OSError:
        load = ""
    return (f"{cpu}, {os.cpu_count()} cores;{load}; Python {platform.python_version()}, numpy {np.__version__}, "
            f"kernels compiled with Cython {Cython.__version__}, OpenCV {cv2.__version__}; "
            f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")


def _detect_rows(n_views, repeat, n_views_640=10) -> list[dict]:
    import numpy as np

    import detect

    times, found, errs, (dmin, dmax) = detect.speed(n_views, repeat)
    ours = float(np.mean(times["ours"]))
    rows = []
    for name in times:
        if name == "ours":
            continue
        rows.append({"work": f"detect, {n_views} rendered views 2448 × 2048 (dots {dmin:.0f}–{dmax:.0f} px), per image",
                     "ours_s": ours, "opencv_s": float(np.mean(times[name])),
                     "note": f"findCirclesGrid ({name}); found ours {found['ours']}/{n_views}, "
                             f"OpenCV {found[name]}/{n_views}; centre RMS ours {detect.centre_rms(errs['ours']):.4f} px"})
    for name, n, t_ours, t_cv, f_ours, f_cv, rms in detect.speed_640(n_views_640, repeat):  # rendered and real
        rows.append({"work": f"detect, {name} (640 × 480, {n} views), per image", "ours_s": t_ours / n,
                     "opencv_s": t_cv / n, "note": f"findCirclesGrid default; found ours {f_ours}/{n}, OpenCV "
                                                   f"{f_cv}/{n}" + (f"; centre RMS {rms:.4f} px" if rms == rms else "")})
    return rows


def _startup_rows(rows) -> list[dict]:
    """startup.commands' rows in this table's columns: CPU against the peer's CPU where there is
    a peer, else the wall time."""
    out = []
    for r in rows:
        if r["peer_cpu_s"]:
            out.append({"work": r["work"] + ", CPU of the whole process", "ours_s": r["cpu_s"],
                        "opencv_s": r["peer_cpu_s"], "note": r["note"]})
        else:
            out.append({"work": r["work"], "ours_s": r["wall_s"], "opencv_s": None,
                        "note": f"wall; CPU {r['cpu_s']:.3f} s" + (f"; {r['note']}" if r["note"] else "")})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and smaller sets (a smoke run)")
    ap.add_argument("--accuracy", action="store_true", help="also run bias.py and real.py")
    ap.add_argument("--skip", action="append", default=[], metavar="GROUP",
                    help="leave out a group (undistort points, undistort CLI, calibrate, detect, start-up); repeatable")
    args = ap.parse_args()
    rep = 1 if args.quick else 3
    import calibrate
    import startup
    import undistort
    import undistort_cli

    print(machine())
    groups = [
        ("undistort points", lambda: undistort.measure(100_000 if args.quick else 300_000, 3 if args.quick else 7)),
        ("undistort CLI", lambda: undistort_cli.measure(200_000 if args.quick else 1_000_000, rep)),
        ("calibrate", lambda: [calibrate.per_call(n, rep if args.quick else 5) for n in (20, 200, 1000)]
         + calibrate.whole_process(200 if args.quick else 1000, rep)),
        ("detect", lambda: _detect_rows(2 if args.quick else 6, rep, 3 if args.quick else 10)),
        ("start-up", lambda: _startup_rows(startup.commands(rep, demo=not args.quick)) + startup.images(8, rep)),
    ]
    rows = []
    for name, fn in groups:
        if name in args.skip:
            continue
        print(f"running {name} …", file=sys.stderr, flush=True)
        try:
            with contextlib.redirect_stdout(sys.stderr):  # the scripts' own tables: details
                rows += fn()
        except Exception as exc:  # a benchmark that cannot run here is reported, not fatal
            rows.append({"work": name, "ours_s": float("nan"), "opencv_s": None, "note": f"not run: {exc}"})
    print()
    print("| work | heikkila | OpenCV equivalent | ratio | notes |")
    print("|---|---|---|---|---|")
    for r in rows:
        cv = r.get("opencv_s")
        ratio = r.get("ratio") or (r["ours_s"] / cv if cv else None)
        print(f"| {r['work']} | {_t(r['ours_s'])} | {_t(cv) if cv else '—'} | "
              f"{f'{ratio:.2f}' if ratio else '—'} | {r.get('note', '')} |")
    if args.accuracy:
        for script in ("bias.py", "real.py"):
            path = os.path.join(HERE, script)
            if os.path.exists(path):
                print(f"\n## {script}\n", flush=True)
                subprocess.run([sys.executable, path], check=False)


def _t(s: float) -> str:
    if s != s:
        return "—"
    if s < 1e-6:
        return f"{s * 1e9:.0f} ns"
    if s < 1e-3:
        return f"{s * 1e6:.0f} µs"
    if s < 1.0:
        return f"{s * 1e3:.1f} ms"
    return f"{s:.2f} s"


if __name__ == "__main__":
    main()

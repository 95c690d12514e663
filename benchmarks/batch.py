"""A batch of cameras: ``heikkila run --jobs 2`` against the same batch on a 2-worker Dask
cluster on this machine (``--scheduler``, and with ``--ship-inputs``), and what the cluster
costs per camera and per task.

The batch (default 24 cameras): each camera is 4 of the 12 rendered views of
sample_data/planar (views k … k+3), so every camera detects, calibrates, corrects the bias
and fits the inverse; ``--kind cube`` uses the point-table cube camera instead (no
images: the per-camera overhead shows more). The cluster is a ``dask scheduler`` and two
``dask worker --nthreads 1`` processes on 127.0.0.1, warmed by one untimed run (as a
long-lived cluster is).

Printed:

* whole commands (fresh processes, ``--force``, alternating, median of ``--repeat``):
  local ``--jobs 2``, cluster, cluster ``--ship-inputs``; the ratios to local;
* in this process, warm on both sides (a process pool of 2 whose workers have imported
  everything, against the warm cluster), ``--force``: the overhead ratio without
  start-up costs;
* in this process, every step cached (so what is left is the machinery): seconds per
  camera of the local loop (``run_camera``) and of ``cluster.run_cameras`` with one camera
  in flight (latency) and with the default window (throughput) — the difference is the
  per-camera scheduling overhead;
* Dask alone: a no-op task's round trip, and 1000 no-op tasks' throughput;
* shipping: a camera's input bytes and the time to scatter them.

Run: python benchmarks/batch.py [--cameras 24] [--repeat 3] [--kind images|cube]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

DASK = os.path.join(os.path.dirname(sys.executable), "dask")


def write_batch(d: str, n: int, kind: str) -> str:
    r = REPO
    lines = ["output_dir: out", "cameras:"]
    for k in range(n):
        if kind == "cube":
            lines.append(f"  - {{name: cam{k:03d}, camera: {r}/configs/cameras/sony.yaml, "
                         f"point_tables: {r}/sample_data/cube/cube_view.txt, import_points: {{dot_radius_mm: 3.0}}}}")
        else:
            views = ", ".join(f'"{r}/sample_data/planar/view_{(k + i) % 12:03d}.png"' for i in range(4))
            lines.append(f"  - {{name: cam{k:03d}, camera: {r}/configs/cameras/sony.yaml, "
                         f"target: {r}/configs/targets/circles_11x8.yaml, images: [{views}]}}")
    p = os.path.join(d, "batch.yaml")
    with open(p, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return p


def env() -> dict:
    e = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    e.pop("HEIKKILA_DEBUG", None)
    return e


def start_cluster(d: str, workers: int):
    log = open(os.path.join(d, "cluster.log"), "w")
    f = os.path.join(d, "scheduler.json")
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", f], cwd=d, env=env(), stdout=log, stderr=subprocess.STDOUT)]
    while not os.path.exists(f):
        time.sleep(0.1)
    time.sleep(0.2)
    with open(f) as fh:
        address = json.load(fh)["address"]
    for i in range(workers):
        procs.append(subprocess.Popen([DASK, "worker", address, "--name", f"w{i}", "--nthreads", "1",
                                       "--no-dashboard", "--host", "127.0.0.1"], cwd=d, env=env(),
                                      stdout=log, stderr=subprocess.STDOUT))
    return address, procs


def heikkila_run(cfg: str, out: str, *flags) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "heikkila_cli", "run", cfg, "--output-dir", out, "-q", *flags],
                          cwd=REPO, env=env(), capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"heikkila run {' '.join(flags)} failed: {proc.stderr}")
    return dt


def files(d: str) -> dict:
    """sha256 of every file of a run directory."""
    import hashlib

    out = {}
    for root, _, names in os.walk(d):
        for n in names:
            with open(os.path.join(root, n), "rb") as fh:
                out[os.path.relpath(os.path.join(root, n), d)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def _noop(x):
    return x


def _run_one(job, force):
    """``run``'s per-camera work (cli.run._run_one) without printing the steps' warnings."""
    from heikkila_cli.pipeline import camera_summary, run_camera

    return run_camera(job, force=force), camera_summary(job)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cameras", type=int, default=24)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--kind", choices=["images", "cube"], default="images")
    args = ap.parse_args()
    os.chdir(REPO)
    import distributed

    from heikkila_cli import cluster
    from heikkila_cli.pipeline import load_pipeline_config, stored_digests

    d = tempfile.mkdtemp(prefix="heikkila-batch-")
    address, procs = start_cluster(d, 2)
    try:
        cfg = write_batch(d, args.cameras, args.kind)
        client = distributed.Client(address)
        client.wait_for_workers(2)
        print(f"batch: {args.cameras} cameras ({args.kind}); cluster: scheduler + 2 workers × 1 thread on 127.0.0.1; "
              f"load average {os.getloadavg()[0]:.1f} at start")
        heikkila_run(cfg, os.path.join(d, "warm"), "--scheduler", address)  # workers import, load kernels
        modes = {"local --jobs 2": ("--jobs", "2"), "cluster": ("--scheduler", address),
                 "cluster --ship-inputs": ("--scheduler", address, "--ship-inputs")}
        times = {m: [] for m in modes}
        out = os.path.join(d, "out")  # one output path: artefacts record it
        digests = {}
        for r in range(args.repeat):
            for m, flags in modes.items():
                times[m].append(heikkila_run(cfg, out, "--force", *flags))
                digests.setdefault(m, files(out))
        identical = all(v == digests["local --jobs 2"] for v in digests.values())
        base = statistics.median(times["local --jobs 2"])
        print("\nwhole command, --force, median of", args.repeat, "(s):")
        for m in modes:
            t = statistics.median(times[m])
            print(f"  {m:<24} {t:7.2f}   ratio to local {t / base:5.2f}   per camera {t / args.cameras:.3f}")
        print(f"  artefacts, caches and summary.json byte-identical in the three modes: {identical}")

        # ---- in this process, warm workers on both sides, --force: the overhead ratio
        jobs = load_pipeline_config(cfg, out).cameras
        from heikkila_cli.processes import process_pool

        for job in jobs:
            job.options["detect"].setdefault("jobs", 1)  # as run --jobs 2 does
        warm = {"local pool of 2": [], "cluster": []}
        with process_pool(2) as pool:
            list(pool.map(_run_one, jobs[:2], [True] * 2))  # the pool's workers import
            for r in range(args.repeat):
                t0 = time.perf_counter()
                list(pool.map(_run_one, jobs, [True] * len(jobs)))
                warm["local pool of 2"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                cluster.run_cameras(client, jobs, force=True)
                warm["cluster"].append(time.perf_counter() - t0)
        base = statistics.median(warm["local pool of 2"])
        print("\nin this process, warm workers, --force, median of", args.repeat, "(s):")
        for m, t in warm.items():
            t = statistics.median(t)
            print(f"  {m:<24} {t:7.2f}   ratio to local {t / base:5.2f}   per camera {t / args.cameras:.3f}")

        # ---- in this process, all steps cached: the machinery alone
        samples = []
        for _ in range(args.repeat + 1):  # the first imports what the steps need
            t0 = time.perf_counter()
            for job in jobs:
                _run_one(job, False)
            samples.append((time.perf_counter() - t0) / len(jobs))
        local = statistics.median(samples[1:])
        per = {}
        for label, window in (("one in flight", 1), ("default window", None)):
            samples = []
            for _ in range(args.repeat + 1):
                t0 = time.perf_counter()
                res = cluster.run_cameras(client, jobs, window=window)
                samples.append((time.perf_counter() - t0) / len(jobs))
                assert all(o.error is None and all(s.status == "cached" for s in o.steps) for o, _ in res)
            per[label] = statistics.median(samples[1:])
        print("\nper camera, every step cached (ms), in this process:")
        print(f"  local run_camera + summary        {1e3 * local:7.2f}")
        for label, t in per.items():
            print(f"  cluster, {label:<24} {1e3 * t:7.2f}   overhead over local {1e3 * (t - local):+7.2f}")

        # ---- Dask alone
        n = 50
        t0 = time.perf_counter()
        for i in range(n):
            client.submit(_noop, i, pure=False).result()
        rtt = (time.perf_counter() - t0) / n
        n = 1000
        t0 = time.perf_counter()
        client.gather(client.map(_noop, range(n), pure=False))
        thr = (time.perf_counter() - t0) / n
        print("\nDask alone, a no-op task (ms):")
        print(f"  round trip, one at a time   {1e3 * rtt:7.2f}")
        print(f"  {n} at once, per task      {1e3 * thr:7.2f}")

        # ---- shipping one camera's inputs
        job = jobs[0]
        stored = stored_digests(job)
        samples = []
        nbytes = 0
        for _ in range(max(3, args.repeat)):
            t0 = time.perf_counter()
            shipped = cluster._ship(client, job, stored)
            distributed.wait([f for f in shipped.values() if isinstance(f, distributed.Future)])
            samples.append(time.perf_counter() - t0)
            nbytes = sum(os.path.getsize(p) for p in shipped)
            del shipped
        t = statistics.median(samples)
        print(f"\nshipping a camera's inputs (+ its stored artefacts): {nbytes / 1e6:.2f} MB in {1e3 * t:.1f} ms "
              f"({nbytes / 1e6 / t:.0f} MB/s, loopback)")
        print(f"load average {os.getloadavg()[0]:.1f} at the end")
        client.close()
    finally:
        for p in procs[::-1]:
            p.kill()
            p.wait()
        shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()

"""Interrupted runs: SIGINT/SIGTERM at random (seeded) moments leave every existing
artefact intact and no partial or temporary file behind."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import yaml
from cli_util import REPO, snapshot

CAMERA = os.path.join(REPO, "configs", "cameras", "sony.yaml")
CUBE = os.path.join(REPO, "sample_data", "cube", "cube_view.txt")


def _start(args, cwd):
    env = dict(os.environ, PYTHONPATH=REPO)
    return subprocess.Popen([sys.executable, "-m", "heikkila_cli", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _no_temporary_files(directory):
    for root, _, files in os.walk(directory):
        for f in files:
            assert not f.endswith(".tmp"), os.path.join(root, f)


def _kill_at_random_moments(args, cwd, watched, n, seed, full_time):
    rng = np.random.default_rng(seed)
    before = snapshot(watched)
    for k in range(n):
        delay = rng.uniform(0.05, full_time)
        sig = (signal.SIGINT, signal.SIGTERM)[k % 2]
        proc = _start(args, cwd)
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, err
        assert proc.returncode in (0, 130, 143, -sig), (proc.returncode, err)
        _no_temporary_files(watched)
        after = snapshot(watched)
        # the outputs are deterministic: whatever finished before the signal rewrote the
        # same bytes, and nothing else changed
        changed = [f for f in before if after.get(f) != before[f]]
        assert not changed, changed
        extra = set(after) - set(before)
        assert not extra, extra


def test_interrupted_run_keeps_artefacts(tmp_path):
    cfg = tmp_path / "cube.yaml"
    cfg.write_text(yaml.safe_dump({
        "output_dir": str(tmp_path / "out"), "camera": CAMERA, "point_tables": [CUBE],
        "import_points": {"dot_radius_mm": 3.0},
    }))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "heikkila_cli", "run", str(cfg), "-q"], env=dict(os.environ, PYTHONPATH=REPO),
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    full = time.perf_counter() - t0
    _kill_at_random_moments(["run", cfg, "--force", "-q"], tmp_path, tmp_path / "out", n=6, seed=7, full_time=full)


def test_interrupted_detect_keeps_artefact(tmp_path):
    synth = subprocess.run(
        [sys.executable, "-m", "heikkila_cli", "synth", "--camera", CAMERA, "--target",
         os.path.join(REPO, "configs", "targets", "circles_11x8.yaml"), "--views", "8", "--seed", "3",
         "--tilt-max", "40", "-o", str(tmp_path / "img"), "-q"],
        env=dict(os.environ, PYTHONPATH=REPO), capture_output=True, text=True)
    assert synth.returncode == 0, synth.stderr
    images = sorted(str(p) for p in (tmp_path / "img").glob("*.png"))
    out = tmp_path / "obs" / "obs.json"
    out.parent.mkdir()
    args = ["detect", "--target", os.path.join(REPO, "configs", "targets", "circles_11x8.yaml"), "--camera", CAMERA,
            *images, "-o", out, "-q", "--jobs", "2"]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "heikkila_cli", *map(str, args)], env=dict(os.environ, PYTHONPATH=REPO),
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    full = time.perf_counter() - t0
    _kill_at_random_moments(args, tmp_path, out.parent, n=6, seed=11, full_time=full)

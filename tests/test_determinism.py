"""Determinism across processes: --jobs 1 and --jobs 4 give byte-identical artefacts."""

import os

import yaml
from cli_util import REPO, run_cli, snapshot

SONY = os.path.join(REPO, "configs", "cameras", "sony.yaml")
TARGET = os.path.join(REPO, "configs", "targets", "circles_11x8.yaml")
PLANAR = os.path.join(REPO, "sample_data", "planar")
CUBE = os.path.join(REPO, "sample_data", "cube", "cube_view.txt")


def test_detect_jobs_1_and_4_identical(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    images = sorted(os.path.join(PLANAR, f) for f in os.listdir(PLANAR) if f.endswith(".png"))[:6]
    assert run_cli("detect", "--target", TARGET, "--camera", SONY, *images, "-o", a, "--jobs", "1", "-q").returncode == 0
    assert run_cli("detect", "--target", TARGET, "--camera", SONY, *images, "-o", b, "--jobs", "4", "-q").returncode == 0
    assert a.read_bytes() == b.read_bytes()


def test_batch_run_jobs_1_and_4_identical(tmp_path):
    images = sorted(os.path.join(PLANAR, f) for f in os.listdir(PLANAR) if f.endswith(".png"))
    cfg = tmp_path / "batch.yaml"
    cfg.write_text(yaml.safe_dump({
        "output_dir": str(tmp_path / "out"),
        "defaults": {"import_points": {"dot_radius_mm": 3.0}},
        "cameras": [
            {"name": "planar", "camera": SONY, "target": TARGET, "images": images[:8]},
            {"name": "cube", "camera": SONY, "point_tables": [CUBE]},
            {"name": "cube-ellipse", "camera": SONY, "point_tables": [CUBE], "correct_bias": {"model": "ellipse"}},
        ],
    }))
    snaps = []
    for jobs in (1, 4):
        p = run_cli("run", cfg, "--jobs", str(jobs), "--force", "-q")
        assert p.returncode == 0, p.stderr
        snaps.append(snapshot(tmp_path / "out"))
    assert snaps[0] == snaps[1]

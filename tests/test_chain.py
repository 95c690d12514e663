"""The whole chain on rendered images: synth → detect → calibrate (steps 1–2, no bias
correction) recovers the camera that rendered them."""

from __future__ import annotations

import json
import os

import pytest

from cli_util import REPO, run_cli

CAMERA = os.path.join(REPO, "configs", "cameras", "sony.yaml")
TARGET = os.path.join(REPO, "configs", "targets", "circles_11x8.yaml")
INTRINSICS = os.path.join(REPO, "configs", "synth", "sony_table1.yaml")
TRUE = {"f_mm": 8.3431, "u0": 367.6093, "v0": 305.8503}  # configs/synth/sony_table1.yaml


@pytest.mark.slow
def test_synth_detect_calibrate_recovers_f_and_principal_point(tmp_path):
    views = tmp_path / "views"
    p = run_cli("synth", "--camera", CAMERA, "--target", TARGET, "--intrinsics", INTRINSICS, "--views", "12",
                "--seed", "1", "--blur", "1.0", "--noise", "2", "-o", views, "-q")
    assert p.returncode == 0, p.stderr
    obs = tmp_path / "obs.json"
    p = run_cli("detect", "--target", TARGET, "--camera", CAMERA, views, "-o", obs, "-q")
    assert p.returncode == 0, p.stderr
    data = json.loads(obs.read_text())
    assert len(data["views"]) == 12 and all(v["status"] == "ok" for v in data["views"])
    cam = tmp_path / "camera.json"
    p = run_cli("calibrate", obs, "-o", cam, "-q")
    assert p.returncode == 0, p.stderr
    intr = json.loads(cam.read_text())["intrinsics"]
    assert abs(intr["f_mm"] / TRUE["f_mm"] - 1) < 1e-3, intr["f_mm"]
    assert abs(intr["u0"] - TRUE["u0"]) < 0.5, intr["u0"]
    assert abs(intr["v0"] - TRUE["v0"]) < 0.5, intr["v0"]

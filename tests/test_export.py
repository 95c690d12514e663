"""``heikkila export`` (OpenCV, ROS) and ``heikkila import`` (OpenCV → camera artefact)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from cli_util import assert_clean_failure, run_cli, snapshot
from heikkila_cli.artefacts import camera_to_dict, load_camera, write_artefact
from heikkila_cli.model.camera import IDX, Sensor, project

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
TABLE1 = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])
# a harder case: D_u ≠ D_v clearly, s_u ≠ 1, k3 and larger tangential terms
ODD = Sensor((1280, 720), (7.0, 5.0), 6.0, "odd")
ODD_P = np.array([0.97, 6.1, 655.3, 351.9, -5e-3, 2e-4, -3e-6, 4e-4, -6e-4])


def calibration_points(n_views=4, seed=0):
    """Target points and poses that image inside the frame (mm)."""
    rng = np.random.default_rng(seed)
    xx, yy = np.meshgrid(np.linspace(-150, 150, 9), np.linspace(-100, 100, 7))
    obj = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    poses = [(rng.normal(0, 0.3, 3), np.array([rng.normal(0, 20), rng.normal(0, 20), rng.uniform(500, 800)]))
             for _ in range(n_views)]
    return obj, poses


def write_camera(path, sensor, params):
    write_artefact(path, camera_to_dict(sensor, params, steps=["lm"]))


def read_fs(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    K = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat()
    w, h = int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())
    fs.release()
    return K, d, (w, h)


@pytest.mark.parametrize("sensor,params", [(SONY, TABLE1), (ODD, ODD_P)])
def test_opencv_export_reprojects_exactly(tmp_path, sensor, params):
    cam = tmp_path / "camera.json"
    write_camera(cam, sensor, params)
    out = tmp_path / "cv.yaml"
    proc = run_cli("export", cam, "--format", "opencv", "-o", out)
    assert proc.returncode == 0, proc.stderr
    K, d, size = read_fs(out)
    assert size == sensor.image_size
    assert K.shape == (3, 3) and d.size == 5
    obj, poses = calibration_points()
    worst = 0.0
    for rvec, t in poses:
        ours = project(obj, rvec, t, params, sensor)
        theirs, _ = cv2.projectPoints(obj, rvec, t, K, d)
        worst = max(worst, float(np.abs(ours - theirs.reshape(-1, 2)).max()))
    print("\nmax |ours − cv2.projectPoints| =", worst)
    assert worst < 1e-6


def test_opencv_matrix_entries(tmp_path):
    """fx = f·D_u·s_u, fy = f·D_v, (cx, cy) = (u0, v0), [k1 f², k2 f⁴, p1 f, p2 f, k3 f⁶]."""
    cam = tmp_path / "camera.json"
    write_camera(cam, ODD, ODD_P)
    assert run_cli("export", cam, "--format", "opencv", "-o", tmp_path / "cv.yaml").returncode == 0
    K, d, _ = read_fs(tmp_path / "cv.yaml")
    f = ODD_P[IDX["f"]]
    assert K[0, 0] == pytest.approx(f * 1280 / 7.0 * 0.97, rel=1e-14)
    assert K[1, 1] == pytest.approx(f * 720 / 5.0, rel=1e-14)
    assert (K[0, 2], K[1, 2]) == pytest.approx((655.3, 351.9), rel=1e-15)
    np.testing.assert_allclose(d.ravel(), [-5e-3 * f**2, 2e-4 * f**4, 4e-4 * f, -6e-4 * f, -3e-6 * f**6], rtol=1e-14)


def test_ros_export(tmp_path):
    cam = tmp_path / "camera.json"
    write_camera(cam, SONY, TABLE1)
    out = tmp_path / "ros.yaml"
    assert run_cli("export", cam, "--format", "ros", "-o", out).returncode == 0
    info = yaml.safe_load(open(out))
    assert info["image_width"] == 768 and info["image_height"] == 576
    assert info["distortion_model"] == "plumb_bob"
    K = np.array(info["camera_matrix"]["data"]).reshape(3, 3)
    P = np.array(info["projection_matrix"]["data"]).reshape(3, 4)
    Kc, dc, _ = (lambda p: read_fs(p))(_export_cv(tmp_path, cam))
    np.testing.assert_allclose(K, Kc, rtol=1e-14)
    np.testing.assert_allclose(P[:, :3], Kc, rtol=1e-14)
    np.testing.assert_allclose(info["distortion_coefficients"]["data"], dc.ravel(), rtol=1e-14)


def _export_cv(d, cam):
    out = d / "cv_for_ros.yaml"
    assert run_cli("export", cam, "--format", "opencv", "-o", out).returncode == 0
    return out


@pytest.mark.parametrize("fmt,ext", [("ros", ".yaml"), ("opencv", ".yaml"), ("opencv", ".xml")])
def test_export_of_a_path_with_a_newline_or_double_hyphen_parses(tmp_path, fmt, ext):
    """Issue 31 item 10: the input path in the file's comment is written escaped."""
    d = tmp_path / "a\nb: [--"
    d.mkdir()
    cam = d / "camera.json"
    write_camera(cam, SONY, TABLE1)
    out = tmp_path / f"x{ext}"
    p = run_cli("export", cam, "--format", fmt, "-o", out)
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert "a\\nb: [-" in text
    from heikkila_cli.opencv import read_opencv_file

    K, _, size = read_opencv_file(str(out))
    assert K.shape == (3, 3) and size == (768, 576)
    if fmt == "ros":
        info = yaml.safe_load(text)
        assert set(info) >= {"image_width", "camera_matrix"} and "b" not in info


def test_export_is_deterministic(tmp_path):
    cam = tmp_path / "camera.json"
    write_camera(cam, SONY, TABLE1)
    for fmt in ("opencv", "ros"):
        assert run_cli("export", cam, "--format", fmt, "-o", tmp_path / "a").returncode == 0
        assert run_cli("export", cam, "--format", fmt, "-o", tmp_path / "b").returncode == 0
        assert open(tmp_path / "a", "rb").read() == open(tmp_path / "b", "rb").read()


# ---------------------------------------------------------------------------- import


def test_import_round_trip_with_camera_config(tmp_path):
    cam = tmp_path / "camera.json"
    write_camera(cam, ODD, ODD_P)
    cv = _export_cv(tmp_path, cam)
    cfg = tmp_path / "odd.yaml"
    cfg.write_text("name: odd\nimage_size: [1280, 720]\nsensor_size_mm: [7.0, 5.0]\nnominal_focal_mm: 6.0\n")
    out = tmp_path / "imported.json"
    proc = run_cli("import", cv, "--camera", cfg, "-o", out)
    assert proc.returncode == 0, proc.stderr
    back = load_camera(str(out))
    np.testing.assert_allclose(back.params, ODD_P, rtol=1e-12, atol=1e-18)
    assert "units" not in json.load(open(out))


@pytest.mark.parametrize("source", ["opencv", "ros"])
def test_import_without_sensor_size_projects_the_same(tmp_path, source):
    cam = tmp_path / "camera.json"
    write_camera(cam, SONY, TABLE1)
    f = tmp_path / f"{source}.yaml"
    assert run_cli("export", cam, "--format", source, "-o", f).returncode == 0
    out = tmp_path / "imported.json"
    proc = run_cli("import", f, "-o", out)
    assert proc.returncode == 0, proc.stderr
    art = json.load(open(out))
    assert art["units"]["sensor_size_known"] is False and "pixels" in art["units"]["note"]
    back = load_camera(str(out))
    assert back.sensor.Du == 1.0 and back.sensor.Dv == 1.0
    obj, poses = calibration_points(seed=3)
    for rvec, t in poses:
        a = project(obj, rvec, t, TABLE1, SONY)
        b = project(obj, rvec, t, back.params, back.sensor)
        assert np.abs(a - b).max() < 1e-9
    # the imported camera serves fit-inverse and undistort
    inv = tmp_path / "inv.json"
    proc = run_cli("fit-inverse", out, "-o", inv)
    assert proc.returncode == 0, proc.stderr
    assert json.load(open(inv))["residuals"]["random_points"]["max_px"] < 1e-3


def test_import_bad_inputs(tmp_path):
    def cvfile(name, K, d, size=(640, 480)):
        fs = cv2.FileStorage(str(tmp_path / name), cv2.FILE_STORAGE_WRITE)
        if size:
            fs.write("image_width", size[0])
            fs.write("image_height", size[1])
        if K is not None:
            fs.write("camera_matrix", np.asarray(K, float))
        fs.write("distortion_coefficients", np.asarray(d, float).reshape(1, -1))
        fs.release()
        return tmp_path / name

    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    skew = cvfile("skew.yaml", [[800.0, 3.0, 320], [0, 800, 240], [0, 0, 1]], [0.1, 0, 0, 0, 0])
    rational = cvfile("rational.yaml", K, [0.1, 0, 0, 0, 0, 0.2, 0, 0])
    nok = cvfile("nok.yaml", None, [0.1, 0, 0, 0, 0])
    nosize = cvfile("nosize.yaml", K, [0.1, 0, 0, 0, 0], size=None)
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("::: not yaml [")
    before = snapshot(tmp_path)
    out = tmp_path / "out.json"
    assert_clean_failure(run_cli("import", skew, "-o", out), 2, "skew.yaml", "skew")
    assert_clean_failure(run_cli("import", rational, "-o", out), 2, "rational.yaml", "not representable")
    assert_clean_failure(run_cli("import", nok, "-o", out), 2, "nok.yaml", "camera matrix")
    assert_clean_failure(run_cli("import", nosize, "-o", out), 2, "nosize.yaml", "--camera")
    assert_clean_failure(run_cli("import", garbage, "-o", out), 2, "garbage.yaml")
    assert_clean_failure(run_cli("import", tmp_path / "none.yaml", "-o", out), 2, "none.yaml")
    # zero rational coefficients are fine
    zero = cvfile("zero.yaml", K, [0.1, 0.01, 0, 0, 0, 0, 0, 0])
    assert run_cli("import", zero, "-o", out).returncode == 0
    assert set(snapshot(tmp_path)) == set(before) | {"zero.yaml", "out.json"}


def test_export_bad_inputs(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    before = snapshot(tmp_path)
    assert_clean_failure(run_cli("export", bad, "--format", "opencv", "-o", tmp_path / "x.yaml"), 2, "bad.json")
    assert_clean_failure(run_cli("export", tmp_path / "none.json", "--format", "ros", "-o", tmp_path / "x.yaml"),
                         2, "none.json")
    assert run_cli("export", bad, "--format", "matlab", "-o", tmp_path / "x.yaml").returncode == 2
    assert snapshot(tmp_path) == before

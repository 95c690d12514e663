"""The bad-input corpus: what users feed this tool, and what it must answer.

Every case asserts the exit code, a single-line message on stderr that names the file (or
option) and the problem, no traceback, and that no file in the working directory was
created or modified.
"""

import json
import os

import pytest
from cli_util import REPO, assert_clean_failure, run_cli, snapshot

SONY = os.path.join(REPO, "configs", "cameras", "sony.yaml")
CUBE = os.path.join(REPO, "sample_data", "cube", "cube_view.txt")
TARGET = os.path.join(REPO, "configs", "targets", "circles_11x8.yaml")


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """Valid artefacts of every kind, made once."""
    d = tmp_path_factory.mktemp("good")
    assert run_cli("import-points", "--camera", SONY, "--dot-radius", 3, CUBE, "-o", d / "obs.json", "-q").returncode == 0
    assert run_cli("calibrate", d / "obs.json", "-o", d / "cam.json", "-q").returncode == 0
    assert run_cli("fit-inverse", d / "cam.json", "-o", d / "inv.json", "-q").returncode == 0
    (d / "pts.csv").write_text("u,v\n100,200\n300.5,400.25\n")
    return d


def _mutate(src, fn):
    data = json.loads(src.read_text())
    fn(data)
    return json.dumps(data)


def _del(path):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]
    return f


def _set(path, value):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value
    return f


# (id, files to create {name: content or callable(good) -> content}, args, exit code, fragments)
CASES = [
    # --- import-points
    ("table-missing", {}, ["import-points", "--camera", SONY, "nope.txt", "-o", "o.json"], 2, ["nope.txt", "no such file"]),
    ("table-is-dir", {"d/x": ""}, ["import-points", "--camera", SONY, "d", "-o", "o.json"], 2, ["d", "is a directory"]),
    ("table-empty", {"t.txt": ""}, ["import-points", "--camera", SONY, "t.txt", "-o", "o.json"], 2, ["t.txt", "no data rows"]),
    ("table-binary", {"t.txt": b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe"}, ["import-points", "--camera", SONY, "t.txt", "-o", "o.json"], 2, ["t.txt", "not UTF-8"]),
    ("table-bad-row", {"t.txt": "1 2 3 4 5\n1 2 3 4 five\n"}, ["import-points", "--camera", SONY, "t.txt", "-o", "o.json"], 2, ["t.txt", "line 2"]),
    ("table-huge", {"t.txt": "1 2 3 4 5\n1 2 3 1e300 5\n"}, ["import-points", "--camera", SONY, "t.txt", "-o", "o.json"], 2, ["t.txt", "out of range"]),
    ("table-nan", {"t.txt": "1 2 3 4 nan\n"}, ["import-points", "--camera", SONY, "t.txt", "-o", "o.json"], 2, ["t.txt", "NaN"]),
    ("camera-missing-key", {"c.yaml": "image_size: [768, 576]\n"}, ["import-points", "--camera", "c.yaml", CUBE, "-o", "o.json"], 2, ["c.yaml", "sensor_size_mm: missing"]),
    ("camera-wrong-type", {"c.yaml": "image_size: big\nsensor_size_mm: [6, 4]\n"}, ["import-points", "--camera", "c.yaml", CUBE, "-o", "o.json"], 2, ["c.yaml", "image_size: expected 2 numbers"]),
    ("camera-negative", {"c.yaml": "image_size: [768, 576]\nsensor_size_mm: [-6, 4]\n"}, ["import-points", "--camera", "c.yaml", CUBE, "-o", "o.json"], 2, ["c.yaml", "positive"]),
    ("camera-python-tag", {"c.yaml": "image_size: !!python/object/apply:os.getcwd []\n"}, ["import-points", "--camera", "c.yaml", CUBE, "-o", "o.json"], 2, ["c.yaml", "YAML tag not allowed"]),
    ("camera-not-yaml", {"c.yaml": "image_size: [768, 576\n"}, ["import-points", "--camera", "c.yaml", CUBE, "-o", "o.json"], 2, ["c.yaml", "not valid JSON or YAML"]),
    ("camera-non-utf8", {"c.yaml": b"name: \xff\xfe\n"}, ["import-points", "--camera", "c.yaml", CUBE, "-o", "o.json"], 2, ["c.yaml", "not UTF-8"]),
    ("output-unwritable", {}, ["import-points", "--camera", SONY, CUBE, "-o", "/proc/heikkila-test.json"], 2, ["/proc/heikkila-test.json"]),
    ("output-is-dir", {"od/x": ""}, ["import-points", "--camera", SONY, CUBE, "-o", "od"], 2, ["od", "is a directory"]),
    ("output-dir-missing", {}, ["import-points", "--camera", SONY, CUBE, "-o", "no/such/o.json"], 2, ["no/such/o.json", "does not exist"]),
    ("origin-bad", {}, ["import-points", "--camera", SONY, "--origin", "2", CUBE, "-o", "o.json"], 2, ["--origin"]),
    # --- calibrate
    ("obs-zero-byte", {"o.json": ""}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "empty"]),
    ("obs-wrong-kind", {"o.json": lambda g: (g / "cam.json").read_text()}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "wrong kind"]),
    ("obs-no-kind", {"o.json": lambda g: _mutate(g / "obs.json", _del(["kind"]))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "missing key 'kind'"]),
    ("obs-future", {"o.json": lambda g: _mutate(g / "obs.json", _set(["schema_version"], 7))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "schema_version 7"]),
    ("obs-version-string", {"o.json": lambda g: _mutate(g / "obs.json", _set(["schema_version"], "1"))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "schema_version"]),
    ("obs-no-views", {"o.json": lambda g: _mutate(g / "obs.json", _del(["views"]))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "views: missing"]),
    ("obs-views-not-list", {"o.json": lambda g: _mutate(g / "obs.json", _set(["views"], {"a": 1}))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "views: expected a list"]),
    ("obs-dup-id", {"o.json": lambda g: _mutate(g / "obs.json", _set(["views", 0, "points", "id", 1], 0))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "duplicate point id 0"]),
    ("obs-short-object", {"o.json": lambda g: _mutate(g / "obs.json", _set(["views", 0, "points", "object", 2], [1.0, 2.0]))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "object: expected 3 numbers"]),
    ("obs-string-coord", {"o.json": lambda g: _mutate(g / "obs.json", _set(["views", 0, "points", "image", 2], ["1", 2]))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "expected a number"]),
    ("obs-huge", {"o.json": lambda g: _mutate(g / "obs.json", _set(["views", 0, "points", "image", 2], [1e300, 2]))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "out of range"]),
    ("obs-nan", {"o.json": lambda g: (g / "obs.json").read_text().replace('"image": [', '"image": [NaN, ', 1)}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "NaN"]),
    ("obs-infinity", {"o.json": lambda g: (g / "obs.json").read_text().replace('"image": [', '"image": [Infinity, ', 1)}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "Infinity"]),
    ("obs-python-tag", {"o.yaml": "kind: !!python/name:os.system\n"}, ["calibrate", "o.yaml", "-o", "c.json"], 2, ["o.yaml", "YAML tag not allowed"]),
    ("obs-list", {"o.json": "[1, 2]"}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "a mapping"]),
    ("obs-truncated", {"o.json": lambda g: (g / "obs.json").read_text()[:500]}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "not valid JSON or YAML"]),
    ("obs-non-utf8", {"o.json": b'{"kind": "\xff"}'}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "not UTF-8"]),
    ("obs-all-failed", {"o.json": lambda g: _mutate(g / "obs.json", _set(["views", 0, "status"], "failed"))}, ["calibrate", "o.json", "-o", "c.json"], 2, ["o.json", "no view with observations"]),
    ("fix-unknown", {}, ["calibrate", "{good}/obs.json", "--fix", "k9", "-o", "c.json"], 2, ["--fix", "unknown parameter 'k9'"]),
    ("radial-terms-4", {}, ["calibrate", "{good}/obs.json", "--radial-terms", "4", "-o", "c.json"], 2, ["--radial-terms"]),
    # --- correct-bias
    ("bias-camera-is-obs", {}, ["correct-bias", "{good}/obs.json", "{good}/obs.json", "-o", "c.json"], 2, ["obs.json", "wrong kind"]),
    ("bias-no-radius", {"o.json": lambda g: _mutate(g / "obs.json", _del(["target", "dot_radius_mm"]))}, ["correct-bias", "o.json", "{good}/cam.json", "-o", "c.json"], 2, ["o.json", "radius"]),
    ("bias-no-normals", {"o.json": lambda g: _mutate(g / "obs.json", lambda d: d["views"][0]["points"].pop("normal"))}, ["correct-bias", "o.json", "{good}/cam.json", "-o", "c.json"], 2, ["o.json", "normal"]),
    ("bias-camera-missing-intrinsic", {"c.json": lambda g: _mutate(g / "cam.json", _del(["intrinsics", "f_mm"]))}, ["correct-bias", "{good}/obs.json", "c.json", "-o", "c2.json"], 2, ["c.json", "intrinsics.f_mm: missing"]),
    # --- fit-inverse, undistort, export, import
    ("inverse-camera-negative-f", {"c.json": lambda g: _mutate(g / "cam.json", _set(["intrinsics", "f_mm"], -8.0))}, ["fit-inverse", "c.json", "-o", "i.json"], 2, ["c.json", "f_mm"]),
    ("inverse-grid-1", {}, ["fit-inverse", "{good}/cam.json", "--grid", "1", "-o", "i.json"], 2, ["--grid"]),
    ("undistort-points-missing", {}, ["undistort", "{good}/cam.json", "--points", "p.csv", "-o", "o.csv"], 2, ["p.csv", "no such file"]),
    ("undistort-points-no-columns", {"p.csv": "x,y\n1,2\n"}, ["undistort", "{good}/cam.json", "--points", "p.csv", "-o", "o.csv"], 2, ["p.csv"]),
    ("undistort-inverse-wrong-kind", {}, ["undistort", "{good}/cam.json", "--inverse", "{good}/obs.json", "--points", "{good}/pts.csv", "-o", "o.csv"], 2, ["obs.json", "wrong kind"]),
    ("export-format", {}, ["export", "{good}/cam.json", "--format", "matlab", "-o", "x.yaml"], 2, ["--format"]),
    ("export-not-camera", {}, ["export", "{good}/inv.json", "--format", "opencv", "-o", "x.yaml"], 2, ["inv.json", "wrong kind"]),
    ("import-not-opencv", {"k.yaml": "foo: 1\n"}, ["import", "k.yaml", "-o", "c.json"], 2, ["k.yaml", "camera matrix"]),
    # --- detect (exit 2: the inputs are wrong, not the images)
    ("detect-target-missing", {}, ["detect", "--target", "t.yaml", "--camera", SONY, "x.png", "-o", "o.json"], 2, ["t.yaml", "no such file"]),
    ("detect-target-unknown-key", {"t.yaml": "type: symmetric-circle-grid\nrows: 5\ncols: 4\nspacing_mm: 20\ndot_radius_mm: 5\ncolour: red\n"}, ["detect", "--target", "t.yaml", "--camera", SONY, "x.png", "-o", "o.json"], 2, ["t.yaml", "unknown key 'colour'"]),
    ("detect-target-overlapping-dots", {"t.yaml": "type: symmetric-circle-grid\nrows: 5\ncols: 4\nspacing_mm: 10\ndot_radius_mm: 5\n"}, ["detect", "--target", "t.yaml", "--camera", SONY, "x.png", "-o", "o.json"], 2, ["t.yaml", "overlap"]),
    ("detect-no-match", {}, ["detect", "--target", TARGET, "--camera", SONY, "none*.png", "-o", "o.json"], 2, ["none*.png", "no files match"]),
    ("detect-empty-dir", {"imgs/readme.txt": "x"}, ["detect", "--target", TARGET, "--camera", SONY, "imgs", "-o", "o.json"], 2, ["imgs", "holds no PNG"]),
    ("detect-output-dir-missing", {}, ["detect", "--target", TARGET, "--camera", SONY, os.path.join(REPO, "sample_data", "planar", "view_000.png"), "-o", "no/o.json"], 2, ["no/o.json", "does not exist"]),
    # --- synth, run
    ("synth-target-missing", {}, ["synth", "--camera", SONY, "--target", "t.yaml", "-o", "sd"], 2, ["t.yaml", "no such file"]),
    ("synth-target-bad-type", {"t.yaml": "type: checkerboard\nrows: 5\ncols: 4\nspacing_mm: 20\ndot_radius_mm: 5\n"}, ["synth", "--camera", SONY, "--target", "t.yaml", "-o", "sd"], 2, ["t.yaml", "type"]),
    ("run-config-missing", {}, ["run", "nope.yaml"], 2, ["nope.yaml", "no such file"]),
    ("verify-against-missing", {"p.yaml": f"output_dir: out\ncamera: {SONY}\npoint_tables: {CUBE}\n"}, ["verify", "p.yaml", "--against", "nodir"], 2, ["nodir"]),
    ("unknown-command", {}, ["calibrat", "x"], 2, ["No such command"]),
]


@pytest.mark.parametrize("name,files,args,code,fragments", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, good, name, files, args, code, fragments):
    for fname, content in files.items():
        p = tmp_path / fname
        p.parent.mkdir(parents=True, exist_ok=True)
        if callable(content):
            content = content(good)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
    before = snapshot(tmp_path)
    good_before = snapshot(good)
    args = [str(a).replace("{good}", str(good)) for a in args]
    p = run_cli(*args, cwd=tmp_path)
    assert_clean_failure(p, code, *fragments)
    assert snapshot(tmp_path) == before, "files were created or modified"
    assert snapshot(good) == good_before


def test_corpus_size():
    assert len(CASES) >= 40


def _png_bytes():
    with open(os.path.join(REPO, "sample_data", "planar", "view_000.png"), "rb") as fh:
        return fh.read()


BAD_IMAGES = [
    ("text-named-png", "t.png", b"this is not an image\n", "not a readable image"),
    ("truncated-png", "t.png", lambda: _png_bytes()[:4000], "not a readable image"),
    ("zero-byte", "t.png", b"", "empty file"),
    ("wrong-size", "t.png", lambda: __import__("cv2").imencode(".png", __import__("numpy").full((100, 120), 200, "uint8"))[1].tobytes(), "camera config says 768 × 576"),
    ("no-dots", "t.tiff", lambda: __import__("cv2").imencode(".tiff", __import__("numpy").full((576, 768), 0.5, "float32"))[1].tobytes(), "no dots"),
    ("jpeg-named-bmp-garbage", "t.bmp", b"BM\x00\x01garbage", "not a readable image"),
]


@pytest.mark.parametrize("name,fname,content,reason", BAD_IMAGES, ids=[b[0] for b in BAD_IMAGES])
def test_bad_images(tmp_path, name, fname, content, reason):
    """A bad image is that image's reason in the artefact: alone it makes detect exit 1 with
    one line naming it; beside a good image the run succeeds."""
    img = tmp_path / fname
    img.write_bytes(content() if callable(content) else content)
    keep = tmp_path / "existing.json"
    keep.write_text("precious")
    out = tmp_path / "o.json"
    p = run_cli("detect", "--target", TARGET, "--camera", SONY, img, "-o", out, "-q")
    assert_clean_failure(p, 1, fname, reason)
    views = json.loads(out.read_text())["views"]
    assert views[0]["status"] == "failed" and reason in views[0]["reason"]
    good = os.path.join(REPO, "sample_data", "planar", "view_000.png")
    p = run_cli("detect", "--target", TARGET, "--camera", SONY, img, good, "-o", out, "-q")
    assert p.returncode == 0, p.stderr
    views = json.loads(out.read_text())["views"]
    assert [v["status"] for v in views] == ["failed", "ok"]
    assert keep.read_text() == "precious"

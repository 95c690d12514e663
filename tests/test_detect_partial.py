"""Marker dots, partial views and dense targets (issue 13), against rendered ground truth.

Truth: the renderer's area centroid per dot (``centroid_px``), independent of the detector.
A label is wrong when a measured dot lies farther than 0.1 px from the true centroid of the
id it was given (neighbouring dots are 20–40 px apart; the measurement noise is ~0.01 px).
Views: 640 × 480, tilts 0–60°, blur σ 0.5–1.5 px, noise σ 2 grey levels.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from cli_util import REPO, assert_clean_failure, run_cli
from heikkila_cli import synth
from heikkila_cli.detect import detect_target
from heikkila_cli.errors import InputError
from heikkila_cli.model.camera import Sensor
from heikkila_cli.targets import CircleGrid, target_from_dict

VGA = Sensor((640, 480), (640.0, 480.0), None, "vga")
VGA_PARAMS = np.array([1.0, 700.0, 322.3, 236.8, -3.0e-7, 0.0, 0.0, 0.0, 0.0])
# the "modified circle grid" of industrial calibration: 10 × 10, one dot of twice the diameter
MARKED = CircleGrid("symmetric-circle-grid", 10, 10, 20.0, 5.0, markers=((0, 10.0),))
PLAIN = CircleGrid("symmetric-circle-grid", 10, 10, 20.0, 5.0)
CAMERA_YAML = os.path.join(REPO, "configs", "cameras", "sony.yaml")


def _render(target, pose, k, blur=None):
    blur = (0.5, 0.8, 1.1, 1.5, 0.7, 1.3)[k % 6] if blur is None else blur
    o = synth.RenderOptions(blur_sigma=blur, noise_sigma=2.0)
    return synth.render_view(synth.dots_from_target(target), *pose, VGA_PARAMS, VGA, o, seed=500 + k)


def _errors(det, truth):
    return np.hypot(*(det.centre - truth.centroid_px[det.ids]).T)


def _rms(errs):
    e = np.concatenate(errs)
    return float(np.sqrt(np.mean(e * e)))


# ---------------------------------------------------------------------------- target config


def test_marker_config_is_read_and_validated():
    base = {"type": "symmetric-circle-grid", "rows": 10, "cols": 10, "spacing_mm": 20.0, "dot_radius_mm": 5.0}
    t = target_from_dict({**base, "markers": [{"id": 0, "radius_mm": 10.0}]}, "t.yaml")
    assert t.markers == ((0, 10.0),)
    assert t.radii()[0] == 10.0 and np.all(t.radii()[1:] == 5.0)
    assert t.as_dict()["markers"] == [{"id": 0, "radius_mm": 10.0}]
    assert "markers" not in target_from_dict(base, "t.yaml").as_dict()  # artefacts of plain grids unchanged
    bad = [
        ([{"id": 0, "radius_mm": 10.0, "colour": "red"}], "markers[0].colour"),
        ([{"id": 100, "radius_mm": 10.0}], "markers[0].id"),
        ([{"id": 0, "radius_mm": 10.0}, {"id": 0, "radius_mm": 9.0}], "duplicate id 0"),
        ([{"id": 0, "radius_mm": 5.5}], "too close to dot_radius_mm"),
        ([{"id": 0, "radius_mm": 16.0}], "overlaps its neighbours"),
        ([{"id": 0, "radius_mm": 8.0}, {"id": 1, "radius_mm": 12.0}], "overlap"),
        ([{"id": 0}], "markers[0].radius_mm: missing"),
        ([], "non-empty list"),
        ({"id": 0, "radius_mm": 10.0}, "non-empty list"),
        ([{"id": True, "radius_mm": 10.0}], "markers[0].id"),
        ([{"id": 0, "radius_mm": "big"}], "markers[0].radius_mm"),
    ]
    for markers, fragment in bad:
        with pytest.raises(InputError) as exc:
            target_from_dict({**base, "markers": markers}, "t.yaml")
        assert fragment in str(exc.value) and "t.yaml" in str(exc.value), (markers, str(exc.value))


def test_synth_renders_the_marker_at_its_own_size():
    pose = synth.generate_poses(VGA, VGA_PARAMS, MARKED, 1, seed=3, tilt_range_deg=(0.0, 5.0))[0]
    r = _render(MARKED, pose, 0)
    area = r.truth.area_px
    assert area[0] / np.mean(area[[1, 10, 11]]) == pytest.approx(4.0, rel=0.05)  # against its neighbours


# ---------------------------------------------------------------------------- (a) markers, whole grid


@pytest.fixture(scope="module")
def whole_marked():
    poses = synth.generate_poses(VGA, VGA_PARAMS, MARKED, 4, seed=51, tilt_range_deg=(0.0, 60.0), fill=0.85)
    out = []
    for k, pose in enumerate(poses):
        r = _render(MARKED, pose, k)
        out.append((r, detect_target(r.image, MARKED)))
    return out


def test_a_marker_grid_whole_in_view_is_found_with_the_marker_at_id_0(whole_marked):
    errs = []
    for r, det in whole_marked:
        assert det.found and not det.info.get("partial"), det.reason
        assert len(det.ids) >= MARKED.n_points - 2, det.dropped
        e = _errors(det, r.truth)
        assert e.max() < 0.1  # zero wrong labels
        errs.append(e)
        if 0 in det.ids:  # the marker, measured like any dot, at its size
            ids = list(det.ids)
            nb = [ids.index(i) for i in (1, 10, 11) if i in ids]
            assert det.area[ids.index(0)] / np.mean(det.area[nb]) == pytest.approx(4.0, rel=0.1)
    assert sum(0 in det.ids for _, det in whole_marked) >= 3
    assert _rms(errs) < 0.012


def test_the_marker_resolves_the_rotations_of_a_square_grid(whole_marked):
    # without the marker, the square grid's four rotations are the same target: OpenCV's
    # order is taken; with it, exactly the true labels (the views are turned up to ±30°, so
    # rotations are no help, but the marker grid is checked against truth above and the
    # plain grid here is checked to be one of the rotations)
    from heikkila_cli.targets import planar_symmetries

    for r, det in whole_marked:
        plain = detect_target(r.image, PLAIN)
        assert plain.found
        full = np.full((100, 2), np.nan)
        full[plain.ids] = plain.centre
        truth = r.truth.centroid_px
        best = min(np.nanmax(np.hypot(*(full - truth[p]).T)) for p in planar_symmetries(PLAIN.object_points()))
        assert best < 0.1


# ---------------------------------------------------------------------------- (b) cut by the frame, marker in view


@pytest.fixture(scope="module")
def partial_marked():
    poses = synth.generate_partial_poses(VGA, VGA_PARAMS, MARKED, 4, seed=52, visible=(0.4, 0.9), keep_ids=(0,),
                                         fill=1.1)
    out = []
    for k, pose in enumerate(poses):
        r = _render(MARKED, pose, k)
        out.append((r, detect_target(r.image, MARKED)))
    return out


def test_b_partial_views_with_the_marker_are_identified_within_0_01_px(partial_marked):
    errs = []
    fractions = []
    for r, det in partial_marked:
        assert det.found and det.info.get("partial"), det.reason
        fractions.append(r.truth.in_frame.mean())
        e = _errors(det, r.truth)
        assert e.max() < 0.1  # zero wrong labels
        errs.append(e)
        # every whole dot (its rim ≥ 2 px inside the image) counts
        lo, hi = r.truth.bbox[:, :2], r.truth.bbox[:, 2:]
        whole = np.flatnonzero(np.all(lo >= 1.5, axis=1) & np.all(hi <= np.array([638.5, 478.5]), axis=1))
        assert set(whole) <= set(det.ids.tolist()), set(whole) - set(det.ids.tolist())
        for i, why in det.dropped:
            if not r.truth.in_frame[i]:
                assert "border" in why
        # a dot not wholly in the image is never measured (within 1 px of the border: cut)
        lo, hi = r.truth.bbox[det.ids, :2], r.truth.bbox[det.ids, 2:]
        assert np.all(lo >= -0.5) and np.all(hi <= np.array([639.5, 479.5]))
    assert min(fractions) < 0.65 and max(fractions) > 0.6
    assert _rms(errs) <= 0.01, _rms(errs)


def test_b_a_grid_seen_nearly_edge_on_in_the_image_corner_is_identified():
    """A 60° tilt with the grid slid to the bottom of a wide-angle view: the rows are seen
    ~84° off the target's normal, dots 7–10 times longer than thick, rows 5–8 times closer
    than columns. Every dot must be a candidate and the lattice must grow row by row
    (a tolerance in pixels of the long step reaches the next row)."""
    sensor = Sensor((1280, 960), (1280.0, 960.0), None, "sxga")
    params = np.array([1.0, 1000.0, 643.1, 478.2, -1.2e-7, 0.0, 0.0, 0.0, 0.0])
    pose = (np.array([1.02174956, 0.17452366, -0.35472749]), np.array([-48.0735209, 66.11997722, 151.85046002]))
    o = synth.RenderOptions(blur_sigma=1.05, noise_sigma=2.0, supersample=2)
    r = synth.render_view(synth.dots_from_target(MARKED), *pose, params, sensor, o, seed=7)
    det = detect_target(r.image, MARKED)
    assert det.found and det.info.get("partial"), det.reason
    e = _errors(det, r.truth)
    assert e.max() < 1.0  # zero wrong labels (rows are ≥ 15 px apart)
    # the dots' own measurement noise is what it is (semi-minor axes down to 2 px): the
    # errors against the truth match the predicted σ ("quality"), and the well-measured dots
    # (σ ≤ 0.03 px) are within 0.03 px RMS
    assert det.area.size >= 40
    z = e / det.quality
    assert np.sqrt(np.mean(z * z)) < 1.5
    good = det.quality <= 0.03
    assert np.count_nonzero(good) >= 15 and np.sqrt(np.mean(e[good] ** 2)) < 0.03


def test_b_a_marker_next_to_a_dot_is_measured_not_merged_with_it():
    """The marker (twice the diameter) ~15 px from its neighbour: at the pyramid level where
    the marker is resolved for segmentation the gap between them is blurred shut, and the
    merged region (centroid 14 px off the marker's) made both dots fail ("dot contrast too
    low"). A coarse region that holds two separate finer blobs is not a dot: both must be
    measured, at their true centroids."""
    sensor = Sensor((1280, 960), (1280.0, 960.0), None, "sxga")
    params = np.array([1.0, 1000.0, 643.1, 478.2, -1.2e-7, 0.0, 0.0, 0.0, 0.0])
    pose = (np.array([-0.30220415383411625, -0.6882845503485535, -0.44729701616518464]),
            np.array([31.33053236724183, 46.727085924858656, 193.7364702952122]))
    r = synth.render_view(synth.dots_from_target(MARKED), *pose, params, sensor,
                          synth.RenderOptions(blur_sigma=1.0, noise_sigma=2.0), seed=7)
    det = detect_target(r.image, MARKED)
    assert det.found, det.reason
    assert {0, 1} <= set(det.ids.tolist()), [d for d in det.dropped if d[0] in (0, 1)]
    e = _errors(det, r.truth)
    assert e.max() < 0.1
    # the marker itself, to 3 × the 0.01 px RMS target (merged, it was off by pixels)
    assert e[list(det.ids).index(0)] < 0.03


# ---------------------------------------------------------------------------- (d) partial, marker hidden


@pytest.fixture(scope="module")
def partial_hidden():
    cut = synth.generate_partial_poses(VGA, VGA_PARAMS, MARKED, 4, seed=53, visible=(0.4, 0.9), hide_ids=(0,))
    # nearly whole: only the marker's corner beyond the frame
    near = synth.generate_partial_poses(VGA, VGA_PARAMS, MARKED, 2, seed=54, visible=(0.9, 0.99), hide_ids=(0,),
                                        fill=0.85)
    out = []
    for k, pose in enumerate(cut + near):
        r = _render(MARKED, pose, k)
        out.append((r, detect_target(r.image, MARKED)))
    return out


def test_d_partial_views_without_the_marker_are_identified_only_when_unique(partial_hidden):
    found = ambiguous = 0
    for r, det in partial_hidden:
        if det.found:
            found += 1
            assert _errors(det, r.truth).max() < 0.1  # never a wrong label
        else:
            ambiguous += det.reason.startswith("ambiguous")
            assert det.reason.startswith("ambiguous") or "not found" in det.reason, det.reason
    # a band of rows or columns cut off fits several places; a view that lacks only the
    # marker's corner fits one (the marker must be the hidden dot, not a plain one in view)
    assert ambiguous >= 2 and found >= 1, [(d.found, d.reason) for _, d in partial_hidden]


def test_unmarked_grid_occluded_corner_is_unique_but_a_missing_row_is_ambiguous():
    import cv2

    from heikkila_cli.detect.grid import target_symmetries

    pose = synth.generate_poses(VGA, VGA_PARAMS, PLAIN, 1, seed=55, tilt_range_deg=(10.0, 30.0), fill=0.85)[0]
    r = _render(PLAIN, pose, 1)
    c = r.truth.centroid_px
    spacing = float(np.median(np.hypot(*(c[1:10] - c[:9]).T)))

    def occlude(ids):
        img = r.image.copy()
        for i in ids:
            cv2.circle(img, (int(round(c[i, 0])), int(round(c[i, 1]))), int(0.45 * spacing), 200, -1)
        return img

    corner = [0, 1, 10, 99]  # two corners partly hidden: the rest still spans all rows and columns
    det = detect_target(occlude(corner), PLAIN)
    assert det.found and det.info.get("partial"), det.reason
    near = np.hypot(*(det.centre[:, None, :] - c[corner][None, :, :]).transpose(2, 0, 1)).min(axis=0)
    assert np.all(near > 0.3 * spacing)  # the hidden dots are not measured
    full = np.full((100, 2), np.nan)
    full[det.ids] = det.centre
    assert min(np.nanmax(np.hypot(*(full - c[p]).T)) for p in target_symmetries(PLAIN)) < 0.1
    row = list(range(90, 100))  # a whole edge row hidden: 9 × 10 fits a 10 × 10 grid in two places
    det = detect_target(occlude(row), PLAIN)
    assert not det.found and det.reason.startswith("ambiguous"), det.reason


# ---------------------------------------------------------------------------- dense targets


def test_dense_grids_keep_every_dot_within_0_01_px():
    """Dot diameter 0.80–0.85 × the distance to the nearest neighbour: the gaps between the
    dots are a few pixels, no dot has a background ring of its own."""
    sets = [CircleGrid("symmetric-circle-grid", 8, 10, 10.0, 0.41 * 10.0),
            CircleGrid("asymmetric-circle-grid", 9, 5, 10.0 / np.sqrt(2), 0.42 * 10.0)]
    errs, q = [], []
    for ti, tg in enumerate(sets):
        poses = synth.generate_poses(VGA, VGA_PARAMS, tg, 2, seed=56 + ti, tilt_range_deg=(0.0, 60.0), fill=0.8)
        for k, pose in enumerate(poses):
            r = _render(tg, pose, 2 * ti + k)
            det = detect_target(r.image, tg)
            assert det.found and len(det.ids) == tg.n_points, (det.reason, det.dropped)
            e = _errors(det, r.truth)
            assert e.max() < 0.05
            errs.append(e)
            q.append(det.quality)
    rms = _rms(errs)
    assert rms <= 0.01, rms
    # the predicted σ says what the dense fit costs: the observed RMS is that of the quality
    assert 0.6 < rms / _rms(q) < 1.5


@pytest.mark.parametrize("case", ["dense", "cut"])
def test_passes_give_the_same_bits_on_any_number_of_threads(monkeypatch, case):
    """Pass 1, pass 2 and the dense rounds run their batches in parts on threads (pass 2 first
    on the state as it is, in order from the first dot that re-measures itself): one part or
    three, the same ids, centres, ellipses, qualities (bit for bit) and reasons, on a dense
    grid and on a view that the frame cuts (its border dots re-measure themselves)."""
    from heikkila_cli.detect import centroid as C

    if case == "dense":
        tg = CircleGrid("asymmetric-circle-grid", 9, 5, 10.0 / np.sqrt(2), 0.42 * 10.0)
        pose = synth.generate_poses(VGA, VGA_PARAMS, tg, 1, seed=77, tilt_range_deg=(20.0, 40.0), fill=0.8)[0]
    else:
        tg = MARKED
        pose = synth.generate_partial_poses(VGA, VGA_PARAMS, tg, 1, seed=132, visible=(0.6, 0.8), keep_ids=(0,),
                                            fill=1.0)[0]
    image = _render(tg, pose, 3).image
    calls = []
    batches = {name: getattr(C, name) for name in ("_dense_batch", "_band_batch")}

    def counted(name):
        def f(grey, ks, *rest):
            calls.append((name + (" ahead" if name == "_band_batch" and rest[-2] else ""), ks.size))
            return batches[name](grey, ks, *rest)
        return f

    for name in batches:
        monkeypatch.setattr(C, name, counted(name))
    runs = []
    for per_thread, cores in ((10 ** 9, 1), (1, 3)):
        monkeypatch.setattr(C, "PER_THREAD", per_thread)
        monkeypatch.setattr(C, "_cores", lambda cores=cores: cores)
        calls.clear()
        runs.append((detect_target(image, tg), list(calls)))
    (one, calls_one), (three, calls_three) = runs
    assert one.found and len(calls_three) > len(calls_one)
    if case == "dense":  # the dense rounds ran in parts, the same dots
        dense = [[n for name, n in c if name == "_dense_batch"] for c in (calls_one, calls_three)]
        assert len(dense[1]) > len(dense[0]) > 0 and sum(dense[1]) == sum(dense[0])
    else:  # pass 2 measured ahead on threads, then in order from a dot that re-measures itself
        assert any(name == "_band_batch ahead" for name, _ in calls_three)
        assert any(name == "_band_batch" for name, _ in calls_three)
    for f in ("ids", "centre", "ellipse", "quality", "area", "contrast", "blur"):
        assert np.array_equal(getattr(one, f), getattr(three, f)), f
    assert one.dropped == three.dropped


# ---------------------------------------------------------------------------- command line


def test_cli_marker_target_partial_views_and_min_dots(tmp_path, partial_marked):
    import cv2

    target = tmp_path / "marked.yaml"
    target.write_text("type: symmetric-circle-grid\nrows: 10\ncols: 10\nspacing_mm: 20.0\ndot_radius_mm: 5.0\n"
                      "markers:\n  - {id: 0, radius_mm: 10.0}\n")
    camera = tmp_path / "vga.yaml"
    camera.write_text("image_size: [640, 480]\nsensor_size_mm: [640.0, 480.0]\n")
    for k, (r, _) in enumerate(partial_marked[:2]):
        cv2.imwrite(str(tmp_path / f"p{k}.png"), r.image)
    out = tmp_path / "obs.json"
    p = run_cli("detect", "--target", target, "--camera", camera, tmp_path / "p0.png", tmp_path / "p1.png", "-o", out,
                "-q", "--debug-dir", tmp_path / "dbg")
    assert p.returncode == 0, p.stderr
    data = json.loads(out.read_text())
    assert data["target"]["markers"] == [{"id": 0, "radius_mm": 10.0}]
    for v, (r, det) in zip(data["views"], partial_marked):
        assert v["status"] == "ok" and v["info"]["partial"] is True
        assert v["points"]["id"] == det.ids.tolist()  # schema 2: one column per field
    assert sorted(os.listdir(tmp_path / "dbg")) == ["p0.detect.png", "p1.detect.png"]
    p = run_cli("detect", "--target", target, "--camera", camera, tmp_path / "p0.png", "-o", out, "-q",
                "--min-dots", "99")
    assert p.returncode == 1
    v = json.loads(out.read_text())["views"][0]
    assert v["status"] == "failed" and "the target has 100 dots" in v["reason"]
    assert_clean_failure(run_cli("detect", "--target", target, "--camera", camera, tmp_path / "p0.png", "-o", out,
                                 "--min-dots", "2"), 2, "--min-dots")


def test_correct_bias_takes_each_markers_own_radius():
    """Step 3 with the radii correct-bias reads from the observations' target: the marker's
    predicted bias (area centroid − projected centre) is the rendered one."""
    from types import SimpleNamespace

    from heikkila_cli.steps.correct_bias import _view_radii
    from heikkila_cli.model import circles
    from heikkila_cli.model.rotation import matrix_from_rvec

    pose = synth.generate_poses(VGA, VGA_PARAMS, MARKED, 1, seed=57, tilt_range_deg=(50.0, 60.0), fill=0.9)[0]
    cov, truth = synth.render_coverage(synth.dots_from_target(MARKED), *pose, VGA_PARAMS, VGA)
    view = SimpleNamespace(ids=np.arange(100))
    radii = _view_radii(MARKED.as_dict(), [view], 5.0, "obs.json")[0]
    assert radii[0] == 10.0 and np.all(radii[1:] == 5.0)
    assert _view_radii(PLAIN.as_dict(), [view], 5.0, "obs.json") == 5.0
    with pytest.raises(InputError):
        _view_radii({"markers": [{"id": 0}]}, [view], 5.0, "obs.json")
    R = matrix_from_rvec(pose[0])
    true_bias = truth.centroid_px - truth.projected_centre_px
    own = circles.bias("centroid", MARKED.object_points(), MARKED.normals(), radii, R, pose[1], VGA_PARAMS, VGA)
    same = circles.bias("centroid", MARKED.object_points(), MARKED.normals(), 5.0, R, pose[1], VGA_PARAMS, VGA)
    assert np.abs(own - true_bias).max() < 2e-3
    assert np.hypot(*(same[0] - true_bias[0])) > 10 * np.hypot(*(own[0] - true_bias[0]))

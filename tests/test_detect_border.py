"""Dots close to the image border (issue 13, item 3), against rendered ground truth.

A whole dot whose measuring window, not the dot, reaches the border is measured with the
window clipped to the image; only a dot that is itself cut is dropped. The views are
rendered (synth) and then cropped so that a chosen dot's edge lies a given distance inside
the new image's edge: cropping a rendered image is exactly a smaller sensor, so the truth is
the renderer's area centroid shifted by the crop offset.
"""

from __future__ import annotations

import numpy as np
import pytest

from heikkila_cli import synth
from heikkila_cli.detect import detect_target
from heikkila_cli.model.camera import Sensor
from heikkila_cli.targets import CircleGrid

VGA = Sensor((640, 480), (640.0, 480.0), None, "vga")
VGA_PARAMS = np.array([1.0, 800.0, 322.3, 236.8, -6.0e-8, 0.0, 0.0, 0.0, 0.0])
GRID = CircleGrid("symmetric-circle-grid", 4, 5, 20.0, 5.0)


def _crop(img, truth, dot, side, gap):
    """Crop ``img`` so that the rim of ``dot`` is ``gap`` to ``gap`` + 1 px inside the new ``side`` edge;
    returns (image, centroids in the cropped frame, the exact gap)."""
    lo_u, lo_v, hi_u, hi_v = truth.bbox[dot]
    h, w = img.shape
    if side == "bottom":
        n = int(np.ceil(hi_v + gap + 0.5))
        return img[:n], truth.centroid_px, n - 0.5 - hi_v
    if side == "right":
        n = int(np.ceil(hi_u + gap + 0.5))
        return img[:, :n], truth.centroid_px, n - 0.5 - hi_u
    if side == "top":
        n = int(np.floor(lo_v - gap + 0.5))
        return img[n:], truth.centroid_px - [0, n], lo_v - (n - 0.5)
    n = int(np.floor(lo_u - gap + 0.5))
    return img[:, n:], truth.centroid_px - [n, 0], lo_u - (n - 0.5)


@pytest.fixture(scope="module")
def border_cases():
    """(gap, blur, error of the border dot, its quality, its quality in the uncropped view,
    errors of the view's dots)."""
    poses = synth.generate_poses(VGA, VGA_PARAMS, GRID, 4, seed=41, tilt_range_deg=(0.0, 60.0), fill=0.75,
                                 margin_px=16.0)
    sides = ("bottom", "right", "top", "left")
    out = []
    for k, pose in enumerate(poses):
        blur = (0.5, 0.9, 1.2, 1.5)[k]
        o = synth.RenderOptions(blur_sigma=blur, noise_sigma=2.0)
        r = synth.render_view(synth.dots_from_target(GRID), *pose, VGA_PARAMS, VGA, o, seed=410 + k)
        full = detect_target(r.image, GRID)
        assert full.found and len(full.ids) == GRID.n_points
        for j, side in enumerate(sides):
            # the dot nearest that side in this view
            c = r.truth.centroid_px
            dot = int({"bottom": np.argmax(c[:, 1]), "right": np.argmax(c[:, 0]), "top": np.argmin(c[:, 1]),
                       "left": np.argmin(c[:, 0])}[side])
            gap = (2.0, 3.8, 6.3, 9.0)[(k + j) % 4]
            img, truth, g = _crop(r.image, r.truth, dot, side, gap)
            det = detect_target(np.ascontiguousarray(img), GRID)
            assert det.found, (k, side, det.reason)
            ids = list(det.ids)
            assert dot in ids, (k, side, g, det.dropped)
            e = det.centre - truth[det.ids]
            out.append((g, blur, e[ids.index(dot)], det.quality[ids.index(dot)], float(full.quality[dot]), e))
    return out


def test_a_dot_2_to_10_px_clear_of_the_border_is_measured_within_0_02_px(border_cases):
    gaps = [c[0] for c in border_cases]
    assert min(gaps) >= 2.0 and min(gaps) < 2.5 and max(gaps) <= 10.0
    for g, blur, e, q, q_med, _ in border_cases:
        assert np.hypot(*e) < 0.02, (g, blur, e)
    # and the rest of each view as before
    allerr = np.vstack([c[5] for c in border_cases])
    assert np.sqrt(np.mean(np.sum(allerr ** 2, axis=1))) < 0.012


def test_border_dot_quality_reflects_the_clipped_window(border_cases):
    # the same dot in the uncropped view: where the border clips its edge band (2σ + 0.7 px)
    # it loses data, and where it clips the background ring the plane is less certain; its
    # predicted σ says so
    close = [(q, q_full) for g, blur, e, q, q_full, _ in border_cases if g < 2 * blur + 0.7]
    assert close and all(q > 1.02 * q_full for q, q_full in close), close
    far = [(q, q_full) for g, blur, e, q, q_full, _ in border_cases]
    assert all(q > 0.99 * q_full for q, q_full in far), far


def test_a_dot_cut_by_the_border_is_dropped():
    pose = synth.generate_poses(VGA, VGA_PARAMS, GRID, 1, seed=43, tilt_range_deg=(10.0, 30.0), fill=0.7,
                                margin_px=16.0)[0]
    r = synth.render_view(synth.dots_from_target(GRID), *pose, VGA_PARAMS, VGA,
                          synth.RenderOptions(blur_sigma=1.0, noise_sigma=2.0), seed=43)
    dot = int(np.argmax(r.truth.centroid_px[:, 1]))
    for gap in (-6.0, -2.0, 0.3):  # through the dot, its edge, just at the border
        img, truth, g = _crop(r.image, r.truth, dot, "bottom", gap)
        det = detect_target(np.ascontiguousarray(img), GRID)
        if det.found:
            assert dot not in det.ids
            assert "border" in dict(det.dropped)[dot]
            e = det.centre - truth[det.ids]
            assert np.abs(e).max() < 0.05

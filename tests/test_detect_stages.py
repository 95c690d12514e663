"""The stages of heikkila_cli/detect/ one by one, through their public functions, against
truths built here: images of ellipses rendered by this file (an analytic signed distance,
8×8 sub-cells per pixel, a Gaussian PSF applied before pixel integration, so the image's
area centroid is the ellipse's centre to < 1e-3 px, checked), noise of known σ, lattices of
points placed by hand-written projective maps with OpenCV's id order, and a cube seen
through a pinhole camera written out here.

Stages: image (to_grey, noise_sigma), candidates (find_candidates), centroid
(measure_dots), grid (identify), spatial (identify_seeded, identify_multigrid), overlay
(draw_overlay)."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from cli_util import REPO
from heikkila_cli.detect import Detection, detect_target
from heikkila_cli.detect.candidates import find_candidates
from heikkila_cli.detect.centroid import measure_dots
from heikkila_cli.detect.grid import identify
from heikkila_cli.detect.image import noise_sigma, to_grey
from heikkila_cli.detect.overlay import DROPPED, MEASURED, ROWS, draw_overlay
from heikkila_cli.detect.spatial import identify_multigrid, identify_seeded
from heikkila_cli.model.camera import Sensor
from heikkila_cli.targets import CircleGrid, target_from_dict

SUB = 8  # sub-cells per pixel side


def coverage(shape, ellipses, sigma=1.0, sub=SUB):
    """Fraction of each pixel covered by the ellipses (cx, cy, a, b, θ) (pixel centres at
    integer coordinates; θ: angle of the a axis from +u towards +v), seen through a Gaussian
    PSF of σ px applied before pixel integration. Each sub-cell's coverage is the linear
    ramp of the ellipse's signed distance across it (second-order exact)."""
    H, W = shape
    out = np.zeros(shape)
    o = (np.arange(sub) + 0.5) / sub - 0.5
    for cx, cy, a, b, th in ellipses:
        r = a + 2 + 4 * sigma
        x0, x1 = max(0, int(np.floor(cx - r))), min(W, int(np.ceil(cx + r)) + 1)
        y0, y1 = max(0, int(np.floor(cy - r))), min(H, int(np.ceil(cy + r)) + 1)
        xs = (np.arange(x0, x1)[:, None] + o[None]).ravel() - cx
        ys = (np.arange(y0, y1)[:, None] + o[None]).ravel() - cy
        c, s = np.cos(th), np.sin(th)
        X = xs[None, :] * c + ys[:, None] * s
        Y = -xs[None, :] * s + ys[:, None] * c
        g = np.sqrt((X / a) ** 2 + (Y / b) ** 2)
        grad = np.hypot(X / (a * a), Y / (b * b)) / np.maximum(g, 1e-12)
        d = (g - 1.0) / np.maximum(grad, 1e-12)  # signed distance to the rim (px), first order
        cell = np.clip(0.5 - d * sub, 0.0, 1.0).astype(np.float32)
        if sigma > 0:
            cell = cv2.GaussianBlur(cell, (0, 0), sigma * sub, borderType=cv2.BORDER_CONSTANT)
        out[y0:y1, x0:x1] += cell.reshape(y1 - y0, sub, x1 - x0, sub).mean(axis=(1, 3))
    return out


def _ellipses(rng, n=12, shape=(200, 260), spacing=60, a_range=(6, 16)):
    out = []
    cols = (shape[1] - 20) // spacing
    for k in range(n):
        cx = 40 + (k % cols) * spacing + rng.uniform(-3, 3)
        cy = 40 + (k // cols) * spacing + rng.uniform(-3, 3)
        a = rng.uniform(*a_range)
        out.append((cx, cy, a, a * rng.uniform(0.55, 1.0), rng.uniform(0, np.pi)))
    return out


@pytest.fixture(scope="module")
def scene():
    """12 ellipses, 6–16 px semi-major axis, σ = 1 px PSF, dark (contrast 120) on 180."""
    rng = np.random.default_rng(7)
    ell = _ellipses(rng)
    cov = coverage((200, 260), ell)
    return ell, cov


def _truth(ell):
    return np.array([[e[0], e[1]] for e in ell])


def test_renderer_area_centroid_is_the_ellipse_centre(scene):
    """The test's own renderer: each dot's coverage has the ellipse's area πab and its
    centre as area centroid (what measure_dots is compared with below)."""
    ell, cov = scene
    ys, xs = np.mgrid[0:cov.shape[0], 0:cov.shape[1]]
    for cx, cy, a, b, _ in ell:
        w = cov * ((xs - cx) ** 2 + (ys - cy) ** 2 < (a + 6) ** 2)
        assert abs(w.sum() / (np.pi * a * b) - 1) < 5e-4
        assert np.hypot((w * xs).sum() / w.sum() - cx, (w * ys).sum() / w.sum() - cy) < 1e-3


# --------------------------------------------------------------------------- image


def test_to_grey_8_bit_and_float():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (30, 40), dtype=np.uint8)
    kept = to_grey(a, keep_uint8=True)
    assert kept.dtype == np.uint8 and np.array_equal(kept, a)
    g = to_grey(a)
    assert g.dtype == np.float32 and g.shape == (30, 40) and np.array_equal(g, a.astype(np.float32))
    assert np.array_equal(to_grey(a[:, :, None]), g)  # (H, W, 1)
    f = rng.uniform(0, 1, (5, 6))
    assert np.allclose(to_grey(f), 255.0 * f, rtol=1e-6)  # floats ≤ 1 are 0…1
    assert np.allclose(to_grey(f * 200), 200 * f, rtol=1e-6)  # else 0…255
    bad = f.copy()
    bad[0, 0], bad[0, 1] = np.nan, np.inf
    out = to_grey(bad)
    assert out[0, 0] == 0 and out[0, 1] == 0 and np.isfinite(out).all()


def test_to_grey_16_bit_and_other_integers():
    a = np.array([[0, 257, 65535], [32768, 1, 514]], dtype=np.uint16)
    assert np.allclose(to_grey(a), a / 257.0, rtol=1e-6, atol=1e-6)  # 65535 → 255, 257 → 1
    i8 = np.array([[-128, 0, 127]], dtype=np.int8)
    assert np.allclose(to_grey(i8), [[0.0, 128.0, 255.0]], atol=1e-4)
    i32 = np.array([[np.iinfo(np.int32).min, np.iinfo(np.int32).max]], dtype=np.int32)
    assert np.allclose(to_grey(i32), [[0.0, 255.0]], atol=1e-3)


def test_to_grey_colour_is_rec601_luma_like_opencv():
    rng = np.random.default_rng(2)
    bgr = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    g = to_grey(bgr)
    b, gg, r = (bgr[:, :, k].astype(float) for k in range(3))
    assert np.allclose(g, 0.114 * b + 0.587 * gg + 0.299 * r, atol=1e-3)
    assert np.max(np.abs(g - cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))) <= 0.51  # OpenCV rounds to uint8
    bgra = np.dstack([bgr, rng.integers(0, 256, (20, 30), dtype=np.uint8)])
    assert np.array_equal(to_grey(bgra), g)  # alpha ignored
    assert np.allclose(to_grey(np.dstack([bgr[:, :, 0]] * 3)), bgr[:, :, 0], atol=1e-4)  # grey as colour: itself
    bgr16 = bgr.astype(np.uint16) * 257
    assert np.allclose(to_grey(bgr16), g, atol=1e-3)  # the same scale at 16 bits


@pytest.mark.parametrize("bad", [np.zeros((4, 4, 2)), np.zeros(5), np.zeros((0, 3)), np.zeros((2, 2, 2, 2))])
def test_to_grey_refuses_non_images(bad):
    with pytest.raises(ValueError):
        to_grey(bad)


@pytest.mark.parametrize("sigma", [0.7, 2.0, 6.0])
def test_noise_sigma_recovers_known_noise(sigma):
    """Flat image + a gentle ramp + dots, N(0, σ²) noise: within 6 % (the estimate rests on
    ~16 000 neighbour differences: its own scatter is ~1.5 %)."""
    rng = np.random.default_rng(int(sigma * 10))
    H, W = 512, 512
    yy, xx = np.mgrid[0:H, 0:W]
    base = 120.0 + 0.05 * xx - 0.03 * yy - 80.0 * coverage((H, W), _ellipses(rng, 20, (H, W), 110, (8, 14)), 1.0)
    est = noise_sigma((base + rng.normal(0, sigma, (H, W))).astype(np.float32))
    assert abs(est / sigma - 1) < 0.06, est
    assert noise_sigma(np.full((64, 64), 7.0, np.float32)) == 0.0


# ----------------------------------------------------------------------- candidates


def _blob_image(noise=2.0, seed=3):
    """Dark discs of radius 3…40 px, one dark ellipse, one disc cut by the left border, and
    two bright discs, on 150 with a ramp; σ-noise."""
    rng = np.random.default_rng(seed)
    dark = [(40.2, 40.7, 3.0, 3.0, 0.0), (100.5, 42.3, 6.0, 6.0, 0.0), (180.3, 50.8, 12.0, 12.0, 0.0),
            (300.6, 70.1, 40.0, 40.0, 0.0), (80.4, 150.2, 15.0, 8.0, 0.6), (60.3, 240.9, 20.0, 20.0, 0.0),
            (3.0, 130.0, 9.0, 9.0, 0.0)]  # the last one is cut by the border
    bright = [(200.0, 200.0, 10.0, 10.0, 0.0), (300.0, 240.0, 5.0, 5.0, 0.0)]
    H, W = 300, 400
    yy, xx = np.mgrid[0:H, 0:W]
    img = 150.0 + 0.04 * xx - 90.0 * coverage((H, W), dark) + 90.0 * coverage((H, W), bright)
    img += rng.normal(0, noise, (H, W))
    return img.astype(np.float32), dark, bright


@pytest.mark.parametrize("as_uint8", [False, True])
def test_candidates_find_the_dots_of_their_polarity(as_uint8):
    img, dark, bright = _blob_image()
    if as_uint8:
        img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    for polarity, want, other in (("dark-on-light", dark, bright), ("light-on-dark", bright, dark)):
        c = find_candidates(img, polarity)
        truth = _truth(want)
        d, i = cKDTree(c.centre).query(truth)
        assert len(set(i)) == len(want)
        r_true = np.sqrt([e[2] * e[3] for e in want])
        inside = truth[:, 0] - np.array([e[2] for e in want]) > 0
        # one candidate per dot; any other candidate touches the border
        # (flagged cut) or lies on the background, clear of every blob of either polarity
        # (8-bit: a bright halo between dark dots can pass the shape filters; see the report)
        extra = np.setdiff1d(np.arange(c.n), i)
        blobs = dark + bright
        clear = np.array([min(np.hypot(*(c.centre[k] - [e[0], e[1]])) - e[2] for e in blobs) > 2 for k in extra],
                         bool).reshape(-1)
        assert np.all(c.cut[extra] | clear), (polarity, c.centre[extra])
        assert len(extra) <= 2
        # a segmented region's centroid: within a pixel of the dot's (0.1 r for the large ones)
        assert np.all(d[inside] < np.maximum(1.0, 0.1 * r_true[inside])), d
        # radius √(area/π) of the thresholded region: from the dot's own up to 20 % + 1.5 px
        # more (the local-mean threshold sits near the foot of the blurred edge)
        got = c.radius[i][inside]
        assert np.all((got > r_true[inside]) & (got < 1.2 * r_true[inside] + 1.5)), got / r_true[inside]
        # the second moments are those of the shape: for a disc r²/4 on each axis, for the
        # ellipse its a²/4, b²/4 along its axes
        assert np.array_equal(c.cut[i], ~inside)
        assert np.allclose(c.area, np.pi * c.radius ** 2)
        assert c.noise == pytest.approx(2.0, rel=0.1)
        # no candidate near the other polarity's blobs
        assert np.all(cKDTree(c.centre).query(_truth(other))[0] > 5)
    c = find_candidates(img, "dark-on-light")
    k = int(np.argmin(np.hypot(*(c.centre - [80.4, 150.2]).T)))
    ev, evec = np.linalg.eigh(c.cov[k])
    assert np.sqrt(ev[1] / ev[0]) == pytest.approx(15 / 8, rel=0.15)
    major = evec[:, 1] * np.sign(evec[0, 1])
    assert abs(np.degrees(np.arctan2(major[1], major[0])) - np.degrees(0.6)) < 5


def test_candidates_skip_lines_and_noise():
    """A long dark line and a noise-only image give no candidates."""
    from heikkila_cli.detect.candidates import MAX_ASPECT

    rng = np.random.default_rng(4)
    img = np.full((200, 600), 150.0) + rng.normal(0, 2.0, (200, 600))
    assert find_candidates(img.astype(np.float32)).n == 0
    # a 560 × 3 px bar: more elongated than any dot seen edge on that candidates admit
    # (MAX_ASPECT, even after the coarse levels' blur widens it)
    assert 560 / 16 > MAX_ASPECT
    img[100:103, 20:580] -= 90.0
    assert find_candidates(img.astype(np.float32)).n == 0


# ------------------------------------------------------------------------- centroid


def _measure(grey, ell, polarity="dark-on-light", noise=0.1, others=None, others_cov=None):
    c = find_candidates(grey, polarity)
    _, i = cKDTree(c.centre).query(_truth(ell))
    return measure_dots(grey, polarity, c.centre[i], c.cov[i], others, others_cov, noise=noise)


def test_measure_dots_noise_free_against_the_analytic_centres(scene):
    """Area centroid to 3e-3 px (the renderer is right to ~8e-4; a 0.01 px bias is what the
    calibration would notice). The other measurements to what test_detect asks of them:
    area 3 %, contrast 5 %, the ellipse's axes to 0.25 px (what the measurement window
    needs) and the angle of eccentric ones to 1°; the blur is the σ = 1 px PSF plus the
    pixel's 1/12 px² (5 %). (Seen here: area 0.6–2 % low on every dot, semi-major axes
    0.05–0.2 px short, contrast of dots with b < 5 px 3–4 % low.)"""
    ell, cov = scene
    m = _measure((180.0 - 120.0 * cov).astype(np.float32), ell)
    assert m.ok.all(), m.reason
    err = np.hypot(*(m.centre - _truth(ell)).T)
    assert err.max() < 3e-3, err
    a, b = np.array([e[2] for e in ell]), np.array([e[3] for e in ell])
    assert np.all(m.ellipse[:, 0] >= m.ellipse[:, 1])
    assert np.abs(m.ellipse[:, 0] - a).max() < 0.25 and np.abs(m.ellipse[:, 1] - b).max() < 0.25
    assert np.allclose(m.area, np.pi * a * b, rtol=0.03)
    ecc = b / a < 0.8
    dang = (m.ellipse[:, 2] - np.degrees([e[4] for e in ell]) + 90) % 180 - 90
    assert np.all(np.abs(dang[ecc]) < 1.0), dang
    assert np.allclose(m.contrast, 120.0, rtol=0.05)
    big = b > 6
    assert np.allclose(m.contrast[big], 120.0, rtol=0.005)  # a dot whose core is flat: exact
    assert np.allclose(m.blur, np.sqrt(1.0 + 1.0 / 12.0), rtol=0.05), m.blur
    assert np.all(m.quality > 0)


def test_measure_dots_light_on_dark_and_uneven_background(scene):
    """Bright dots on a background that is a tilted plane (40 grey levels across): the ring's
    plane fit takes it out; centres as before."""
    ell, cov = scene
    yy, xx = np.mgrid[0:cov.shape[0], 0:cov.shape[1]]
    grey = (40.0 + 0.12 * xx + 0.08 * yy + 100.0 * cov).astype(np.float32)
    m = _measure(grey, ell, "light-on-dark")
    assert m.ok.all(), m.reason
    assert np.hypot(*(m.centre - _truth(ell)).T).max() < 3e-3
    assert np.allclose(m.contrast, 100.0, rtol=0.05)


def test_measure_dots_drops_cut_and_cluttered_dots():
    """A dot cut by the image border and one with another blob inside its window are
    dropped, each with a reason; a clear dot beside them is measured."""
    ell = [(4.0, 60.0, 10.0, 10.0, 0.0), (80.0, 60.0, 10.0, 10.0, 0.0), (160.0, 60.0, 10.0, 10.0, 0.0)]
    clutter = (160.0, 80.5, 4.0, 4.0, 0.0)  # 0.5 px of gap below the third dot
    cov = coverage((120, 200), ell + [clutter])
    grey = (180.0 - 120.0 * cov).astype(np.float32)
    c = find_candidates(grey)
    _, i = cKDTree(c.centre).query(_truth(ell))
    _, j = cKDTree(c.centre).query([[160.0, 80.5]])
    m = measure_dots(grey, "dark-on-light", c.centre[i], c.cov[i], c.centre[j], c.cov[j], noise=0.1)
    assert m.reason[0] and "border" in m.reason[0]
    assert m.reason[1] is None and np.hypot(*(m.centre[1] - [80.0, 60.0])) < 3e-3
    assert m.reason[2] is not None and np.isnan(m.centre[2]).all()
    assert list(m.ok) == [False, True, False]


def test_quality_predicts_the_scatter_over_noise_seeds(scene):
    """σ_n = 3 grey levels (contrast 120): the radial RMS of the centres' scatter over 24
    noise seeds (12 dots, 288 radial samples: its own uncertainty ~4 %) is what ``quality``
    predicts, within 25 % (a per-axis σ reported as radial would be √2 off)."""
    ell, cov = scene
    clean = (180.0 - 120.0 * cov).astype(np.float32)
    c = find_candidates(clean)
    _, i = cKDTree(c.centre).query(_truth(ell))
    ref = measure_dots(clean, "dark-on-light", c.centre[i], c.cov[i], noise=3.0)
    rng = np.random.default_rng(11)
    d2, q, offsets = [], [], []
    for _ in range(24):
        noisy = clean + rng.normal(0, 3.0, clean.shape).astype(np.float32)
        m = measure_dots(noisy, "dark-on-light", c.centre[i], c.cov[i], noise=3.0)
        assert m.ok.all()
        d2.append(np.sum((m.centre - ref.centre) ** 2, axis=1))
        offsets.append(m.centre - ref.centre)
        q.append(m.quality)
    rms = float(np.sqrt(np.mean(d2)))
    predicted = float(np.sqrt(np.mean(np.square(q))))
    print(f"quality {predicted:.4f} px, scatter {rms:.4f} px")
    assert 0.8 < predicted / rms < 1.25, (predicted, rms)
    # the noisy centres scatter about the noise-free ones without bias: their mean offset is
    # within 3 standard errors (rms/√24 per dot, radial)
    assert np.all(np.hypot(*(np.mean(offsets, axis=0) - 0).T) < 3 * rms / np.sqrt(24))


# ----------------------------------------------------------------------------- grid


def _homography(theta_deg, scale=30.0, shift=(300.0, 250.0), persp=(4e-4, -2e-4)):
    t = np.radians(theta_deg)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]) * scale
    H = np.eye(3)
    H[:2, :2] = R
    H[:2, 2] = shift
    H[2, :2] = persp
    return H


def _project(H, xy):
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:]


def _grid_candidates(target, H, rng, drop=(), jitter=0.05):
    """Image points of the target's dots (object xy in spacing units through H), shuffled:
    (centres, radii, cut, true id per candidate)."""
    xy = target.object_points()[:, :2] / target.spacing_mm
    uv = _project(H, xy)
    keep = np.setdiff1d(np.arange(target.n_points), drop)
    perm = rng.permutation(keep)
    uv = uv[perm] + rng.normal(0, jitter, (len(perm), 2))
    r = np.full(len(perm), 6.0) * (target.radii()[perm] / target.dot_radius_mm)
    return uv, r, np.zeros(len(perm), bool), perm


@pytest.mark.parametrize("theta", [0.0, 33.0, 90.0, 181.0, 250.0])
def test_asymmetric_grid_ids_under_any_rotation(theta):
    """OpenCV's 4 × 11 asymmetric grid has no rotational symmetry: every dot gets its true id
    whatever the in-plane rotation (and a mild perspective)."""
    target = CircleGrid("asymmetric-circle-grid", 11, 4, 20.0, 5.0)
    rng = np.random.default_rng(int(theta))
    uv, r, cut, true_id = _grid_candidates(target, _homography(theta, scale=22.0), rng)
    m = identify(uv, r, cut, target)
    assert m.index is not None, m.reason
    assert not m.partial
    assert np.array_equal(true_id[m.index], np.arange(target.n_points))


@pytest.mark.parametrize("theta", [10.0, 170.0, 200.0, -20.0])
def test_symmetric_grid_takes_opencvs_order_among_its_symmetries(theta):
    """A 5 × 7 symmetric grid maps onto itself by a 180° turn, so the ids are the true ones or
    the turned ones (id ↔ N−1−id); OpenCV's convention picks the one whose rows run to the
    right in the image: seen turned by 170° or 200°, the turned ids."""
    target = CircleGrid("symmetric-circle-grid", 5, 7, 15.0, 4.0)
    rng = np.random.default_rng(5)
    uv, r, cut, true_id = _grid_candidates(target, _homography(theta), rng)
    m = identify(uv, r, cut, target)
    assert m.index is not None, m.reason
    turned = abs(((theta + 180) % 360) - 180) > 90
    want = np.arange(35)[::-1] if turned else np.arange(35)
    assert np.array_equal(true_id[m.index], want)
    p = uv[m.index].reshape(5, 7, 2)
    assert np.all(p[:, -1, 0] > p[:, 0, 0])  # every row runs to the right


def test_square_grid_rotations_resolved_by_a_marker():
    """A square 6 × 6 grid has 4 rotations; a marker (larger dot) at id 0 fixes them: id 0 is
    the marker seen at any of the 4 rotations."""
    target = target_from_dict({"type": "symmetric-circle-grid", "rows": 6, "cols": 6, "spacing_mm": 10.0,
                               "dot_radius_mm": 2.0, "markers": [{"id": 0, "radius_mm": 3.5}]}, "t.yaml")
    for theta in (5.0, 95.0, 185.0, 275.0):
        rng = np.random.default_rng(int(theta))
        uv, r, cut, true_id = _grid_candidates(target, _homography(theta), rng)
        m = identify(uv, r, cut, target)
        assert m.index is not None, (theta, m.reason)
        assert np.array_equal(true_id[m.index], np.arange(36)), theta


def test_grid_ambiguous_and_missing_cases():
    target = CircleGrid("symmetric-circle-grid", 4, 5, 10.0, 2.0)
    rng = np.random.default_rng(9)
    # a lattice of 5 × 6 dots holds the 4 × 5 grid in several places: refused as ambiguous
    big = CircleGrid("symmetric-circle-grid", 5, 6, 10.0, 2.0)
    uv, r, cut, _ = _grid_candidates(big, _homography(8.0), rng)
    m = identify(uv, r, cut, target, min_dots=None)
    assert m.index is None and m.reason.startswith("ambiguous"), m.reason
    # too few candidates
    uv, r, cut, _ = _grid_candidates(target, _homography(8.0), rng, drop=range(12))
    m = identify(uv, r, cut, target, min_dots=None)
    assert m.index is None and "8 dot candidates, the target has 20 dots" in m.reason
    assert identify(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool), target).reason == "no dots found"
    # scattered points: no lattice
    pts = rng.uniform(0, 500, (40, 2))
    m = identify(pts, np.full(40, 5.0), np.zeros(40, bool), target)
    assert m.index is None and m.reason.startswith("target not found")


def test_partial_grid_placed_by_its_marker():
    """An 8 × 10 grid with a marker at id 0, its last 3 columns out of view: placed (partial)
    with the true ids of the visible dots and −1 for the others."""
    target = target_from_dict({"type": "symmetric-circle-grid", "rows": 8, "cols": 10, "spacing_mm": 10.0,
                               "dot_radius_mm": 2.0, "markers": [{"id": 0, "radius_mm": 3.5}]}, "t.yaml")
    hidden = [i * 10 + j for i in range(8) for j in (7, 8, 9)]
    rng = np.random.default_rng(12)
    uv, r, cut, true_id = _grid_candidates(target, _homography(160.0), rng, drop=hidden)
    m = identify(uv, r, cut, target)
    assert m.index is not None and m.partial, m.reason
    seen = m.index >= 0
    assert np.array_equal(np.flatnonzero(~seen), hidden)
    assert np.array_equal(true_id[m.index[seen]], np.flatnonzero(seen))
    # without the marker the same part fits 4 places along the rows: not placed
    plain = CircleGrid("symmetric-circle-grid", 8, 10, 10.0, 2.0)
    m = identify(uv, np.full(len(uv), 6.0), cut, plain)
    assert m.index is None


# --------------------------------------------------------------------------- spatial


SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")


def _look_at(eye, centre):
    z = np.asarray(centre, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ eye


def _cube_view(target, f=8.5, distance=420.0):
    """The cube seen through a pinhole (f mm, the sensor's D_u, D_v, centred principal point):
    pixels of the dots that face the camera (normal · (eye − X) > 0), and the visible rows."""
    X, N = target.object_points(), target.normals()
    centre = np.array([70.0, 70.0, 70.0])
    eye = centre + np.array([1.0, 0.9, 0.8]) / np.linalg.norm([1.0, 0.9, 0.8]) * distance
    R, t = _look_at(eye, centre)
    xc = X @ R.T + t
    u = f * SONY.Du * xc[:, 0] / xc[:, 2] + 384.0
    v = f * SONY.Dv * xc[:, 1] / xc[:, 2] + 288.0
    vis = np.einsum("ij,ij->i", N, eye - X) > 0
    return np.column_stack([u, v]), vis


@pytest.fixture(scope="module")
def cube3():
    return target_from_dict(_load_yaml(os.path.join(REPO, "configs", "targets", "cube3_8x8.yaml")), "cube3")


def _load_yaml(p):
    from heikkila_cli.artefacts import load_data
    return load_data(p)


def test_identify_seeded_on_a_cube(cube3):
    """192 dots on three faces, all three seen; 6 seeds (2 per face) off by ~2 px; candidates
    shuffled. Every visible dot gets its candidate, the hidden ones none."""
    uv, vis = _cube_view(cube3)
    assert vis.all()  # the corner view shows all three faces
    rng = np.random.default_rng(21)
    perm = rng.permutation(len(uv))
    cand = uv[perm] + rng.normal(0, 0.05, (len(uv), 2))
    seeds = {i: uv[i] + rng.normal(0, 1.5, 2) for i in (0, 63, 64, 127, 128, 191)}
    m = identify_seeded(cand, cube3, seeds, SONY)
    assert m.index is not None, m.reason
    assert np.array_equal(perm[m.index], np.arange(192))
    assert m.rms_px < 0.5 and set(m.seed_error) == set(seeds)
    assert all(e < 5 for e in m.seed_error.values())


def test_identify_seeded_refuses_bad_seeds(cube3):
    uv, _ = _cube_view(cube3)
    seeds = {i: uv[i] for i in (0, 63, 64, 127, 128, 191)}
    m = identify_seeded(uv, cube3, {k: seeds[k] for k in (0, 63, 64, 127, 128)}, SONY)
    assert m.index is None and "5 seeds" in m.reason
    m = identify_seeded(uv, cube3, {i: uv[i] for i in (0, 7, 56, 63, 9, 18)}, SONY)  # one face only
    assert m.index is None and "coplanar" in m.reason
    m = identify_seeded(uv, cube3, {**seeds, 999: (1.0, 1.0)}, SONY)
    assert m.index is None and "seed id 999" in m.reason
    wrong = dict(seeds)
    wrong[63] = uv[62]  # id 63 given at id 62's dot
    m = identify_seeded(uv, cube3, wrong, SONY)
    assert m.index is None  # never a silently wrong assignment
    assert "63" in m.reason


def test_identify_multigrid_without_seeds(cube3):
    """The three faces' lattices are found and assigned to the faces (the off-centre grids
    break the cube's symmetry): every dot's true id."""
    uv, _ = _cube_view(cube3)
    rng = np.random.default_rng(22)
    perm = rng.permutation(len(uv))
    cand = uv[perm] + rng.normal(0, 0.05, (len(uv), 2))
    # radius and second moments of a dot's image, roughly: 4 mm at ~420 mm, f = 8.5 mm
    r = np.full(len(uv), 4.0 * 8.5 * SONY.Du / 420.0)
    cov = np.tile(np.eye(2) * r[0] ** 2 / 4, (len(uv), 1, 1))
    m = identify_multigrid(cand, r, np.zeros(len(uv), bool), cov, cube3, SONY)
    assert m.index is not None, m.reason
    assert np.array_equal(perm[m.index], np.arange(192))


# --------------------------------------------------------------------------- overlay


def test_overlay_draws_the_detection():
    """A BGR uint8 image of the input's size; the input's grey levels where nothing is
    drawn; measured dots' ellipses in green joined in id order, a dropped dot's cross in red,
    the legend darkening a corner."""
    grey = np.full((300, 400), 90.0, np.float32)
    cand = find_candidates((180.0 - 120.0 * coverage((300, 400), [(150.0, 150.0, 10.0, 10.0, 0.0)]))
                           .astype(np.float32))
    assert cand.n == 1
    det = Detection(True, ids=np.array([0, 1]), centre=np.array([[150.0, 150.0], [250.0, 150.0]]),
                    ellipse=np.array([[10.0, 10.0, 0.0], [12.0, 8.0, 30.0]]), candidates=cand,
                    dropped=[(2, "cut by the image border")], dropped_at=np.array([[380.0, 280.0]]))
    target = CircleGrid("symmetric-circle-grid", 2, 2, 10.0, 2.0)
    img = draw_overlay(grey, det, target)
    assert img.shape == (300, 400, 3) and img.dtype == np.uint8
    green = np.all(img == MEASURED, axis=2)
    red = np.all(img == DROPPED, axis=2)
    # the green ellipse of dot 0 passes through (150 ± 10, 150) and (150, 150 ± 10)
    for x, y in ((160, 150), (140, 150), (150, 160), (150, 140)):
        assert green[y - 1:y + 2, x - 1:x + 2].any(), (x, y)
    assert not green[150, 150 + 5] and not green[100, 150]
    assert red[275:286, 375:386].any()  # the dropped dot's cross
    # (the ids' labels are drawn in the same red, beside their dots: see the report)
    ys, xs = np.nonzero(red)
    near_label = (np.abs(ys - 146) < 12) & (((xs > 150) & (xs < 170)) | ((xs > 250) & (xs < 270)))
    near_cross = (np.abs(ys - 280) <= 6) & (np.abs(xs - 380) <= 6)
    in_legend = (ys < 80) & (xs < 160)  # its "dropped" entry
    assert np.all(near_label | near_cross | in_legend)
    assert in_legend.any() and near_cross.any()
    assert np.all(img[150, 200] == ROWS)  # the rows' polyline from dot 0 to dot 1
    assert np.all(img[250, 100] == 90)  # nothing drawn: the grey level in all channels
    assert np.count_nonzero(np.all(img == 90, axis=2)) > 0.8 * img.shape[0] * img.shape[1]
    assert np.all(img[0, :5] < 90) and np.median(img[:60, :120]) < 90  # the legend: a dark box in a corner
    # a failed view: an image of the right size, the input untouched
    failed = draw_overlay(grey, Detection(False, "target not found"), target)
    assert failed.shape == (300, 400, 3) and np.all(grey == 90.0)
    assert np.all(failed[250, 100] == 90)


# --------------------------------------------------------------------- the stages together


def test_detect_target_on_a_rendered_grid_gives_opencv_ids_and_centres():
    """The stages end to end on a 5 × 7 asymmetric grid rendered by this file (ellipses under
    an affine map, so each dot's image is an exact ellipse whose centre is the mapped dot
    centre): every id, centres within 3e-3 px noise-free."""
    target = CircleGrid("asymmetric-circle-grid", 5, 7, 10.0, 3.0)
    A = np.array([[2.2, 0.5], [-0.4, 1.9]])  # px per mm
    obj = target.object_points()[:, :2]
    centres = obj @ A.T
    centres += 30.0 - centres.min(axis=0)
    # the image of a circle of radius ρ under x ↦ A·x is the ellipse with axes ρ·(singular values)
    U, S, _ = np.linalg.svd(A)
    theta = np.arctan2(U[1, 0], U[0, 0])
    ell = [(u, v, 3.0 * S[0], 3.0 * S[1], theta) for u, v in centres]
    shape = (int(centres[:, 1].max() + 40), int(centres[:, 0].max() + 40))
    grey = (200.0 - 150.0 * coverage(shape, ell)).astype(np.float32)
    det = detect_target(grey, target)
    assert det.found, det.reason
    assert np.array_equal(det.ids, np.arange(target.n_points))
    assert np.hypot(*(det.centre - centres).T).max() < 3e-3

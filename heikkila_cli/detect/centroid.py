"""Dot centres: the area centroid of each dot's image, measured without bias of its own.

For a dot whose image is a region D of constant grey level on a background, blurred by any
point-symmetric blur and sampled by area-integrating pixels, the grey-level centroid of the
intensity deficit (background − image), taken over a window that holds the whole blurred
dot, equals the area centroid of D: blur and pixel integration conserve the first moments.
So the only things to get right are the background (a plane fitted in a ring around the
window, for uneven illumination) and the window (the dot's ellipse grown by its blur).

The second moments of the deficit are those of D plus the blur variance s (per axis); with
the area A = Σ deficit / contrast and det(Σ_D) = (A/4π)² for an ellipse, s follows, and with
it the geometric ellipse (axes a, b, angle) and the window margin.

Dots whose window leaves the image, overlaps a blob that is not a grid dot, or holds
structure that a dot does not have, are dropped with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtr

TAIL = 3.0  # window margin in blur σ beyond the dot's edge
TAIL_PX = 1.0  # plus this many pixels
RING_MIN = 5.0  # background ring width, pixels (at least)
RING_MAX = 1200  # ring pixels used for the plane fit (thinned evenly beyond)


@dataclass
class DotMeasurement:
    centre: np.ndarray  # (N, 2) px, NaN where dropped
    ellipse: np.ndarray  # (N, 3) semi-axes a ≥ b (px) and angle of a (deg, image axes)
    area: np.ndarray  # (N,) px²
    contrast: np.ndarray  # (N,) grey levels (0…255 scale)
    quality: np.ndarray  # (N,) predicted 1-σ centre error (px) from the image noise
    blur: np.ndarray  # (N,) blur σ (px) seen in the dot's moments (includes pixel size)
    reason: list  # (N,) None or why the dot was dropped

    @property
    def ok(self) -> np.ndarray:
        return np.array([r is None for r in self.reason], bool)


def measure_dots(grey: np.ndarray, polarity: str, centre: np.ndarray, cov: np.ndarray,
                 others: np.ndarray | None = None, others_cov: np.ndarray | None = None,
                 noise: float = 1.0) -> DotMeasurement:
    """Measure dots (initial centres (N, 2) and region second moments (N, 2, 2)).

    ``others`` (M, 2) / ``others_cov`` (M, 2, 2): blobs that are not grid dots (clutter);
    a dot whose edge band they reach is dropped.

    Pass 1 takes the plain deficit centroid over a generous window (blur guess 2 px; large
    dots on a 2×2-mean pyramid level) to get each dot's geometry, contrast and blur; the
    view's blur is the median. Pass 2 (:func:`_band_pass`) uses that blur: pixels farther
    than ``BAND``·σ from the dot's edge take the value of the blurred-ellipse model (C inside,
    0 outside, Gaussian tails) instead of their noisy grey levels. Only the edge band carries
    information about the centroid; the model's misfit outside it is a tiny, centrally
    symmetric fraction of a tail, and the noise of the core and of the far background is gone.
    """
    n = len(centre)
    sign = 1.0 if polarity == "dark-on-light" else -1.0
    others = np.zeros((0, 2)) if others is None else np.asarray(others, float)
    others_cov = np.zeros((0, 2, 2)) if others_cov is None else np.asarray(others_cov, float)
    allc = np.vstack([centre, others]).astype(float)
    allcov = np.concatenate([cov, others_cov]).astype(float)
    st = _State(allc.copy(), allcov.copy(), n)
    # pass 1 for large dots on 2×2-averaged images (level L: 2^L × 2^L pixel means, an exact
    # pixel integration at 2^L times the pixel size, so centroid and moments are those of
    # the full image), at the level where the dot's semi-minor axis is 8–16 pixels
    minor = 2.0 * np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, 0], 0.0)) if n else np.zeros(0)
    level = np.clip(np.floor(np.log2(np.maximum(minor, 1e-9) / PASS1_MINOR)), 0, PASS1_MAX_LEVEL).astype(int)
    levels = {0: (grey, st)}
    img = grey
    for L in range(1, int(level.max(initial=0)) + 1):
        h2, w2 = img.shape[0] // 2, img.shape[1] // 2
        img = cv2.resize(img[:2 * h2, :2 * w2], (w2, h2), interpolation=cv2.INTER_AREA)
        f = 2.0 ** L
        levels[L] = (img, _State((allc - (f - 1) / 2.0) / f, allcov / (f * f), n))
    def plain(k, s_full):
        L = int(level[k])
        img_l, st_l = levels[L]
        f = 2.0 ** L
        # at full resolution; the segmented region's ellipse is rough (up to a pixel or two
        # too large), so here only a dot clearly cut is dropped, and pass 2 decides
        if _cut_by_border(st.c[k], st.cov[k], grey.shape[1], grey.shape[0], clear=-1.5):
            return {"reason": "cut by the image border"}
        r = _plain_pass(img_l, sign, k, st_l, (s_full + (f * f - 1) / 12.0) / (f * f), noise / f)
        if L and r.get("centre") is not None:
            r["centre"] = f * r["centre"] + (f - 1) / 2.0
            r["geo_cov"] = f * f * r["geo_cov"]
            r["mcov"] = f * f * r["mcov"]
            r["s"] = None if r.get("s") is None else f * f * r["s"] - (f * f - 1) / 12.0
        return r

    # a first blur estimate from a few dots with a generous window (σ 2 px), then the other
    # dots with a window fitted to that blur (smaller windows, fewer neighbours in reach)
    first: list = [None] * n
    probe = list(range(0, n, max(1, n // PROBE_DOTS)))
    for k in probe:
        first[k] = plain(k, 4.0)
    s_probe = [first[k]["s"] for k in probe if first[k].get("s") is not None and first[k]["s"] > 0]
    s_guess = min(4.0, (1.5 ** 2) * float(np.median(s_probe))) if s_probe else 4.0
    for k in range(n):
        if first[k] is None:
            first[k] = plain(k, s_guess)
    s_view = [r["s"] for r in first if r.get("s") is not None and r["s"] > 0]
    s_all = float(np.clip(np.median(s_view), 0.1, None)) if s_view else 4.0
    for k, r in enumerate(first):
        if r.get("centre") is None:
            continue
        if r.get("s") is None or not 0.25 * s_all < r["s"] < 4.0 * s_all:
            # no usable blur of its own (small or noisy dot): the view's blur sets its ellipse
            geo = r["mcov"] - s_all * np.eye(2)
            if np.linalg.eigvalsh(geo)[0] <= 0.05:
                # a window that the border clips and no shape left: the dot is cut
                first[k] = {"reason": "cut by the image border" if r.get("clipped") else
                            "dot too small for the blur to measure its shape"}
                continue
            r["geo_cov"] = geo
        st.update(k, r["centre"], r["geo_cov"])
    # dots without background of their own (a dense grid, a marker close to its neighbours):
    # measured by _dense_pass, from where the segmentation put them
    dense = [k for k in range(n) if first[k].get("reason") in DENSE_REASONS]
    for k in dense:
        first[k] = {"dense": True}
    out = []
    H, W = grey.shape
    for k in range(n):
        if first[k].get("centre") is None:
            out.append(first[k])
            continue
        r = _band_pass(grey, sign, k, st, s_all, noise, first[k]["contrast"])
        if r.get("centre") is not None and abs(r["area_model_ratio"] - 1.0) > 0.05:
            # the model's ellipse was off: once more with the ellipse the band pass found
            st.update(k, r["centre"], r["geo_cov"])
            r = _band_pass(grey, sign, k, st, s_all, noise, r["contrast"])
        for _ in range(CLIPPED_ITER):
            # part of the edge band lies beyond the border and takes the model's value: the
            # model must sit where the visible part says, so repeat until it does
            if r.get("centre") is None or not r["clipped"]:
                break
            moved = float(np.hypot(*(r["centre"] - st.c[k])))
            st.update(k, r["centre"], r["geo_cov"])
            if moved < 1e-4:
                break
            r = _band_pass(grey, sign, k, st, s_all, noise, r["contrast"])
        if r.get("centre") is not None and r["clipped"] and _cut_by_border(r["centre"], r["geo_cov"], W, H):
            r = {"reason": "cut by the image border"}
        if r.get("reason") in DENSE_REASONS:
            dense.append(k)
            r = {"dense": True}
        out.append(r)
    if dense:
        s_dense = _dense_rounds(grey, sign, sorted(dense), st, s_all if s_view else None, noise, out)
        for k in dense:
            first[k] = {"s": s_dense}
    meas = DotMeasurement(np.full((n, 2), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan),
                          np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan), [None] * n)
    for k, r in enumerate(out):
        if r.get("reason"):
            meas.reason[k] = r["reason"]
            continue
        meas.centre[k] = r["centre"]
        meas.ellipse[k] = r["ellipse"]
        meas.area[k] = r["area"]
        meas.contrast[k] = r["contrast"]
        meas.quality[k] = r["quality"]
        s_dot = first[k].get("s")
        meas.blur[k] = np.sqrt(s_dot if s_dot is not None and s_dot > 0 else s_all)
    return meas


DENSE_REASONS = ("no background visible around the dot", "clutter in the background ring around the dot",
                 "a neighbouring dot is too close (edges overlap when blurred)",
                 "clutter (another blob) in the dot's window")
DENSE_ROUNDS = 3  # dense passes over all dense dots (their neighbours' models improve each time) …
DENSE_MAX_ROUNDS = 12  # … and at most this many for the dots still moving
DENSE_SETTLED = 1e-3  # px: a dense dot that moves less than this in a round has settled
DENSE_CONVERGED = 0.01  # px: a dense dot that still moves this much in the last round is dropped
DENSE_S0 = 1.0  # px²: blur variance to start from when no dot of the view has background of its own


def _dense_rounds(grey, sign, dense, st, s_view, noise, out):
    """Measure the dense dots ``dense`` (indices) by :func:`_dense_pass` in rounds: each round
    measures every one of them with the neighbours' ellipses of the round before (so the
    result does not depend on the order), then updates them. Without a blur from dots with
    background of their own (``s_view`` None), the blur is the median of the dense dots' own
    estimates of the round before. Writes the results into ``out``; returns the blur used."""
    s = DENSE_S0 if s_view is None else s_view
    res: dict = {}
    moved: dict = {}
    last: dict = {}
    todo = list(dense)
    for rnd in range(DENSE_MAX_ROUNDS):
        # the first rounds re-measure every dense dot (and settle the blur); later ones only
        # those still moving
        new = {k: _dense_pass(grey, sign, k, st, s, noise) for k in todo}
        res.update(new)
        good = [k for k in todo if new[k].get("centre") is not None]
        for k in good:
            step = new[k]["centre"] - st.c[k]
            if k in last and float(step @ last[k]) < 0:
                # turning back: the pixel sets of the fit change with the position and make a
                # two-cycle of a few thousandths of a pixel; half steps settle in between
                step = 0.5 * step
                new[k]["centre"] = st.c[k] + step
            last[k] = step
            moved[k] = float(np.hypot(*step))
            st.update(k, new[k]["centre"], new[k]["geo_cov"])
        if s_view is None and rnd < DENSE_ROUNDS - 1:
            est = [new[k]["s"] for k in good if new[k].get("s") is not None]
            if est:
                s = float(np.clip(np.median(est), 0.1, 9.0))
        if rnd >= DENSE_ROUNDS - 1:
            todo = [k for k in good if moved[k] > DENSE_SETTLED]
            if not todo:
                break
    for k in dense:
        if res[k].get("centre") is not None and moved.get(k, 0.0) > DENSE_CONVERGED:
            # still moving in the last round: its start (or a neighbour's) was far off
            out[k] = {"reason": "the dense-grid fit did not settle (a neighbour or the start was far off)"}
        else:
            out[k] = res[k]
    return s


def _dense_pass(grey, sign, k, st, s, noise):
    """A dot whose neighbours leave no background ring (a dense grid): background and
    contrast from a joint fit, and the centroid as in :func:`_band_pass`.

    In the dot's cell (the pixels nearer to its edge than to any other blob's, up to the blur
    margin), the image is modelled as a plane minus C times the blurred ellipses of the dot
    and of its neighbours, v = a + b·x + c·y − C·(M_k + Σ M_j): linear in (a, b, c, C), fitted
    by least squares, where the gaps between the dots (blurred, never at the background
    level) and the dot's core pin down the plane and C. The neighbours' tails are then taken
    out of the data, and the edge band of the dot inside its cell gives the centroid update
    (the model stands in elsewhere). The plane's covariance goes into the quality: a gap of
    a few pixels fits it worse than a ring, and the quality says so.
    """
    H, W = grey.shape
    if _cut_by_border(st.c[k], st.cov[k], W, H):
        return {"reason": "cut by the image border"}
    c, geo, sig, margin, band, a_ax, b_ax, ring, half, (x0, x1, y0, y1), q = _dot_window(st, k, s, grey.shape, 0)
    dx = (np.arange(x0, x1 + 1) - c[0]).astype(np.float32)[None, :]
    dy = (np.arange(y0, y1 + 1) - c[1]).astype(np.float32)[:, None]
    dx, dy = np.broadcast_arrays(dx, dy)
    d_k = _edge_distance(dx, dy, q)
    vals = grey[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
    d_other = np.full(d_k.shape, np.inf, np.float32)
    m_other = np.zeros(d_k.shape)
    for j in st.tree.query_ball_point(c, half + st.reach + margin):
        if j == k or np.hypot(*(st.c[j] - c)) > a_ax + 2.0 * margin + st.major[j] + 1.0:
            continue
        dj = _edge_distance(dx + np.float32(c[0] - st.c[j][0]), dy + np.float32(c[1] - st.c[j][1]), st.qinv[j])
        if not st.is_dot[j]:
            if np.any((dj <= margin) & (d_k <= margin)):
                return {"reason": "a blob that is not a grid dot (or a grid dot not found) overlaps the dot's window"}
            continue
        np.minimum(d_other, dj, out=d_other)
        m_other += ndtr(-dj.astype(np.float64) / sig)
    cell = (d_k <= margin) & (d_k <= d_other)
    m_k = ndtr(-d_k.astype(np.float64) / sig)
    # the fit: the cell's pixels, thinned evenly to RING_MAX·2
    fy, fx = np.nonzero(cell)
    if len(fx) < 30:
        return {"reason": "no background visible around the dot"}
    step = max(1, len(fx) // (2 * RING_MAX))
    fy, fx = fy[::step], fx[::step]
    px, py = dx[fy, fx].astype(np.float64), dy[fy, fx].astype(np.float64)
    mm = m_k[fy, fx] + m_other[fy, fx]
    v = vals[fy, fx]
    # nuisance columns: the dot's model moved (x, y) and grown, so that a dot not yet where
    # the model is cannot tilt or lift the plane (its edge signal is not background)
    gx = q[0, 0] * px + q[0, 1] * py
    gy = q[0, 1] * px + q[1, 1] * py
    gn = np.maximum(np.hypot(gx, gy), 1e-12)
    phi = np.exp(-0.5 * (d_k[fy, fx].astype(np.float64) / sig) ** 2) / (np.sqrt(2.0 * np.pi) * sig)
    A = np.column_stack([np.ones(len(v)), px, py, -sign * mm, -sign * phi * gx / gn, -sign * phi * gy / gn,
                         -sign * phi])
    keep = np.ones(len(v), bool)
    for _ in range(2):
        sol, *_ = np.linalg.lstsq(A[keep], v[keep], rcond=None)
        r = v - A @ sol
        sd = max(float(np.sqrt(np.mean(r[keep] ** 2))), 1e-3)
        keep = np.abs(r) <= max(4.0 * sd, 4.0 * noise, 1.0)
        if np.count_nonzero(keep) < 0.9 * len(v):
            return {"reason": "clutter in the dot's window (dense grid)"}
    contrast = float(sol[3])
    if not np.isfinite(contrast) or contrast <= 4.0 * sd:
        return {"reason": "dot contrast too low"}
    cov_fit = sd * sd * np.linalg.inv(A[keep].T @ A[keep])
    bg_cov = cov_fit[:3, :3]
    # the dot's deficit in its edge band (inside its cell and the image), neighbours taken out
    in_band = (np.abs(d_k) <= band) & (d_k <= d_other)
    by_, bx_ = np.nonzero(in_band)
    bx, by = dx[by_, bx_].astype(np.float64), dy[by_, bx_].astype(np.float64)
    plane = sol[0] + sol[1] * bx + sol[2] * by
    w = sign * (plane - vals[by_, bx_]) - contrast * m_other[by_, bx_]
    delta = w - contrast * m_k[by_, bx_]
    m0 = contrast * 4.0 * np.pi * np.sqrt(max(np.linalg.det(geo), 1e-12))
    total = m0 + float(delta.sum())
    if not np.isfinite(total) or total <= 0:
        return {"reason": "dot contrast too low"}
    shift = np.array([(delta * bx).sum(), (delta * by).sum()]) / total
    second = m0 * (geo + s * np.eye(2)) + np.array(
        [[(delta * bx * bx).sum(), (delta * bx * by).sum()], [(delta * bx * by).sum(), (delta * by * by).sum()]])
    mcov = second / total - np.outer(shift, shift)
    area = total / contrast
    s_dot = _blur_variance(mcov, area)
    geo_new = mcov - s * np.eye(2)
    ev2, evec2 = np.linalg.eigh(geo_new)
    if ev2[0] <= 0.05:
        return {"reason": "dot too small for the blur to measure its shape"}
    ang = float(np.degrees(np.arctan2(evec2[1, 1], evec2[0, 1])))
    ang = (ang + 90.0) % 180.0 - 90.0
    return {"centre": c + shift, "geo_cov": geo_new, "area": area, "contrast": contrast, "s": s_dot,
            "quality": _quality(bx, by, total, sd, bg_cov), "clipped": False, "dense": True,
            "ellipse": np.array([2.0 * np.sqrt(ev2[1]), 2.0 * np.sqrt(ev2[0]), ang])}


PASS1_MINOR = 8.0  # px: pass 1 runs where the dot's semi-minor axis is at least this (level px)
PASS1_MAX_LEVEL = 3
CLIPPED_ITER = 6  # band passes for a dot whose edge band the border clips
PROBE_DOTS = 12  # dots measured first, with a generous window, for a first blur estimate


def _band_pass(grey, sign, k, st, s, noise, contrast):
    """Pass 2: the centroid from the edge band's data and the blurred-ellipse model elsewhere.

    With the model M = C·(1_E ∗ G_s) centred on the current estimate c, the window's moments
    are the model's (analytic: C·A_E, centre c, C·A_E·(Σ_E + s·I)) plus Σ_band (w − M)·(…):
    only the band's pixels are visited.
    """
    H, W = grey.shape
    if _cut_by_border(st.c[k], st.cov[k], W, H):
        return {"reason": "cut by the image border"}
    c, geo, sig, margin, band, a_ax, b_ax, ring, half, (x0, x1, y0, y1), q = _dot_window(st, k, s, grey.shape, 2)
    dxr = (np.arange(x0, x1 + 1) - c[0]).astype(np.float32)
    dyr = (np.arange(y0, y1 + 1) - c[1]).astype(np.float32)
    qf = q.astype(np.float32)
    r2 = (qf[0, 0] * dxr * dxr)[None, :] + (2.0 * qf[0, 1] * dyr)[:, None] * dxr[None, :] \
        + (qf[1, 1] * dyr * dyr)[:, None]
    lo = max(1.0 - (band + 1.0) / b_ax, 0.0)
    hi = 1.0 + (margin + 2 * ring + 1.0) / b_ax
    # a window that the border clips: band pixels outside the image take the model's value
    ext = 2.0 * np.sqrt(np.maximum(np.diag(geo), 0.0)) + band
    clipped = bool(c[0] - ext[0] < 0 or c[1] - ext[1] < 0 or c[0] + ext[0] > W - 1 or c[1] + ext[1] > H - 1)
    iy, ix = np.nonzero((r2 >= np.float32(lo * lo)) & (r2 <= np.float32(hi * hi)))
    dx, dy = dxr[ix], dyr[iy]
    d_k = _edge_distance(dx, dy, q)
    vals = grey[iy + y0, ix + x0].astype(np.float64)
    near = st.tree.query_ball_point(c, half + st.reach + margin)
    d_other = None
    in_band = np.abs(d_k) <= band
    for j in near:
        if j == k or np.hypot(*(st.c[j] - c)) > a_ax + 2.0 * margin + 2 * ring + st.major[j] + 1.0:
            continue
        dj = _edge_distance(dx + np.float32(c[0] - st.c[j][0]), dy + np.float32(c[1] - st.c[j][1]), st.qinv[j])
        if not st.is_dot[j] and np.any((dj <= margin) & in_band):
            return {"reason": "a blob that is not a grid dot (or a grid dot not found) overlaps the dot's window"}
        if st.is_dot[j] and np.any((dj <= band) & in_band):
            return {"reason": "a neighbouring dot is too close (edges overlap when blurred)"}
        d_other = dj if d_other is None else np.minimum(d_other, dj)
    ringm = _ring(d_k, d_other, margin, band, ring)
    if ringm is None:
        return {"reason": "no background visible around the dot"}
    bg, resid_sd, bg_cov = _background(dx[ringm].astype(np.float64), dy[ringm].astype(np.float64), vals[ringm],
                                       noise)
    if bg is None:
        return {"reason": "clutter in the background ring around the dot"}
    bx, by = dx[in_band].astype(np.float64), dy[in_band].astype(np.float64)
    w = _deficit(sign, bg, bx, by, vals[in_band])
    model = ndtr(-d_k[in_band].astype(np.float64) / sig)
    # contrast: the core's mean where the dot has a core, else a least-squares fit of the model
    core_y, core_x = np.nonzero(r2 < np.float32(max(1.0 - (band + 1.0) / b_ax, 0.0) ** 2))
    if len(core_x) >= 20:
        step = max(1, len(core_x) // 400)
        cx, cy = dxr[core_x[::step]].astype(np.float64), dyr[core_y[::step]].astype(np.float64)
        contrast = float(np.mean(_deficit(sign, bg, cx, cy, grey[core_y[::step] + y0, core_x[::step] + x0])))
    else:
        contrast = float((w * model).sum() / max((model * model).sum(), 1e-12))
    if not np.isfinite(contrast) or contrast <= 4.0 * resid_sd:
        return {"reason": "dot contrast too low"}
    delta = w - contrast * model
    m0 = contrast * 4.0 * np.pi * np.sqrt(max(np.linalg.det(geo), 1e-12))
    total = m0 + float(delta.sum())
    if not np.isfinite(total) or total <= 0:
        return {"reason": "dot contrast too low"}
    shift = np.array([(delta * bx).sum(), (delta * by).sum()]) / total
    c_new = c + shift
    second = m0 * (geo + s * np.eye(2)) + np.array(
        [[(delta * bx * bx).sum(), (delta * bx * by).sum()], [(delta * bx * by).sum(), (delta * by * by).sum()]])
    mcov = second / total - np.outer(shift, shift)
    geo_new = mcov - s * np.eye(2)
    ev2, evec2 = np.linalg.eigh(geo_new)
    ev2 = np.maximum(ev2, 0.0)
    ang = float(np.degrees(np.arctan2(evec2[1, 1], evec2[0, 1])))
    ang = (ang + 90.0) % 180.0 - 90.0
    quality = _quality(bx, by, total, resid_sd, bg_cov)
    return {"centre": c_new, "geo_cov": geo_new, "area": total / contrast, "contrast": contrast,
            "area_model_ratio": total / m0, "clipped": clipped,
            "quality": quality, "ellipse": np.array([2.0 * np.sqrt(ev2[1]), 2.0 * np.sqrt(ev2[0]), ang])}


class _State:
    """Centres, geometric second moments and derived ellipse data of all blobs."""

    def __init__(self, c, cov, n_dots):
        self.c = c
        self.cov = cov
        self.is_dot = np.arange(len(c)) < n_dots
        self.qinv = np.linalg.inv(4.0 * cov)
        self.major = 2.0 * np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, 1], 0.25))
        self.tree = cKDTree(c)
        self.reach = float(self.major.max()) if len(c) else 0.0

    def update(self, k, c, cov):
        self.c[k] = c
        self.cov[k] = cov
        self.qinv[k] = np.linalg.inv(4.0 * cov)
        self.major[k] = 2.0 * np.sqrt(max(np.linalg.eigvalsh(cov)[1], 0.25))


def _edge_distance(dx, dy, q):
    """Signed distance (px, negative inside) of points from the ellipse xᵀ·q·x = 1, to first
    order in the distance from the boundary and exact for circles: (ρ − 1)·ρ/|q·x|."""
    q = np.asarray(q, np.float32)
    qx = q[0, 0] * dx + q[0, 1] * dy
    qy = q[0, 1] * dx + q[1, 1] * dy
    r2 = dx * qx
    r2 += dy * qy
    np.maximum(r2, np.float32(1e-12), out=r2)
    rho = np.sqrt(r2)
    g = qx * qx
    g += qy * qy
    np.maximum(g, np.float32(1e-20), out=g)
    rho -= np.float32(1.0)
    rho *= np.sqrt(r2 / g)
    return rho


BAND = 2.0  # pass 2: data within BAND·σ + BAND_PX of the edge, model elsewhere
BAND_PX = 0.7


def _plain_pass(grey, sign, k, st: _State, s, noise):
    """Pass 1: the plain deficit centroid over the window (the dot's ellipse grown by the
    blur margin, shared with neighbouring dots along the line of equal edge distance), with
    the blur variance, geometric ellipse, contrast and area it implies."""
    H, W = grey.shape
    c, gcov, sig, margin, band, a_ax, _, ring, half, (x0, x1, y0, y1), q = _dot_window(st, k, s, grey.shape, 1)
    # only a dot that is itself cut is dropped; a window that the border clips gives a
    # rough start (its blur is not used), which pass 2 refines
    ext = 2.0 * np.sqrt(np.maximum(np.diag(gcov), 0.0)) + margin
    clipped = bool(c[0] - ext[0] < 0 or c[1] - ext[1] < 0 or c[0] + ext[0] > W - 1 or c[1] + ext[1] > H - 1)
    patch = grey[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
    dx = (np.arange(x0, x1 + 1) - c[0]).astype(np.float32)[None, :]
    dy = (np.arange(y0, y1 + 1) - c[1]).astype(np.float32)[:, None]
    dx, dy = np.broadcast_arrays(dx, dy)
    d_k = _edge_distance(dx, dy, q)
    # other blobs whose blurred extent may reach this patch
    d_other = None
    for j in st.tree.query_ball_point(c, half + st.reach + margin):
        if j == k or np.hypot(*(st.c[j] - c)) > a_ax + 2.0 * margin + ring + st.major[j] + 1.0:
            continue
        dj = _edge_distance(dx + np.float32(c[0] - st.c[j][0]), dy + np.float32(c[1] - st.c[j][1]), st.qinv[j])
        if not st.is_dot[j] and np.any((dj <= margin) & (d_k <= margin)):
            return {"reason": "a blob that is not a grid dot (or a grid dot not found) overlaps the dot's window"}
        d_other = dj if d_other is None else np.minimum(d_other, dj)
    if d_other is None:
        window = d_k <= margin
        ringm = (d_k > margin) & (d_k <= margin + ring)
    else:
        window = (d_k <= margin) & (d_k <= d_other)
        ringm = _ring(d_k, d_other, margin, band, ring)
    if ringm is None or np.count_nonzero(ringm) < 12:
        return {"reason": "no background visible around the dot"}
    bg, resid_sd, _ = _background(dx[ringm].astype(np.float64), dy[ringm].astype(np.float64), patch[ringm], noise)
    if bg is None:
        return {"reason": "clutter in the background ring around the dot"}
    wx, wy, dkw = dx[window].astype(np.float64), dy[window].astype(np.float64), d_k[window]
    w = _deficit(sign, bg, wx, wy, patch[window])
    core = dkw < -margin
    if np.count_nonzero(core) >= 5:
        contrast = float(np.mean(w[core]))
    else:
        wimg = np.zeros(patch.shape)
        wimg[window] = w
        contrast = float(cv2.blur(wimg, (3, 3)).max())
    if not np.isfinite(contrast) or contrast <= 4.0 * max(resid_sd, 1e-3):
        return {"reason": "dot contrast too low"}
    reason = _clutter_in_window(w / contrast, window, patch.shape)
    if reason:
        return {"reason": reason}
    total = float(w.sum())
    if total <= 0:
        return {"reason": "dot contrast too low"}
    mx = float((w * wx).sum() / total)
    my = float((w * wy).sum() / total)
    ex, ey = wx - mx, wy - my
    mcov = np.array([[(w * ex * ex).sum(), (w * ex * ey).sum()],
                     [(w * ex * ey).sum(), (w * ey * ey).sum()]]) / total
    area = total / contrast
    s_dot = None if clipped else _blur_variance(mcov, area)
    geo = mcov - (s if s_dot is None else s_dot) * np.eye(2)
    if np.linalg.eigvalsh(geo)[0] <= 0.0:
        geo = mcov - 0.5 * np.linalg.eigvalsh(mcov)[0] * np.eye(2)
    return {"centre": c + np.array([mx, my]), "geo_cov": geo, "area": area, "contrast": contrast, "s": s_dot,
            "mcov": mcov, "clipped": clipped}


BORDER_CLEAR = 1.0  # px: a dot whose edge comes closer than this to the image's edge is cut


def _dot_window(st, k, s, shape, rings: int):
    """Dot ``k``'s window for a pass at blur variance ``s``: its centre and second-moment
    matrix (copies), the blur σ, the tail margin and edge band (px), the ellipse's axes
    a ≥ b, the background ring's width, the window's half size (axis + margin + ``rings``
    ring widths + 1 px), its bounds (x0, x1, y0, y1) clipped to the image, and the quadratic
    form q of the ellipse (x·q·x = 1 on its edge)."""
    H, W = shape
    c = st.c[k].copy()
    geo = st.cov[k].copy()
    sig = np.sqrt(max(s, 0.01))
    margin = TAIL * sig + TAIL_PX
    band = BAND * sig + BAND_PX
    ev, evec = np.linalg.eigh(geo)
    ev = np.maximum(ev, 0.25)
    a_ax, b_ax = 2.0 * np.sqrt(ev[1]), 2.0 * np.sqrt(ev[0])
    ring = max(RING_MIN, 0.1 * np.sqrt(a_ax * b_ax))
    half = a_ax + margin + rings * ring + 1.0 if rings else a_ax + margin + 1.0
    x0, x1 = max(int(np.floor(c[0] - half)), 0), min(int(np.ceil(c[0] + half)), W - 1)
    y0, y1 = max(int(np.floor(c[1] - half)), 0), min(int(np.ceil(c[1] + half)), H - 1)
    q = np.linalg.inv(4.0 * (evec * ev) @ evec.T)
    return c, geo, sig, margin, band, a_ax, b_ax, ring, half, (x0, x1, y0, y1), q


def _cut_by_border(c, geo, W, H, clear: float = BORDER_CLEAR) -> bool:
    """The dot itself (its ellipse, second moments ``geo``) reaches within ``clear`` px of
    the image's edge (−0.5 … W − 0.5 in pixel-centre coordinates)."""
    ext = 2.0 * np.sqrt(np.maximum(np.diag(geo), 0.0)) + clear
    return bool(c[0] - ext[0] < -0.5 or c[1] - ext[1] < -0.5 or c[0] + ext[0] > W - 0.5 or c[1] + ext[1] > H - 0.5)


def _deficit(sign, bg, x, y, values):
    """The dot's intensity deficit against the background plane (grey levels at the dot's
    centre). Dark dots on a light background: relative to the local background, which makes
    it exactly proportional to the coverage under multiplicative (uneven) illumination.
    Light dots on a dark background: the plain difference (a dark background is mostly
    offset, and dividing by it would amplify noise)."""
    b = bg[0] + bg[1] * x + bg[2] * y
    if sign > 0:
        return (b - values) * (bg[0] / np.maximum(b, 1e-6)) if bg[0] > 1.0 else b - values
    return values - b


def _ring(d_k, d_other, margin, band, ring):
    """Background pixels around a dot: beyond its window, clear of other blobs' windows; in a
    dense (foreshortened) grid, closer in (beyond the edge bands) when nothing else is left."""
    for inner, width, clear in ((margin, ring, margin), (margin, 2 * ring, margin), (band, 2 * ring, band)):
        m = (d_k > inner) & (d_k <= inner + width)
        if d_other is not None:
            m &= d_other > clear
        if np.count_nonzero(m) >= 12:
            return m
    return None


def _clutter_in_window(wn, window, shape):
    """A reason when the normalised deficit in the window is not one elliptic dot: bright
    spots, a second blob, or a blob touching the dot (its half-contrast region then departs
    from its own moment ellipse by more than ~1.5 px somewhere)."""
    wimg = np.zeros(shape)
    wimg[window] = wn
    if np.count_nonzero(wimg < -0.5) >= 3:
        return "clutter (a bright spot) in the dot's window"
    nlab, lab = cv2.connectedComponents((wimg > 0.5).astype(np.uint8), connectivity=8)
    if nlab < 2:
        return "dot contrast too low"
    sizes = np.bincount(lab.ravel(), minlength=nlab)[1:]
    if np.count_nonzero(sizes >= 3) > 1:
        return "clutter (another blob) in the dot's window"
    main = (lab == 1 + int(np.argmax(sizes))).astype(np.uint8)
    m = cv2.moments(main, binaryImage=True)
    a = m["m00"]
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / a + np.eye(2) / 12.0
    ev = np.linalg.eigvalsh(cov)
    if ev[0] <= 0:
        return "clutter in the dot's window"
    q = np.linalg.inv(4.0 * cov)
    cx, cy = m["m10"] / a, m["m01"] / a
    r = 2.0 * np.sqrt(ev[1]) + 3.0
    x0, x1 = max(int(cx - r), 0), min(int(cx + r) + 2, shape[1])
    y0, y1 = max(int(cy - r), 0), min(int(cy + r) + 2, shape[0])
    dx = (np.arange(x0, x1) - cx).astype(np.float32)[None, :]
    dy = (np.arange(y0, y1) - cy).astype(np.float32)[:, None]
    dx, dy = np.broadcast_arrays(dx, dy)
    d = _edge_distance(dx, dy, q)
    sub = main[y0:y1, x0:x1] > 0
    tol = 1.5
    outside = np.count_nonzero(main) - np.count_nonzero(sub & (d <= tol))
    missing = np.count_nonzero(~sub & (d < -tol) & window[y0:y1, x0:x1])
    limit = max(4, 0.01 * a)
    if outside > limit:
        return "clutter touching the dot (its image is not an ellipse)"
    if missing > limit:
        return "dot partly hidden (its image is not an ellipse)"
    return None


def _quality(bx, by, total, resid_sd, bg_cov):
    """Predicted 1-σ (radial) centre error: the image noise over the edge band's pixels
    (bx, by: offsets from the centre), plus the error of the background plane fitted in the
    ring (covariance ``bg_cov`` of its coefficients a, b, c), which shifts the centroid by
    Σ_band (a + b·x + c·y)·(x, y) / total. A ring clipped by the border or reduced to the
    gaps of a dense grid fits the plane worse, and says so here."""
    q2 = max(resid_sd, 0.29) ** 2 * float((bx * bx + by * by).sum()) / (total * total)
    if bg_cov is not None:
        sx, sy = float(bx.sum()), float(by.sum())
        sxx, sxy, syy = float((bx * bx).sum()), float((bx * by).sum()), float((by * by).sum())
        J = np.array([[sx, sxx, sxy], [sy, sxy, syy]]) / total
        q2 += float(np.trace(J @ bg_cov @ J.T))
    return float(np.sqrt(q2))


def _blur_variance(mcov, area):
    """Per-axis variance s with det(mcov − s·I) = (area/4π)² (smaller root), or None."""
    k2 = (area / (4.0 * np.pi)) ** 2
    tr = mcov[0, 0] + mcov[1, 1]
    det = mcov[0, 0] * mcov[1, 1] - mcov[0, 1] ** 2
    disc = tr * tr - 4.0 * (det - k2)
    if disc < 0:
        return None
    s = 0.5 * (tr - np.sqrt(disc))
    return float(s) if s > 0 else None


def _background(rx, ry, rv, noise):
    """Plane a + b·x + c·y through the ring's grey levels, with outlier rejection (residuals
    beyond 4 robust σ, at least 4× the image noise, are refitted without).

    Returns (coefficients, residual σ, covariance of the coefficients), or (None, 0, None)
    when more than a tenth of the ring is not background (clutter).
    """
    if len(rv) > RING_MAX:  # thin the ring evenly
        step = int(np.ceil(len(rv) / RING_MAX))
        rx, ry, rv = rx[::step], ry[::step], rv[::step]
    n = len(rv)
    use_plane = n >= 30 and rx.max() - rx.min() > 4.0 and ry.max() - ry.min() > 4.0
    A = np.column_stack([np.ones(n), rx, ry]) if use_plane else np.ones((n, 1))
    sol = np.linalg.solve(A.T @ A, A.T @ rv)
    r = rv - A @ sol
    lim = max(4.0 * 1.4826 * float(np.median(np.abs(r))), 4.0 * noise, 1.0)
    keep = np.abs(r) <= lim
    n_keep = int(np.count_nonzero(keep))
    if n_keep < n:
        if n_keep < max(10, 0.9 * n):
            return None, 0.0, None
        Ak = A[keep]
        sol = np.linalg.solve(Ak.T @ Ak, Ak.T @ rv[keep])
        r = rv - A @ sol
        keep = np.abs(r) <= lim
        if np.count_nonzero(keep) < max(10, 0.9 * n):
            return None, 0.0, None
    rk = r[keep] if n_keep < n else r
    coef = np.zeros(3)
    coef[:len(sol)] = sol
    sd = max(float(np.sqrt(rk @ rk / len(rk))), 1e-3)
    Au = A[keep] if n_keep < n else A
    cov = np.zeros((3, 3))
    cov[:len(sol), :len(sol)] = sd * sd * np.linalg.inv(Au.T @ Au)
    return coef, sd, cov

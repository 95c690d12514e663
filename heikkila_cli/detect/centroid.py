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

TAIL = 3.0  # window margin in blur σ beyond the dot's edge
TAIL_PX = 1.0  # plus this many pixels
RING_MIN = 3.0  # background ring width, pixels (at least)
ITERATIONS = 2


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
    a dot whose window they reach is dropped.
    """
    n = len(centre)
    sign = 1.0 if polarity == "dark-on-light" else -1.0
    others = np.zeros((0, 2)) if others is None else np.asarray(others, float)
    others_cov = np.zeros((0, 2, 2)) if others_cov is None else np.asarray(others_cov, float)
    allc = np.vstack([centre, others])
    allcov = np.concatenate([cov, others_cov])
    is_dot = np.arange(len(allc)) < n
    tree = cKDTree(allc)
    axes0 = 2.0 * np.sqrt(np.maximum(np.linalg.eigvalsh(allcov)[:, 1], 0.25))
    reach = float(axes0.max())
    # pass 1 with a generous blur guess, pass 2 with the view's blur
    s_guess = np.full(n, 2.0 ** 2)
    first = [_measure_one(grey, sign, k, centre, cov, s_guess[k], allc, allcov, is_dot, tree, reach, noise)
             for k in range(n)]
    s_view = [r["s"] for r in first if r.get("s") is not None]
    s_all = float(np.median(s_view)) if s_view else 2.0 ** 2
    geo_c = centre.copy()
    geo_cov = cov.copy()
    for k, r in enumerate(first):
        if r.get("centre") is not None:
            geo_c[k] = r["centre"]
            geo_cov[k] = r["geo_cov"]
    allc2 = np.vstack([geo_c, others])
    allcov2 = np.concatenate([geo_cov, others_cov])
    out = [_measure_one(grey, sign, k, geo_c, geo_cov, s_all, allc2, allcov2, is_dot, tree, reach, noise)
           for k in range(n)]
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
        meas.blur[k] = np.sqrt(max(r["s"], 0.0)) if r.get("s") is not None else np.sqrt(s_all)
    return meas


def _edge_distance(dx, dy, qinv):
    """Approximate distance (px) of points from an ellipse's boundary along rays from its
    centre (negative inside); ``qinv`` = (4Σ)⁻¹ so that the boundary is xᵀ·qinv·x = 1."""
    r2 = qinv[0, 0] * dx * dx + 2.0 * qinv[0, 1] * dx * dy + qinv[1, 1] * dy * dy
    rho = np.sqrt(np.maximum(r2, 1e-12))
    return np.hypot(dx, dy) * (1.0 - 1.0 / rho)


def _measure_one(grey, sign, k, centre, cov, s, allc, allcov, is_dot, tree, reach, noise):
    H, W = grey.shape
    c = np.asarray(centre[k], float).copy()
    gcov = np.asarray(cov[k], float).copy()
    sig = np.sqrt(max(s, 0.05))
    res: dict = {}
    for it in range(ITERATIONS):
        ev, evec = np.linalg.eigh(gcov)
        ev = np.maximum(ev, 0.25)
        a_ax = 2.0 * np.sqrt(ev[1])
        b_ax = 2.0 * np.sqrt(ev[0])
        margin = TAIL * sig + TAIL_PX
        ring = max(RING_MIN, 0.25 * np.sqrt(a_ax * b_ax))
        half = a_ax + margin + ring + 1.0
        x0, x1 = int(np.floor(c[0] - half)), int(np.ceil(c[0] + half))
        y0, y1 = int(np.floor(c[1] - half)), int(np.ceil(c[1] + half))
        if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
            # the dot itself or its blur reaching the border loses mass: drop it
            if (c[0] - a_ax - margin < 0 or c[1] - a_ax - margin < 0
                    or c[0] + a_ax + margin > W - 1 or c[1] + a_ax + margin > H - 1):
                return {"reason": "cut by the image border"}
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W - 1), min(y1, H - 1)
        patch = grey[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        dx = xs - c[0]
        dy = ys - c[1]
        qinv = np.linalg.inv(4.0 * (evec * ev) @ evec.T)
        d_k = _edge_distance(dx, dy, qinv)
        # other blobs near this one
        near = tree.query_ball_point(c, half + reach + 2.0 * margin + 2.0)
        d_other = np.full(patch.shape, np.inf)
        clutter_reach = np.zeros(patch.shape, bool)
        for j in near:
            if j == k:
                continue
            ej = np.linalg.eigvalsh(allcov[j])
            qj = np.linalg.inv(4.0 * allcov[j])
            dj = _edge_distance(xs - allc[j][0], ys - allc[j][1], qj)
            if not is_dot[j]:
                clutter_reach |= dj <= margin
            d_other = np.minimum(d_other, dj)
            del ej
        window = (d_k <= margin) & (d_k <= d_other)
        if np.any(window & clutter_reach):
            return {"reason": "a blob that is not a grid dot overlaps the dot's window"}
        ringm = (d_k > margin) & (d_k <= margin + ring) & (d_other > margin)
        if np.count_nonzero(ringm) < 12:
            ringm = (d_k > margin) & (d_k <= margin + 2 * ring) & (d_other > margin)
            if np.count_nonzero(ringm) < 12:
                return {"reason": "no background visible around the dot"}
        # background plane, robust
        rx, ry, rv = dx[ringm], dy[ringm], patch[ringm]
        bg, resid_sd, outliers = _background(rx, ry, rv, noise)
        if bg is None:
            return {"reason": "clutter in the background ring around the dot"}
        wx, wy = dx[window], dy[window]
        w = sign * (bg[0] + bg[1] * wx + bg[2] * wy - patch[window])
        core = d_k[window] < -margin
        if np.count_nonzero(core) >= 5:
            contrast = float(np.mean(w[core]))
        else:
            wimg = np.zeros(patch.shape)
            wimg[window] = w
            contrast = float(cv2.blur(wimg, (3, 3)).max())
        if not np.isfinite(contrast) or contrast <= 4.0 * max(resid_sd, 1e-3):
            return {"reason": "dot contrast too low"}
        # clutter inside the window: bright spots, or dark structure not part of the dot
        wimg = np.zeros(patch.shape)
        wimg[window] = w / contrast
        if np.count_nonzero(wimg < -0.5) >= 3:
            return {"reason": "clutter (a bright spot) in the dot's window"}
        nlab, lab = cv2.connectedComponents((wimg > 0.5).astype(np.uint8), connectivity=8)
        if nlab > 2:
            sizes = np.bincount(lab.ravel(), minlength=nlab)[1:]
            if np.count_nonzero(sizes >= 3) > 1:
                return {"reason": "clutter (another blob) in the dot's window"}
        total = float(w.sum())
        if total <= 0:
            return {"reason": "dot contrast too low"}
        mx = float((w * wx).sum() / total)
        my = float((w * wy).sum() / total)
        ex, ey = wx - mx, wy - my
        mcov = np.array([[(w * ex * ex).sum(), (w * ex * ey).sum()],
                         [(w * ex * ey).sum(), (w * ey * ey).sum()]]) / total
        c = c + np.array([mx, my])
        area = total / contrast
        s_dot = _blur_variance(mcov, area)
        s_use = s if s_dot is None else s_dot
        geo = mcov - s_use * np.eye(2)
        if np.linalg.eigvalsh(geo)[0] <= 0.0:
            geo = mcov - 0.5 * np.linalg.eigvalsh(mcov)[0] * np.eye(2)
        gcov = geo
        quality = resid_sd * np.sqrt(float((ex * ex + ey * ey).sum())) / total
        res = {"centre": c.copy(), "geo_cov": geo, "area": area, "contrast": contrast,
               "quality": quality, "s": s_dot, "outliers": outliers}
    ev, evec = np.linalg.eigh(res["geo_cov"])
    ev = np.maximum(ev, 0.0)
    ang = float(np.degrees(np.arctan2(evec[1, 1], evec[0, 1])))
    ang = (ang + 90.0) % 180.0 - 90.0
    res["ellipse"] = np.array([2.0 * np.sqrt(ev[1]), 2.0 * np.sqrt(ev[0]), ang])
    res["contrast"] = res["contrast"]
    return res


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
    """Plane a + b·x + c·y through the ring's grey levels, with outlier rejection.

    Returns (coefficients, residual σ, outlier fraction) or (None, …) when too much of the ring
    is not background.
    """
    spread = np.array([np.ptp(rx), np.ptp(ry)]) if len(rx) else np.zeros(2)
    use_plane = len(rx) >= 30 and spread.min() > 4.0
    keep = np.ones(len(rv), bool)
    coef = np.array([np.median(rv), 0.0, 0.0])
    for _ in range(3):
        if use_plane:
            A = np.column_stack([np.ones(int(keep.sum())), rx[keep], ry[keep]])
            coef, *_ = np.linalg.lstsq(A, rv[keep], rcond=None)
        else:
            coef = np.array([np.mean(rv[keep]), 0.0, 0.0])
        r = rv - (coef[0] + coef[1] * rx + coef[2] * ry)
        mad = 1.4826 * np.median(np.abs(r[keep]))
        lim = max(4.0 * mad, 4.0 * noise, 1.0)
        new = np.abs(r) <= lim
        if np.array_equal(new, keep):
            break
        keep = new
    frac = 1.0 - keep.mean()
    if frac > 0.1 or keep.sum() < 10:
        return None, 0.0, frac
    sd = float(np.std(r[keep])) if keep.sum() > 3 else float(noise)
    return coef, max(sd, 1e-3), float(frac)

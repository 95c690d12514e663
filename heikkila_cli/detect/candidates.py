"""Dot candidates: local-contrast segmentation on an image pyramid, connected components,
and shape filters.

Each pyramid level is thresholded against its local mean (a box filter of a fixed size in
level pixels), so dots from a few pixels up to several hundred pixels across are found in
the level where they are between ~3 and ~25 level pixels wide. There is no upper limit on a
dot's size other than the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from heikkila_cli.detect.image import noise_sigma
from heikkila_cli.model.kernels import _kernel

BOX = 41  # local-mean window, level pixels
MIN_AREA = 7  # level pixels
MIN_LEVEL_SIZE = 24  # smallest pyramid level (pixels along its short side)
MAX_ASPECT = 12.0  # longest / shortest axis of a candidate (a circle seen ~85° off its normal)


@dataclass
class Candidates:
    """Blobs that may be dots (full-resolution pixel units).

    centre (N, 2) [u, v]; cov (N, 2, 2) second central moments of the segmented region;
    area (N,); radius (N,) √(area/π); cut (N,) bool: region touches the image border;
    noise: the image's noise σ (grey levels). Every candidate passed the shape filters; those
    that identification does not take as grid dots are clutter to measurement (a dot whose
    window they reach is dropped).
    """

    centre: np.ndarray
    cov: np.ndarray
    area: np.ndarray
    radius: np.ndarray
    cut: np.ndarray
    noise: float

    @property
    def n(self) -> int:
        return int(len(self.area))


def find_candidates(grey: np.ndarray, polarity: str = "dark-on-light", max_levels: int = 8,
                    first_level: int = 0) -> Candidates:
    """Segment dot candidates in a float grey image (0…255 scale).

    Levels below ``first_level`` are skipped (level 1 already finds dots from ~6 px across;
    level 0 costs as much as all the others together).
    """
    sign = -1.0 if polarity == "dark-on-light" else 1.0
    f = grey
    h, w = f.shape
    sigma0 = noise_sigma(grey)
    rows = []
    level_img = f
    scale = 1
    for level in range(max_levels):
        if min(level_img.shape) < MIN_LEVEL_SIZE:
            break
        if level >= first_level:
            sig = sigma0 / scale  # pyrDown averages ~ scale² pixels
            thresh = max(4.0 * sig, 1.0)
            rows.extend(_level_blobs(level_img, sign, thresh, scale))
        level_img = cv2.pyrDown(level_img)
        scale *= 2
    return _merge(rows, sigma0)


def _level_blobs(f: np.ndarray, sign: float, thresh: float, scale: int) -> list:
    """Connected regions that stand out of the local mean by more than ``thresh`` (in the
    dots' direction ``sign``), filtered by area and ellipse fill."""
    box = min(BOX, (min(f.shape) // 2) * 2 + 1)
    if f.dtype == np.uint8:
        # the same local-mean test, in OpenCV's 8-bit adaptive threshold (mean rounded)
        t = float(np.ceil(thresh))
        if sign < 0:
            mask = cv2.adaptiveThreshold(f, 1, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, box, t)
        else:
            mask = cv2.adaptiveThreshold(f, 1, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, box, -t)
        return _components(mask, scale)
    mean = cv2.boxFilter(f, -1, (box, box), borderType=cv2.BORDER_REFLECT)
    if sign < 0:
        mask = cv2.compare(mean, f + np.float32(thresh), cv2.CMP_GT)
    else:
        mask = cv2.compare(f, mean + np.float32(thresh), cv2.CMP_GT)
    mask = (mask > 0).view(np.uint8) if mask.dtype != np.uint8 else (mask // 255)
    return _components(mask, scale)


def _components(mask: np.ndarray, scale: int) -> list:
    n, labels = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return []
    # OpenCV's own statistics cost five times its labelling; one compiled pass gives them and
    # the moments (exact integer sums, relative to each box's corner, as cv2.moments has them)
    st = _label_stats(labels, n)[1:]
    area, x0, y0, x1, y1 = st[:, 0], st[:, 1], st[:, 2], st[:, 3], st[:, 4]
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    H, W = mask.shape
    keep = (area >= MIN_AREA) & (bw < W) & (bh < H) & (area >= 0.25 * bw * bh)
    a, x0, y0, bw, bh, m10, m01, m20, m11, m02 = (v[keep] for v in (area, x0, y0, bw, bh, *st[:, 5:].T))
    cx, cy = m10 / a, m01 / a
    cxx, cxy, cyy = (m20 - m10 * cx) / a + 1.0 / 12.0, (m11 - m10 * cy) / a, (m02 - m01 * cy) / a + 1.0 / 12.0
    det = cxx * cyy - cxy * cxy
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = a / (4.0 * np.pi * np.sqrt(det))  # 1 for a filled ellipse
        half_tr = 0.5 * (cxx + cyy)
        disc = np.sqrt(np.maximum(half_tr * half_tr - det, 0.0))
        aspect2 = (half_tr + disc) / np.maximum(half_tr - disc, 1e-9)
        ok = (det > 0) & (0.8 <= ratio) & (ratio <= 1.12) & (aspect2 <= MAX_ASPECT * MAX_ASPECT)
    cut = (x0 == 0) | (y0 == 0) | (x0 + bw == W) | (y0 + bh == H)
    # to full-resolution pixels: level pixel k sits at full pixel scale·k (pyrDown)
    return [(np.array([(x0[k] + cx[k]) * scale, (y0[k] + cy[k]) * scale]),
             np.array([[cxx[k], cxy[k]], [cxy[k], cyy[k]]]) * (scale * scale), a[k] * scale * scale, bool(cut[k]), scale)
            for k in np.flatnonzero(ok)]


@_kernel
def _label_stats(labels, n):
    """Per label: area, bounding box x0, y0, x1, y1, and the moments m10, m01, m20, m11, m02
    of its pixels relative to the box's corner (float64, exact)."""
    st = np.zeros((n, 10))
    st[:, 1:3] = np.inf
    st[:, 3:5] = -1.0
    h, w = labels.shape
    for y in range(h):
        for x in range(w):
            k = labels[y, x]
            st[k, 0] += 1.0
            st[k, 1], st[k, 2] = min(st[k, 1], x), min(st[k, 2], y)
            st[k, 3], st[k, 4] = max(st[k, 3], x), max(st[k, 4], y)
    for y in range(h):
        for x in range(w):
            k = labels[y, x]
            if k:
                dx, dy = x - st[k, 1], y - st[k, 2]
                st[k, 5] += dx
                st[k, 6] += dy
                st[k, 7] += dx * dx
                st[k, 8] += dx * dy
                st[k, 9] += dy * dy
    return st


def _mergers(centre, radius, scale, candidates) -> np.ndarray:
    """Which of the coarse-level regions ``candidates`` hold two separate blobs of one finer
    level, each at least a quarter of the region's radius and reaching at least half its own
    radius into it (a large dot and its neighbour, merged where the pyramid blurs the gap
    between them: a marker dot twice the size of the others, say). Per finer level, one
    batched count finds the few regions with two such blobs in reach; only those are looked
    at pair by pair."""
    out = np.zeros(len(candidates), bool)
    for s in np.unique(scale):
        at = np.flatnonzero(scale == s)
        which = np.flatnonzero((scale[candidates] > s) & ~out)
        if len(at) < 2 or not len(which):
            continue
        level = cKDTree(centre[at])
        reach = 1.5 * radius[candidates[which]]
        counts = level.query_ball_point(centre[candidates[which]], reach, return_length=True)
        for w in which[counts >= 2]:
            i = candidates[w]
            near = at[np.asarray(level.query_ball_point(centre[i], 1.5 * radius[i]), dtype=int)]
            d = np.hypot(*(centre[near] - centre[i]).T)
            near = near[(radius[near] >= 0.25 * radius[i]) & (d < radius[i] + 0.5 * radius[near])]
            for a in range(len(near) - 1):
                d = np.hypot(*(centre[near[a + 1:]] - centre[near[a]]).T)
                if np.any(d > 0.9 * (radius[near[a + 1:]] + radius[near[a]])):
                    out[w] = True
                    break
    return out


def _merge(rows: list, noise: float) -> Candidates:
    """One candidate per blob across pyramid levels.

    A coarse-level region that contains several finer candidates is a cluster of dots (a
    whole grid seen at low resolution), not a dot: it is dropped. Of the remaining regions
    that overlap, the one from the finest level that resolves the dot wins (coarse levels
    blur it into a larger region, levels too fine for it see only its rim).
    """
    if not rows:
        z = np.zeros((0,))
        return Candidates(np.zeros((0, 2)), np.zeros((0, 2, 2)), z, z, z.astype(bool), noise)
    centre = np.array([r[0] for r in rows])
    area = np.array([r[2] for r in rows], float)
    radius = np.sqrt(area / np.pi)
    scale = np.array([r[4] for r in rows])
    cluster = np.zeros(len(rows), bool)
    tree = cKDTree(centre)
    coarse = np.nonzero(scale > 1)[0]
    if len(coarse):
        for i, near in zip(coarse, tree.query_ball_point(centre[coarse], radius[coarse])):
            near = np.asarray(near, dtype=int)
            cluster[i] = np.count_nonzero((scale[near] < scale[i]) & (radius[near] < 0.5 * radius[i])) >= 2
    coarse = np.flatnonzero(~cluster & (scale > 1))
    cluster[coarse] = _mergers(centre, radius, scale, coarse)
    # the best view of a dot: the finest level where it is resolved (≥ 2.5 level px in radius)
    # and still well inside the local-mean box; else the largest region
    rl = radius / scale
    good = (rl >= 2.5) & (rl <= BOX / 4.0)
    idx = np.nonzero(~cluster)[0]
    order = idx[np.lexsort((centre[idx, 0], centre[idx, 1], -area[idx], np.where(good[idx], scale[idx], 0),
                            ~good[idx]))]
    kept: list[int] = []
    taken = np.zeros(len(rows), bool)
    neighbours = tree.query_ball_point(centre[order], 0.8 * np.maximum(radius[order], float(radius.max())))
    for i, near in zip(order, neighbours):
        if taken[i]:
            continue
        kept.append(int(i))
        near = np.asarray(near, dtype=int)
        d = np.hypot(*(centre[near] - centre[i]).T)
        taken[near[d < 0.8 * np.maximum(radius[near], radius[i])]] = True
    kept.sort(key=lambda i: (centre[i][1], centre[i][0]))
    return Candidates(centre[kept], np.array([rows[i][1] for i in kept]), area[kept], radius[kept],
                      np.array([rows[i][3] for i in kept], bool), noise)

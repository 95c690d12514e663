"""Dot candidates: local-contrast segmentation on an image pyramid, connected components,
and shape filters.

Each pyramid level is thresholded against its local mean (a box filter of a fixed size in
level pixels), so dots from a few pixels up to several hundred pixels across are found in
the level where they are between ~3 and ~25 level pixels wide. There is no upper limit on a
dot's size other than the image.

The per-pixel and per-pair passes (the components' statistics, the cluster test, the overlap
suppression, the sorted range search) are compiled ahead of time (heikkila_cli.detect._candidates,
Cython, built by setup.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from heikkila_cli.detect._candidates import clusters as _clusters
from heikkila_cli.detect._candidates import label_stats as _label_stats
from heikkila_cli.detect._candidates import sorted_range
from heikkila_cli.detect._candidates import suppress as _suppress
from heikkila_cli.detect.image import noise_sigma

BOX = 41  # local-mean window, level pixels
MIN_AREA = 7  # level pixels
MIN_LEVEL_SIZE = 24  # smallest pyramid level (pixels along its short side)
MAX_ASPECT = 12.0  # longest / shortest axis of a candidate (a circle seen ~85° off its normal)
_NO_BLOBS = (np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0, bool), np.zeros(0, int))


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
    first_level: int = 0  # the finest pyramid level segmented …
    levels: tuple = field(default=(), repr=False, compare=False)  # … and each level's regions, from it on

    @property
    def n(self) -> int:
        return int(len(self.area))


def find_candidates(grey: np.ndarray, polarity: str = "dark-on-light", max_levels: int = 8,
                    first_level: int = 0, coarser: Candidates | None = None) -> Candidates:
    """Segment dot candidates in a float grey image (0…255 scale).

    Levels below ``first_level`` are skipped (level 1 already finds dots from ~6 px across;
    level 0 costs as much as all the others together). ``coarser``: the candidates of the
    same image (and polarity) from a coarser first level, whose levels are taken as they are
    (the same regions) and only the finer ones segmented.
    """
    sign = -1.0 if polarity == "dark-on-light" else 1.0
    sigma0 = noise_sigma(grey) if coarser is None else coarser.noise
    stop = max_levels if coarser is None else coarser.first_level
    rows = []  # per level: centre, cov, area, cut, scale of its blobs
    level_img = grey
    scale = 1
    for level in range(stop):
        if min(level_img.shape) < MIN_LEVEL_SIZE:
            break
        if level >= first_level:
            sig = sigma0 / scale  # pyrDown averages ~ scale² pixels
            thresh = max(4.0 * sig, 1.0)
            rows.append(_level_blobs(level_img, sign, thresh, scale))
        if level + 1 < stop:
            level_img = cv2.pyrDown(level_img)
        scale *= 2
    if coarser is not None:
        rows += list(coarser.levels)
    cand = _merge(rows, sigma0)
    cand.first_level, cand.levels = first_level, tuple(rows)
    return cand


def _level_blobs(f: np.ndarray, sign: float, thresh: float, scale: int) -> tuple:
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


def _components(mask: np.ndarray, scale: int) -> tuple:
    n, labels = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return _NO_BLOBS
    # OpenCV's own statistics cost five times its labelling; one compiled pass gives them and
    # the moments (exact integer sums, relative to each box's corner, as cv2.moments has them)
    # (columns: _candidates.LABEL_STATS_FIELDS)
    area, x0, y0, x1, y1, m10, m01, m20, m11, m02 = _label_stats(labels, n)[1:].T
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    H, W = mask.shape
    keep = (area >= MIN_AREA) & (bw < W) & (bh < H) & (area >= 0.25 * bw * bh)
    a, x0, y0, bw, bh, m10, m01, m20, m11, m02 = (v[keep] for v in (area, x0, y0, bw, bh, m10, m01, m20, m11, m02))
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
    ok = np.flatnonzero(ok)
    centre = np.column_stack([(x0[ok] + cx[ok]) * scale, (y0[ok] + cy[ok]) * scale])
    cov = np.stack([cxx[ok], cxy[ok], cxy[ok], cyy[ok]], axis=1).reshape(-1, 2, 2) * (scale * scale)
    return centre, cov, a[ok] * scale * scale, cut[ok], np.full(len(ok), scale)


def _merge(levels: list, noise: float) -> Candidates:
    """One candidate per blob across pyramid levels (``levels``: per level the centres,
    second moments, areas, border flags and scales of its regions).

    A coarse-level region that contains several finer candidates is a cluster of dots (a
    whole grid seen at low resolution), not a dot: it is dropped (:func:`_clusters`). Of the
    remaining regions that overlap, the one from the finest level that resolves the dot wins
    (coarse levels blur it into a larger region, levels too fine for it see only its rim).
    """
    centre, cov, area, cut, scale = (np.concatenate(v) for v in zip(_NO_BLOBS, *levels))
    radius = np.sqrt(area / np.pi)
    if not len(area):
        return Candidates(centre, cov, area, radius, cut, noise)
    idx = np.flatnonzero(~_clusters(centre, radius, scale.astype(np.int64, copy=False)))
    # the best view of a dot: the finest level where it is resolved (≥ 2.5 level px in radius)
    # and still well inside the local-mean box; else the largest region
    rl = radius / scale
    good = (rl >= 2.5) & (rl <= BOX / 4.0)
    order = idx[np.lexsort((centre[idx, 0], centre[idx, 1], -area[idx], np.where(good[idx], scale[idx], 0),
                            ~good[idx]))]
    kept = _suppress(order.astype(np.int64, copy=False), centre, radius)
    kept = kept[np.lexsort((centre[kept, 0], centre[kept, 1]))]  # stable: rows, then columns
    return Candidates(centre[kept], cov[kept], area[kept], radius[kept], cut[kept], noise)

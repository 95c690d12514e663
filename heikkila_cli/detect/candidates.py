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

BOX = 41  # local-mean window, level pixels
MIN_AREA = 7  # level pixels
MIN_LEVEL_SIZE = 24  # smallest pyramid level (pixels along its short side)
MAX_ASPECT = 12.0  # longest / shortest axis of a candidate (a circle seen ~85° off its normal)


@dataclass
class Candidates:
    """Blobs that may be dots (full-resolution pixel units).

    centre (N, 2) [u, v]; cov (N, 2, 2) second central moments of the segmented region;
    area (N,); radius (N,) √(area/π); cut (N,) bool: region touches the image border;
    elliptic (N,) bool: passes the shape filters (the others are clutter, kept so that
    measurement can tell when a dot's window overlaps them).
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
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return []
    area = stats[1:, cv2.CC_STAT_AREA]
    x0, y0 = stats[1:, cv2.CC_STAT_LEFT], stats[1:, cv2.CC_STAT_TOP]
    bw, bh = stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]
    H, W = mask.shape
    keep = (area >= MIN_AREA) & (bw < W) & (bh < H) & (area >= 0.25 * bw * bh)
    out = []
    for k in np.nonzero(keep)[0]:
        sx, sy, sw, sh = int(x0[k]), int(y0[k]), int(bw[k]), int(bh[k])
        sub = (labels[sy:sy + sh, sx:sx + sw] == k + 1).view(np.uint8)
        m = cv2.moments(sub, binaryImage=True)
        a = m["m00"]
        cxx, cxy, cyy = m["mu20"] / a + 1.0 / 12.0, m["mu11"] / a, m["mu02"] / a + 1.0 / 12.0
        det = cxx * cyy - cxy * cxy
        if det <= 0:
            continue
        ratio = a / (4.0 * np.pi * np.sqrt(det))  # 1 for a filled ellipse
        half_tr = 0.5 * (cxx + cyy)
        disc = np.sqrt(max(half_tr * half_tr - det, 0.0))
        aspect2 = (half_tr + disc) / max(half_tr - disc, 1e-9)
        if not (0.8 <= ratio <= 1.12 and aspect2 <= MAX_ASPECT * MAX_ASPECT):
            continue
        cut = sx == 0 or sy == 0 or sx + sw == W or sy + sh == H
        # to full-resolution pixels: level pixel k sits at full pixel scale·k (pyrDown)
        c = np.array([(sx + m["m10"] / a) * scale, (sy + m["m01"] / a) * scale])
        cov = np.array([[cxx, cxy], [cxy, cyy]]) * (scale * scale)
        out.append((c, cov, a * scale * scale, cut, scale))
    return out


def _holds_two_blobs(i, tree, centre, radius, scale) -> bool:
    """Whether the coarse-level region ``i`` holds two separate blobs of one finer level,
    each at least a quarter of its radius and reaching at least half its own radius into the
    region (a large dot and its neighbour, merged where the pyramid blurs the gap between them:
    a marker dot twice the size of the others, say)."""
    near = np.asarray(tree.query_ball_point(centre[i], 1.5 * radius[i]), dtype=int)
    d = np.hypot(*(centre[near] - centre[i]).T)
    finer = near[(scale[near] < scale[i]) & (radius[near] >= 0.25 * radius[i]) & (d < radius[i] + 0.5 * radius[near])]
    for s in np.unique(scale[finer]):
        at = finer[scale[finer] == s]
        for a in range(len(at)):
            d = np.hypot(*(centre[at[a + 1:]] - centre[at[a]]).T)
            if np.any(d > 0.9 * (radius[at[a + 1:]] + radius[at[a]])):
                return True
    return False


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
    for i in np.nonzero(~cluster & (scale > 1))[0]:
        cluster[i] = _holds_two_blobs(i, tree, centre, radius, scale)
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

"""Dot detection: images (numpy arrays) → identified dot centres of a circle-grid target.

Pure functions, no file I/O::

    from heikkila_cli.detect import detect_target
    result = detect_target(image, target)      # image: (H, W[, C]) uint8/uint16/float array
    if result.found:
        result.ids, result.centre              # (N,), (N, 2) pixels (origin: centre of top-left pixel)

Stages: :mod:`.image` (grey, 0…255 scale) → :mod:`.candidates` (segmentation, shape
filters) → :mod:`.grid` (which dot is which target point, OpenCV's ordering) →
:mod:`.centroid` (area centroid, ellipse, area, contrast, quality per dot).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heikkila_cli.detect.candidates import Candidates, find_candidates
from heikkila_cli.detect.centroid import DotMeasurement, measure_dots
from heikkila_cli.detect.grid import identify
from heikkila_cli.detect.image import to_grey
from heikkila_cli.targets import CircleGrid

__all__ = ["Detection", "detect_target", "to_grey", "find_candidates", "identify", "measure_dots"]


@dataclass
class Detection:
    """Result for one image.

    ``found``: the grid was identified. Then ``ids`` (N,) are the target ids of the measured
    dots, with ``centre`` (N, 2) px, ``ellipse`` (N, 3) [a, b, angle_deg], ``area`` (N,) px²,
    ``contrast`` (N,) grey levels, ``quality`` (N,) predicted centre σ in px, ``blur`` (N,) px;
    ``dropped`` lists (id, reason) for dots that were identified but not measured.
    """

    found: bool
    reason: str | None = None
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    ellipse: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    area: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contrast: np.ndarray = field(default_factory=lambda: np.zeros(0))
    quality: np.ndarray = field(default_factory=lambda: np.zeros(0))
    blur: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dropped: list = field(default_factory=list)
    candidates: Candidates | None = None
    index: np.ndarray | None = None  # candidate index per target id
    n_candidates: int = 0


def _clutter(cand: Candidates, idx: np.ndarray) -> np.ndarray:
    """Candidates that are not grid dots, less segmentation artefacts: a blob whose ellipse
    holds the centres of two or more grid dots is several dots merged at a coarse pyramid
    level, not an object in front of the target, and must not veto those dots."""
    others = np.setdiff1d(np.arange(cand.n), idx)
    keep = []
    dots = cand.centre[idx]
    for o in others:
        d = dots - cand.centre[o]
        try:
            m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cand.cov[o]), d)
        except np.linalg.LinAlgError:
            keep.append(o)
            continue
        if np.count_nonzero(m2 <= 4.0) < 2:  # the ellipse of second moments Σ is xᵀΣ⁻¹x = 4
            keep.append(o)
    return np.asarray(keep, dtype=int)


def detect_target(image: np.ndarray, target: CircleGrid, min_fraction: float = 0.5) -> Detection:
    """Find ``target`` in ``image`` and measure its dots.

    The view counts as found when the whole grid was identified and at least
    ``min_fraction`` of its dots could be measured.
    """
    grey = to_grey(image, keep_uint8=True)
    # coarse levels first (cheap); the full-resolution level only when they do not suffice
    cand = find_candidates(grey, target.polarity, first_level=1)
    match = identify(cand.centre, cand.radius, cand.cut, target)
    if match.index is None:
        cand = find_candidates(grey, target.polarity, first_level=0)
        match = identify(cand.centre, cand.radius, cand.cut, target)
    if match.index is None:
        return Detection(False, match.reason, candidates=cand, n_candidates=cand.n)
    idx = match.index
    others = _clutter(cand, idx)
    meas: DotMeasurement = measure_dots(grey, target.polarity, cand.centre[idx], cand.cov[idx],
                                        cand.centre[others], cand.cov[others], noise=max(cand.noise, 0.1))
    ok = meas.ok
    ids = np.arange(target.n_points)
    dropped = [(int(i), meas.reason[i]) for i in ids if not ok[i]]
    det = Detection(True, None, ids[ok], meas.centre[ok], meas.ellipse[ok], meas.area[ok], meas.contrast[ok],
                    meas.quality[ok], meas.blur[ok], dropped, cand, idx, cand.n)
    if ok.sum() < min_fraction * target.n_points or ok.sum() < 4:
        det.found = False
        det.reason = (f"only {int(ok.sum())} of {target.n_points} dots could be measured "
                      f"(first reason: {dropped[0][1]})")
    return det

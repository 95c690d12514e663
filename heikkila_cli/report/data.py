"""The numbers behind ``heikkila report``'s figures: pure numpy, no plotting, no I/O.

Every function takes the camera model (intrinsic vector in ``PARAM_NAMES`` order and a
:class:`~heikkila_cli.model.camera.Sensor`), an inverse model, or already loaded
observations, and returns arrays in pixels with the image origin at the centre of the
top-left pixel (x right, y down).

* :func:`distortion_field` — eqs 3–6: distorted minus undistorted pixels on a grid of
  undistorted (pinhole) image points;
* :func:`inverse_residual_grid` — the paper's Fig. 3 over the measured image: correction
  error of eqs 21–22 against exact undistortion (Newton on eqs 4–5);
* :func:`inverse_random_errors` — the paper's Fig. 4 experiment: random corrected points
  in the image, distorted, corrected with eqs 21–22;
* :func:`residual_vectors`, :func:`bias_from_observations`, :func:`bias_from_model` —
  per-view vectors at the control points (calibration residuals, step-3 corrections);
* :func:`coverage` — which part of the image the control points cover;
* :func:`nice_scale` — a 1–2–5 exaggeration factor for drawing small vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from heikkila_cli.model.camera import Sensor, distort, metric_to_pixels, pixels_to_metric


# ---------------------------------------------------------------------------- grids and scales


def image_grid(sensor: Sensor, n_u: int, n_v: int) -> tuple[np.ndarray, np.ndarray]:
    """(U, V), each (n_v, n_u): equally spaced pixel positions from the centre of the
    top-left pixel (0, 0) to that of the bottom-right one (W − 1, H − 1)."""
    if n_u < 2 or n_v < 2:
        raise ValueError("a grid needs at least 2 points along each axis")
    u = np.linspace(0.0, sensor.width - 1.0, int(n_u))
    v = np.linspace(0.0, sensor.height - 1.0, int(n_v))
    return np.meshgrid(u, v)


def grid_shape(sensor: Sensor, n_long: int) -> tuple[int, int]:
    """(n_u, n_v) with ``n_long`` points along the longer image side and about the same
    spacing along the other."""
    w, h = sensor.width, sensor.height
    if w >= h:
        return int(n_long), max(2, int(round((n_long - 1) * h / w)) + 1)
    return max(2, int(round((n_long - 1) * w / h)) + 1), int(n_long)


def nice_scale(lengths, target: float) -> float:
    """A factor from the 1–2–5 sequence so that a vector of the typical length (the 95th
    percentile of ``lengths``) is drawn about ``target`` long; 1 when all are zero."""
    x = np.asarray(lengths, float).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 1.0
    typical = float(np.percentile(x, 95))
    if typical <= 0.0:
        typical = float(x.max())
    if typical <= 0.0:
        return 1.0
    raw = target / typical
    e = math.floor(math.log10(raw))
    best = 1.0
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0**e <= raw:
            best = m * 10.0**e
    return float(best)


def nice_length(scale: float, target: float) -> float:
    """A round vector length (1–2–5 sequence) that drawn at ``scale`` is at most ``target``
    long: the length of a quiver key."""
    raw = target / scale
    e = math.floor(math.log10(raw))
    best = 10.0**e
    for m in (1.0, 2.0, 5.0):
        if m * 10.0**e <= raw:
            best = m * 10.0**e
    return float(best)


# ---------------------------------------------------------------------------- the camera model


@dataclass
class Field:
    """Vectors (dU, dV) at positions (U, V), all in pixels, arrays of one shape."""

    U: np.ndarray
    V: np.ndarray
    dU: np.ndarray
    dV: np.ndarray

    @property
    def magnitude(self) -> np.ndarray:
        return np.hypot(self.dU, self.dV)


def distortion_field(params, sensor: Sensor, n_u: int = 17, n_v: int = 13) -> Field:
    """The lens distortion of eqs 4–6 on an ``n_v`` × ``n_u`` grid over the image.

    Positions are undistorted (pinhole, eq 3) pixels; the vectors are the distorted pixels
    (eqs 4–6) minus them: where a point that the pinhole model puts at (U, V) is seen.
    """
    params = np.asarray(params, float)
    U, V = image_grid(sensor, n_u, n_v)
    ut, vt = pixels_to_metric(U, V, params, sensor)
    ud, vd = distort(ut, vt, params)
    u, v = metric_to_pixels(ud, vd, params, sensor)
    return Field(U, V, u - U, v - V)


@dataclass
class InverseGrid:
    """Correction error of the inverse model over a grid of measured pixels.

    ``U``, ``V``: (n_v, n_u) measured (distorted) pixel positions; ``error``: (n_v, n_u, 2)
    inverse-model corrected pixels minus the exact ones, px; ``converged``: where exact
    undistortion succeeded (elsewhere ``error`` is NaN).
    """

    U: np.ndarray
    V: np.ndarray
    error: np.ndarray
    converged: np.ndarray

    @property
    def magnitude(self) -> np.ndarray:
        return np.hypot(self.error[..., 0], self.error[..., 1])

    @property
    def max_px(self) -> float:
        m = self.magnitude[self.converged]
        return float(m.max()) if m.size else float("nan")

    @property
    def rms_px(self) -> float:
        m = self.magnitude[self.converged]
        return float(np.sqrt(np.mean(m * m))) if m.size else float("nan")


def inverse_residual_grid(model, n_u: int = 97, n_v: int = 73, tol_px: float = 1e-12) -> InverseGrid:
    """The paper's Fig. 3 over the measured image: at every grid point (a measured pixel
    inside the image) the inverse model's corrected pixel (eqs 22, 21, 3) minus the exact
    one (Newton on eqs 4–5 to ``tol_px``).

    ``model``: :class:`heikkila_cli.model.inverse.InverseModel` (coefficients and camera).
    """
    from heikkila_cli.model.inverse import undistort_pixels

    U, V = image_grid(model.sensor, n_u, n_v)
    uc, vc = model.correct_pixels(U, V)
    ue, ve, ok, _ = undistort_pixels(U, V, model.params, model.sensor, method="exact", tol_px=tol_px)
    err = np.stack([uc - ue, vc - ve], axis=-1)
    ok = np.asarray(ok, bool) & np.all(np.isfinite(err), axis=-1)
    err[~ok] = np.nan
    return InverseGrid(U, V, err, ok)


def inverse_random_errors(model, n: int = 2000, seed: int = 0) -> np.ndarray:
    """The paper's second step-4 experiment (Fig. 4): ``n`` uniformly random corrected
    points in the image area (seeded), distorted with eqs 4–6, then corrected with
    eqs 21–22. Returns the errors (n, 2) [Δu, Δv] in pixels."""
    rng = np.random.default_rng(seed)
    s = model.sensor
    u = rng.uniform(-0.5, s.width - 0.5, n)
    v = rng.uniform(-0.5, s.height - 0.5, n)
    ut, vt = pixels_to_metric(u, v, model.params, s)
    ud, vd = distort(ut, vt, model.params)
    um, vm = metric_to_pixels(ud, vd, model.params, s)
    uc, vc = model.correct_pixels(um, vm)
    return np.stack([uc - u, vc - v], axis=-1)


# ---------------------------------------------------------------------------- control points


@dataclass
class ViewVectors:
    """One view's vectors at its control points: ``positions`` (N, 2) and ``vectors``
    (N, 2), px; ``ids`` (N,)."""

    name: str
    ids: np.ndarray
    positions: np.ndarray
    vectors: np.ndarray


def _at_points(views: Sequence, values_of) -> list[ViewVectors]:
    """Per view, the vectors ``values_of(view)`` gives ({point id: vector}, or None) at the
    positions of the view's points that have one; views without any are left out."""
    out = []
    for v in views:
        vals = values_of(v)
        if not vals:
            continue
        keep = [(i, int(pid)) for i, pid in enumerate(np.asarray(v.ids)) if int(pid) in vals]
        if keep:
            out.append(ViewVectors(v.name, np.array([pid for _, pid in keep]),
                                   np.array([v.image[i] for i, _ in keep], float),
                                   np.array([vals[pid] for _, pid in keep], float)))
    return out


def residual_vectors(points: Iterable[dict], views: Sequence) -> list[ViewVectors]:
    """Residuals of a camera artefact (``residuals.points``: {view, id, residual}) at the
    positions of the matching observed points (``views``: objects with ``name``, ``ids``,
    ``image``). Views without residuals are left out; points without an observation are
    dropped. Order: that of ``views``."""
    from heikkila_cli.artefacts import point_records

    by_view: dict[str, dict[int, tuple[float, float]]] = {}
    for p in point_records(points):
        by_view.setdefault(str(p["view"]), {})[int(p["id"])] = tuple(p["residual"])
    return _at_points(views, lambda v: by_view.get(v.name))


def bias_from_observations(original: Sequence, corrected: Sequence) -> list[ViewVectors]:
    """The step-3 corrections Δ = U − U' that correct-bias applied, from the original and
    the corrected observations (matched by view name and point id), at the original
    positions. Views with no point in common are left out."""
    cmap = {v.name: v for v in corrected}

    def deltas(v):
        c = cmap.get(v.name)
        if c is None:
            return None
        at = {int(pid): np.asarray(c.image[j], float) for j, pid in enumerate(np.asarray(c.ids))}
        return {int(pid): np.asarray(v.image[i], float) - at[int(pid)]
                for i, pid in enumerate(np.asarray(v.ids)) if int(pid) in at}

    return _at_points(original, deltas)


def bias_from_model(model: str, views: Sequence, poses: Sequence, radius, params, sensor: Sensor) -> list[ViewVectors]:
    """The step-3 offsets Δ recomputed from the camera model (``circles.bias_views``):
    ``views`` with ``object``, ``normal``, ``ids``, ``image``; ``poses`` (rvec, t) per view."""
    from heikkila_cli.model.circles import bias_views
    from heikkila_cli.model.rotation import matrix_from_rvec

    rt = [(matrix_from_rvec(r), np.asarray(t, float)) for r, t in poses]
    offs = bias_views(model, views, rt, radius, np.asarray(params, float), sensor)
    return [ViewVectors(v.name, np.asarray(v.ids), np.asarray(v.image, float), o) for v, o in zip(views, offs)]


@dataclass
class Coverage:
    """Control points per cell of an ``n_u`` × ``n_v`` division of the image: ``counts``
    (n_v, n_u); ``fraction``: the share of cells with at least one point; ``hull_fraction``:
    the area of the convex hull of all points over the image area."""

    counts: np.ndarray
    fraction: float
    hull_fraction: float
    n_points: int


def coverage(positions: np.ndarray, sensor: Sensor, n_u: int = 8, n_v: int = 6) -> Coverage:
    """How well the control points (``positions`` (N, 2) px, all views together) cover
    the image area (−0.5 … W − 0.5, −0.5 … H − 0.5)."""
    p = np.asarray(positions, float).reshape(-1, 2)
    w, h = float(sensor.width), float(sensor.height)
    inside = (p[:, 0] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < h - 0.5)
    q = p[inside]
    iu = np.clip(((q[:, 0] + 0.5) / w * n_u).astype(int), 0, n_u - 1)
    iv = np.clip(((q[:, 1] + 0.5) / h * n_v).astype(int), 0, n_v - 1)
    counts = np.zeros((n_v, n_u), dtype=int)
    np.add.at(counts, (iv, iu), 1)
    return Coverage(counts, float(np.count_nonzero(counts)) / counts.size, _hull_area(q) / (w * h), int(len(p)))


def _hull_area(p: np.ndarray) -> float:
    """Area of the convex hull of points (N, 2); 0 when they span no area."""
    if len(p) < 3:
        return 0.0
    from scipy.spatial import ConvexHull
    from scipy.spatial import QhullError

    try:
        return float(ConvexHull(np.asarray(p, float)).volume)  # in 2-D, "volume" is the area
    except (QhullError, ValueError):
        return 0.0

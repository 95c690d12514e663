"""The camera model of eqs 1–6, vectorised over points, with its analytic Jacobian.

Coordinates
-----------
* target (object) points X: (N, 3) in mm;
* camera coordinates x_c = M·X + t (eq 1), mm;
* undistorted metric image plane (ũ, ṽ) = f·(x, y)/z (eq 2), mm;
* distorted metric image plane ũ + δu⁽ʳ⁾ + δu⁽ᵗ⁾ (eqs 4–5), mm;
* pixels (eq 6): u = D_u·s_u·(…) + u0, v = D_v·(…) + v0; origin at the centre of the
  top-left pixel, x right, y down (as OpenCV).

Intrinsic parameter vector, in this order (``PARAM_NAMES``)::

    s_u, f [mm], u0 [px], v0 [px], k1 [mm⁻²], k2 [mm⁻⁴], k3 [mm⁻⁶], p1 [mm⁻¹], p2 [mm⁻¹]

k3 is an extension beyond the paper (which uses k1, k2); it is fixed at 0 unless asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heikkila_cli import names
from heikkila_cli.model.rotation import left_jacobians, matrices_from_rvecs, matrix_from_rvec

PARAM_NAMES: tuple[str, ...] = names.PARAM_NAMES  # s_u, f, u0, v0, k1, k2, k3, p1, p2
N_INTRINSICS = len(PARAM_NAMES)
IDX = {name: i for i, name in enumerate(PARAM_NAMES)}


@dataclass(frozen=True)
class Sensor:
    """Image size in pixels and effective chip size in mm, which give D_u and D_v.

    A camera whose chip size is unknown may give ``sensor_size_mm`` equal to the image
    size in pixels, so that D_u = D_v = 1 and f is in pixels.
    """

    image_size: tuple[int, int]  # width, height in pixels
    sensor_size_mm: tuple[float, float]  # width, height in mm
    nominal_focal_mm: float | None = None
    name: str = ""

    @property
    def Du(self) -> float:  # noqa: N802 - the paper's name
        """Pixels per mm horizontally (D_u)."""
        return self.image_size[0] / self.sensor_size_mm[0]

    @property
    def Dv(self) -> float:  # noqa: N802
        """Pixels per mm vertically (D_v)."""
        return self.image_size[1] / self.sensor_size_mm[1]

    @property
    def width(self) -> int:
        return int(self.image_size[0])

    @property
    def height(self) -> int:
        return int(self.image_size[1])


@dataclass
class Intrinsics:
    """The paper's eight intrinsic parameters (plus k3). See the module docstring for units."""

    f: float
    u0: float
    v0: float
    s_u: float = 1.0
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def as_vector(self) -> np.ndarray:
        return np.array([float(getattr(self, n)) for n in PARAM_NAMES])

    def as_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in PARAM_NAMES}


def pixel_scale(params: np.ndarray, sensor: Sensor) -> tuple[float, float]:
    """(D_u·s_u, D_v): pixels per mm of the metric image plane along u and v (eq 6)."""
    return float(sensor.Du * params[IDX["s_u"]]), float(sensor.Dv)


def distort(ut: np.ndarray, vt: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Add radial (eq 4) and tangential (eq 5) distortion in the metric image plane.

    ``ut``, ``vt``: undistorted (ũ, ṽ) in mm, any matching shapes; ``params``: intrinsic
    vector. Returns the distorted metric coordinates (same shapes).
    """
    k1, k2, k3, p1, p2 = (params[IDX[n]] for n in names.DISTORTION_TERMS)
    r2 = ut * ut + vt * vt
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))
    ud = ut * (1.0 + radial) + 2.0 * p1 * ut * vt + p2 * (r2 + 2.0 * ut * ut)
    vd = vt * (1.0 + radial) + p1 * (r2 + 2.0 * vt * vt) + 2.0 * p2 * ut * vt
    return ud, vd


def distort_jacobian(ut: np.ndarray, vt: np.ndarray, params: np.ndarray) -> np.ndarray:
    """∂(distorted)/∂(ũ, ṽ) of eqs 4–5. Returns (..., 2, 2)."""
    k1, k2, k3, p1, p2 = (params[IDX[n]] for n in names.DISTORTION_TERMS)
    r2 = ut * ut + vt * vt
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))
    g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)  # d(radial)/d(r²)·2
    jac = np.empty(np.shape(ut) + (2, 2))
    jac[..., 0, 0] = 1.0 + radial + g * ut * ut + 2.0 * p1 * vt + 6.0 * p2 * ut
    jac[..., 0, 1] = g * ut * vt + 2.0 * p1 * ut + 2.0 * p2 * vt
    jac[..., 1, 0] = g * ut * vt + 2.0 * p1 * ut + 2.0 * p2 * vt
    jac[..., 1, 1] = 1.0 + radial + g * vt * vt + 6.0 * p1 * vt + 2.0 * p2 * ut
    return jac


def metric_to_pixels(ud, vd, params: np.ndarray, sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """Eq 6's affine part: distorted metric coordinates (mm) → pixels."""
    s_u, u0, v0 = params[IDX["s_u"]], params[IDX["u0"]], params[IDX["v0"]]
    return sensor.Du * s_u * ud + u0, sensor.Dv * vd + v0


def pixels_to_metric(u, v, params: np.ndarray, sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`metric_to_pixels` (eq 22's ũ', ṽ'): pixels → metric image plane (mm)."""
    s_u, u0, v0 = params[IDX["s_u"]], params[IDX["u0"]], params[IDX["v0"]]
    return (np.asarray(u, float) - u0) / (sensor.Du * s_u), (np.asarray(v, float) - v0) / sensor.Dv


def camera_to_image_plane(xc: np.ndarray, f: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq 2: camera coordinates (N, 3) → undistorted metric image plane (ũ, ṽ)."""
    xc = np.asarray(xc, dtype=float)
    return f * xc[..., 0] / xc[..., 2], f * xc[..., 1] / xc[..., 2]


def project_camera_points(xc: np.ndarray, params: np.ndarray, sensor: Sensor) -> np.ndarray:
    """Eqs 2–6: camera coordinates (N, 3) in mm → distorted pixels (N, 2)."""
    params = np.asarray(params, dtype=float)
    ut, vt = camera_to_image_plane(xc, params[IDX["f"]])
    ud, vd = distort(ut, vt, params)
    u, v = metric_to_pixels(ud, vd, params, sensor)
    return np.stack([u, v], axis=-1)


def project(
    points: np.ndarray, rvec: np.ndarray, t: np.ndarray, params: np.ndarray, sensor: Sensor
) -> np.ndarray:
    """Eqs 1–6: target points (N, 3) in mm, pose (rotation vector, translation) → pixels (N, 2)."""
    xc = np.asarray(points, dtype=float) @ matrix_from_rvec(rvec).T + np.asarray(t, float)
    return project_camera_points(xc, params, sensor)


def project_undistorted(points, rvec, t, params, sensor: Sensor) -> np.ndarray:
    """Pinhole projection (eqs 1–3, no distortion) of target points (N, 3) → pixels (N, 2)."""
    params = np.asarray(params, dtype=float)
    xc = np.asarray(points, dtype=float) @ matrix_from_rvec(rvec).T + np.asarray(t, float)
    ut, vt = camera_to_image_plane(xc, params[IDX["f"]])
    u, v = metric_to_pixels(ut, vt, params, sensor)
    return np.stack([u, v], axis=-1)


def batched_projection(X, view_of, params, poses, sensor: Sensor, free_idx=None, want_jac=True):
    """Eqs 1–6 for the points of many views at once and, optionally, the analytic Jacobian.

    ``X`` (M, 3): all views' target points stacked; ``view_of`` (M,): each point's view;
    ``poses``: per view (rvec, t); ``free_idx``: the intrinsic columns wanted (default all).
    Returns pred (M, 2) pixels, J_i (M, 2, m) wrt those intrinsics, J_e (M, 2, 6) wrt the
    point's own pose (rvec, t), and the depths z (M,); the Jacobians are None without
    ``want_jac``. ∂(R·X)/∂w_i = (J_l·e_i) × (R·X), J_l the left Jacobian of SO(3). One
    compiled loop over the points (:func:`heikkila_cli.model.kernels.projection`).
    """
    from heikkila_cli.model import kernels

    free = np.arange(N_INTRINSICS) if free_idx is None else np.asarray(free_idx, dtype=np.int64)
    W = np.stack([np.asarray(p[0], float) for p in poses])
    T = np.stack([np.asarray(p[1], float) for p in poses])
    X = np.ascontiguousarray(X, dtype=float)
    n = len(X)
    pred, z = np.empty((n, 2)), np.empty(n)
    j_i = np.empty((n, 2, free.size)) if want_jac else np.empty((0, 2, free.size))
    j_e = np.empty((n, 2, 6)) if want_jac else np.empty((0, 2, 6))
    kernels.projection(X, np.asarray(view_of, dtype=np.int64), matrices_from_rvecs(W).reshape(-1, 9),
                       left_jacobians(W).reshape(-1, 9) if want_jac else np.zeros((len(W), 9)), T,
                       np.ascontiguousarray(params, dtype=float), float(sensor.Du), float(sensor.Dv), free,
                       bool(want_jac), pred, j_i, j_e, z)
    return (pred, j_i, j_e, z) if want_jac else (pred, None, None, z)


def projection_jacobian(
    points: np.ndarray, rvec: np.ndarray, t: np.ndarray, params: np.ndarray, sensor: Sensor
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projection of N target points of one view and its analytic Jacobian.

    Returns
    -------
    uv : (N, 2) pixels
    j_intr : (N, 2, 9) ∂(u, v)/∂(intrinsic vector), order ``PARAM_NAMES``
    j_pose : (N, 2, 6) ∂(u, v)/∂(rvec, t)
    """
    X = np.asarray(points, dtype=float)
    uv, j_intr, j_pose, _ = batched_projection(
        X, np.zeros(len(X), dtype=int), np.asarray(params, float), [(rvec, t)], sensor
    )
    return uv, j_intr, j_pose

"""Image correction tables: for each pixel of a corrected (pinhole) output image, where to
sample the measured (distorted) image.  That direction is the forward camera model, so
no inversion is needed: output pixel → corrected metric (ũ, ṽ) → eqs 4–5 → eq 6.

The output image is a pinhole camera ``u = a_u·ũ + c_u``, ``v = a_v·ṽ + c_v`` (ũ, ṽ in
mm, as eq 2); by default the camera's own (a_u, a_v, c_u, c_v) = (D_u·s_u, D_v, u0, v0),
i.e. the corrected pixels that ``undistort --points`` reports.  In OpenCV's terms its
camera matrix is [[f·a_u, 0, c_u], [0, f·a_v, c_v], [0, 0, 1]].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heikkila_cli import names
from heikkila_cli.model.camera import IDX, Sensor, pixel_scale
from heikkila_cli.model.inverse import image_area_px, rectangle_outline, undistort_pixels


@dataclass(frozen=True)
class OutputCamera:
    """A pinhole output image: size (width, height) and u = a_u·ũ + c_u, v = a_v·ṽ + c_v."""

    size: tuple[int, int]
    a_u: float
    a_v: float
    c_u: float
    c_v: float

    def camera_matrix(self, f_mm: float) -> np.ndarray:
        """OpenCV's 3×3 camera matrix of this output image (f in mm, as the camera's)."""
        return np.array([[f_mm * self.a_u, 0.0, self.c_u], [0.0, f_mm * self.a_v, self.c_v], [0.0, 0.0, 1.0]])


def same_camera(params, sensor: Sensor) -> OutputCamera:
    """The camera's own pinhole pixels, same image size."""
    p = np.asarray(params, float)
    return OutputCamera(tuple(sensor.image_size), *pixel_scale(p, sensor),
                        float(p[IDX["u0"]]), float(p[IDX["v0"]]))


def new_camera(params, sensor: Sensor, alpha: float, size: tuple[int, int] | None = None,
               per_side: int = 64) -> tuple[OutputCamera, int]:
    """An output camera like ``cv2.getOptimalNewCameraMatrix``: ``alpha = 1`` keeps every
    measured pixel (the corrected image of the whole measured image fits in the output);
    ``alpha = 0`` keeps only valid pixels (the output lies inside that corrected image);
    in between the scale and centre are interpolated linearly.  The aspect ratio a_u/a_v
    of the camera is kept.  Returns the camera and how many outline points could not be
    undistorted (beyond the model's fold; those are ignored).
    """
    if not (0.0 <= alpha <= 1.0):
        raise ValueError("alpha must be in [0, 1]")
    base = same_camera(params, sensor)
    w, h = size if size is not None else sensor.image_size
    lo_u, hi_u, lo_v, hi_v = image_area_px(sensor)
    bu, bv = rectangle_outline((lo_u, hi_u, lo_v, hi_v), per_side)
    uc, vc, ok, _ = undistort_pixels(bu, bv, params, sensor, "exact")
    n_bad = int((~ok).sum())
    if not ok.any():
        raise ValueError("no point of the image outline can be undistorted")
    # corrected metric coordinates of the outline
    xt = (uc - base.c_u) / base.a_u
    yt = (vc - base.c_v) / base.a_v
    side = np.repeat(np.arange(4), per_side)  # 0 top, 1 right, 2 bottom, 3 left
    # outer box: everything; inner box: from the innermost point of each side
    outer = (np.nanmin(xt[ok]), np.nanmax(xt[ok]), np.nanmin(yt[ok]), np.nanmax(yt[ok]))

    def sel(k, fn, arr, default):
        m = ok & (side == k)
        return fn(arr[m]) if m.any() else default

    inner = (sel(3, np.max, xt, outer[0]), sel(1, np.min, xt, outer[1]),
             sel(0, np.max, yt, outer[2]), sel(2, np.min, yt, outer[3]))

    def fit(box, keep_all):
        x0, x1, y0, y1 = box
        # window of w × h output pixels (pixel areas −0.5 … w−0.5) at scale k·(a_u, a_v)
        ku = w / ((x1 - x0) * base.a_u)
        kv = h / ((y1 - y0) * base.a_v)
        k = min(ku, kv) if keep_all else max(ku, kv)
        a_u, a_v = k * base.a_u, k * base.a_v
        c_u = (w - 1) / 2.0 - a_u * (x0 + x1) / 2.0
        c_v = (h - 1) / 2.0 - a_v * (y0 + y1) / 2.0
        return np.array([a_u, a_v, c_u, c_v])

    cam = alpha * fit(outer, True) + (1.0 - alpha) * fit(inner, False)
    return OutputCamera((int(w), int(h)), *(float(x) for x in cam)), n_bad


def remap_tables(params, sensor: Sensor, out: OutputCamera) -> tuple[np.ndarray, np.ndarray]:
    """``map_x``, ``map_y`` (float32, height × width of the output) for ``cv2.remap``: the
    measured-image pixel that each output pixel shows (forward model, eqs 4–6)."""
    from heikkila_cli.model import kernels

    p = np.asarray(params, float)
    w, h = out.size
    map_x, map_y = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    k1, k2, k3, p1, p2 = (float(p[IDX[n]]) for n in names.DISTORTION_TERMS)
    kernels.remap_table(float(out.c_u), float(out.a_u), float(out.c_v), float(out.a_v), k1, k2, k3, p1, p2,
                        float(sensor.Du * p[IDX["s_u"]]), float(p[IDX["u0"]]), float(sensor.Dv), float(p[IDX["v0"]]),
                        map_x, map_y)
    return map_x, map_y

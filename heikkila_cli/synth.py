"""Rendering of circular-dot targets with known ground truth (pure numpy/OpenCV, no I/O).

A target is a list of dots, each a disc of radius ρ (mm) with centre C (3,) and unit normal
n (3,) in target coordinates, so planar grids (:class:`~heikkila_cli.targets.CircleGrid`) and
3-D targets (dots on cube faces) render the same way. A view is a pose x_cam = R·X + t
(camera looks along +z) and the full camera model of eqs 1–6 (lens distortion included).

Rendering
---------
Each pixel's value is the fraction of the pixel square covered by the dots' distorted images
(area-correct anti-aliasing). For every dot, its rim is projected to find a bounding box; only
pixels in that box are touched. A pixel is mapped back to the dot's plane exactly: pixels →
distorted metric image plane (eq 6), Newton iteration on eqs 4–5 for the undistorted point,
then the inverse of the plane homography. There the signed distance to the rim, s = |P − C| − ρ
(mm), and its gradient in pixels give the distance of the pixel centre to the dot's image
edge. Pixels farther than one pixel from the edge are exactly 0 or 1; pixels cut by the edge
are split into S×S sub-cells, and each sub-cell's coverage is the exact area of the sub-cell
square on the inner side of the local tangent line (second-order exact; the residual error
is of order h²/R per unit of rim length for sub-cells of side h, and central symmetric).

Then, in this order: an optional smooth multiplicative illumination (a linear ramp across
the image), an optional Gaussian optical blur (σ in pixels; a symmetric kernel does not move
the centroid), additive Gaussian noise, and quantisation to 8 or 16 bits.

Ground truth per dot
--------------------
* ``projected_centre_px``: C through the full model (eqs 1–6), distortion included;
* ``undistorted_projected_centre_px``: C through the pinhole model (eqs 1–3, 6 without 4–5);
* ``centroid_px`` and ``area_px``: area centroid and area of the dot's distorted image,
  from the renderer's own coverage (first moment over the sub-cells, before blur or noise);
* ``centroid_green_px`` and ``area_green_px``: the same by Green's theorem over the rim
  projected through the forward model (an independent check of the renderer);
* ``in_frame``: the whole dot image plus a 3σ blur margin lies inside the image.

Pixel coordinates have their origin at the centre of the top-left pixel (as OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heikkila_cli.model.camera import IDX, Sensor, distort, distort_jacobian, project_camera_points
from heikkila_cli.model.rotation import matrix_from_rvec, rvec_from_matrix

__all__ = [
    "Dots",
    "RenderOptions",
    "DotTruth",
    "RenderResult",
    "RenderError",
    "dots_from_target",
    "plane_basis",
    "undistort_metric",
    "green_centroids",
    "render_coverage",
    "render_view",
    "shade",
    "generate_poses",
    "illumination_gain",
]


class RenderError(ValueError):
    """A view that cannot be rendered (dot behind the camera, Newton did not converge, …)."""


# ---------------------------------------------------------------------------- dots


@dataclass(frozen=True)
class Dots:
    """Dots of a target: ``centres`` (N, 3) mm, ``normals`` (N, 3) unit, ``radii`` (N,) mm."""

    centres: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    ids: np.ndarray

    def __post_init__(self):
        c = np.asarray(self.centres, float).reshape(-1, 3)
        n = np.asarray(self.normals, float).reshape(-1, 3)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        r = np.broadcast_to(np.asarray(self.radii, float), (len(c),)).copy()
        ids = np.arange(len(c)) if self.ids is None else np.asarray(self.ids).reshape(-1)
        if len(n) != len(c) or len(ids) != len(c):
            raise ValueError("centres, normals and ids must have the same length")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "normals", n)
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "ids", ids)

    def __len__(self) -> int:
        return len(self.centres)


def dots_from_target(target) -> Dots:
    """:class:`Dots` of a :class:`~heikkila_cli.targets.CircleGrid` (or anything with
    ``object_points()``, ``normals()``, ``dot_radius_mm`` and optionally ``ids()``)."""
    if isinstance(target, Dots):
        return target
    ids = target.ids() if hasattr(target, "ids") else None
    return Dots(target.object_points(), target.normals(), target.dot_radius_mm, ids)


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An orthonormal basis (e1, e2) of the plane with unit normal ``normal`` (3,).

    For n = (0, 0, 1) this is the target's x and y axes. e1 × e2 = n.
    """
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - n * (helper @ n)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return e1, e2


def rim_camera_points(centre, normal, radius, R, t, n_samples: int) -> np.ndarray:
    """(M, 3) camera coordinates of M points evenly spaced (in angle) on a dot's rim."""
    e1, e2 = plane_basis(normal)
    theta = 2.0 * np.pi * np.arange(n_samples) / n_samples
    pts = np.asarray(centre, float) + radius * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2)
    return pts @ R.T + t


# ---------------------------------------------------------------------------- inverse mapping


def undistort_metric(ud, vd, params, tol: float = 1e-13, max_iter: int = 50):
    """Invert eqs 4–5 by Newton's method: distorted (u_d, v_d) mm → undistorted (ũ, ṽ) mm.

    Vectorised over any shapes. Returns ``(ut, vt, jac, ok)``: the solution, the forward
    Jacobian ∂(distorted)/∂(ũ, ṽ) there (..., 2, 2), and a boolean mask of the elements whose
    Newton step fell below ``tol`` mm (about 1e-10 px for usual sensors).
    """
    params = np.asarray(params, float)
    ud = np.asarray(ud, float)
    vd = np.asarray(vd, float)
    ut = ud.copy()
    vt = vd.copy()
    ok = np.zeros(ud.shape, dtype=bool)
    for _ in range(max_iter):
        fu, fv = distort(ut, vt, params)
        ru, rv = fu - ud, fv - vd
        jac = distort_jacobian(ut, vt, params)
        a, b, c, d = jac[..., 0, 0], jac[..., 0, 1], jac[..., 1, 0], jac[..., 1, 1]
        det = a * d - b * c
        du = (d * ru - b * rv) / det
        dv = (a * rv - c * ru) / det
        ut = ut - du
        vt = vt - dv
        step = np.maximum(np.abs(du), np.abs(dv))
        ok = step < tol
        if np.all(ok | ~np.isfinite(step)):
            break
    jac = distort_jacobian(ut, vt, params)
    fu, fv = distort(ut, vt, params)
    ok = ok & (np.maximum(np.abs(fu - ud), np.abs(fv - vd)) < 10 * tol + 1e-12 * np.abs(ud) + 1e-12 * np.abs(vd))
    return ut, vt, jac, ok


def _dot_homography(centre, normal, R, t, f):
    """H (3, 3): plane coordinates (a, b, 1) of the dot's plane (mm, origin at C, basis
    :func:`plane_basis`) → homogeneous undistorted metric image point (f·x, f·y, z)."""
    e1, e2 = plane_basis(normal)
    H = np.column_stack([R @ e1, R @ e2, R @ np.asarray(centre, float) + t])
    return np.diag([f, f, 1.0]) @ H


class _DotMap:
    """Pixel → dot plane mapping for one dot: signed rim distance and its pixel gradient."""

    def __init__(self, centre, normal, radius, R, t, params, sensor: Sensor):
        self.params = np.asarray(params, float)
        self.radius = float(radius)
        self.G = np.linalg.inv(_dot_homography(centre, normal, R, t, self.params[IDX["f"]]))
        self.sx = 1.0 / (sensor.Du * self.params[IDX["s_u"]])  # d(metric)/d(pixel), horizontal
        self.sy = 1.0 / sensor.Dv
        self.u0 = self.params[IDX["u0"]]
        self.v0 = self.params[IDX["v0"]]

    def level(self, u, v):
        """Signed distance (mm, in the dot's plane) of pixel points to the rim, s = |P| − ρ
        (negative inside), and its gradient (∂s/∂u, ∂s/∂v) per pixel. Also a mask of points
        where the inverse mapping is valid."""
        ud = (u - self.u0) * self.sx
        vd = (v - self.v0) * self.sy
        ut, vt, J, ok = undistort_metric(ud, vd, self.params)
        G = self.G
        a = G[0, 0] * ut + G[0, 1] * vt + G[0, 2]
        b = G[1, 0] * ut + G[1, 1] * vt + G[1, 2]
        w = G[2, 0] * ut + G[2, 1] * vt + G[2, 2]
        valid = ok & (w > 0)  # w = 1/z: the ray meets the plane in front of the camera
        w = np.where(valid, w, 1.0)
        pa, pb = a / w, b / w
        r = np.hypot(pa, pb)
        s = np.where(valid, r - self.radius, np.inf)
        # ∂s/∂(pa, pb): the unit radial direction
        safe = np.where(r > 0, r, 1.0)
        ga, gb = np.where(r > 0, pa / safe, 1.0), np.where(r > 0, pb / safe, 0.0)
        # ∂(pa, pb)/∂(ũ, ṽ) of the inverse homography
        h00 = (G[0, 0] - pa * G[2, 0]) / w
        h01 = (G[0, 1] - pa * G[2, 1]) / w
        h10 = (G[1, 0] - pb * G[2, 0]) / w
        h11 = (G[1, 1] - pb * G[2, 1]) / w
        gu_t = ga * h00 + gb * h10  # ∂s/∂ũ
        gv_t = ga * h01 + gb * h11  # ∂s/∂ṽ
        # ∂(ũ, ṽ)/∂(u_d, v_d) = J⁻¹;  gradient row-vector times J⁻¹
        j00, j01, j10, j11 = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
        det = j00 * j11 - j01 * j10
        gu_d = (gu_t * j11 - gv_t * j10) / det
        gv_d = (-gu_t * j01 + gv_t * j00) / det
        return s, gu_d * self.sx, gv_d * self.sy, valid


def _halfplane_fraction(t, nx, ny):
    """Fraction of a unit square (centred at 0) where n·x ≤ t, for unit normals n.

    n·x for x uniform in the square is the sum of two uniform variables of widths |nx| and
    |ny|; its distribution function is a sum of four one-sided squares (exact).
    """
    a = np.maximum(np.abs(nx), np.abs(ny))
    b = np.maximum(np.minimum(np.abs(nx), np.abs(ny)), 1e-6)
    p = 0.5 * (a + b)
    q = 0.5 * (a - b)

    def sq(x):
        x = np.maximum(x, 0.0)
        return x * x

    out = (sq(t + p) - sq(t + q) - sq(t - q) + sq(t - p)) / (2.0 * a * b)
    return np.clip(out, 0.0, 1.0)


# ---------------------------------------------------------------------------- Green's theorem


def green_centroids(dots: Dots, rvec, t, params, sensor: Sensor, n_samples: int = 1024):
    """Area and area centroid of each dot's distorted image by Green's theorem.

    The rim is sampled at ``n_samples`` points evenly spaced in angle and projected through
    the full model; the derivatives along the rim are spectral (FFT) and the closed integrals
    use the trapezoidal rule, which converges exponentially for a smooth periodic curve.
    Returns ``(area_px (N,), centroid_px (N, 2))``.
    """
    R = matrix_from_rvec(rvec)
    t = np.asarray(t, float)
    k = np.fft.fftfreq(n_samples, d=1.0 / n_samples)  # integer wavenumbers
    if n_samples % 2 == 0:
        k[n_samples // 2] = 0.0  # the Nyquist mode has no consistent derivative
    areas = np.zeros(len(dots))
    cents = np.zeros((len(dots), 2))
    for i in range(len(dots)):
        xc = rim_camera_points(dots.centres[i], dots.normals[i], dots.radii[i], R, t, n_samples)
        uv = project_camera_points(xc, params, sensor)
        ref = uv.mean(axis=0)
        x = uv[:, 0] - ref[0]
        y = uv[:, 1] - ref[1]
        dx = np.real(np.fft.ifft(1j * k * np.fft.fft(x)))  # d/dθ
        dy = np.real(np.fft.ifft(1j * k * np.fft.fft(y)))
        h = 2.0 * np.pi / n_samples
        a = h * np.sum(x * dy)  # ∮ x dy
        mx = h * np.sum(0.5 * x * x * dy)  # ∮ x²/2 dy = ∬ x dA
        my = -h * np.sum(0.5 * y * y * dx)  # −∮ y²/2 dx = ∬ y dA
        areas[i] = abs(a)
        cents[i] = ref + np.array([mx, my]) / a
    return areas, cents


# ---------------------------------------------------------------------------- coverage


@dataclass
class DotTruth:
    """Ground truth for every dot of one view (arrays aligned with the dots)."""

    ids: np.ndarray
    projected_centre_px: np.ndarray  # (N, 2)
    undistorted_projected_centre_px: np.ndarray  # (N, 2)
    centroid_px: np.ndarray  # (N, 2) from the coverage
    area_px: np.ndarray  # (N,)
    centroid_green_px: np.ndarray  # (N, 2)
    area_green_px: np.ndarray  # (N,)
    bbox: np.ndarray  # (N, 4) u_min, v_min, u_max, v_max of the rim, pixels
    in_frame: np.ndarray  # (N,) bool


def _project_centres(dots: Dots, R, t, params, sensor):
    xc = dots.centres @ R.T + t
    full = project_camera_points(xc, params, sensor)
    p0 = np.asarray(params, float).copy()
    for name in ("k1", "k2", "k3", "p1", "p2"):
        p0[IDX[name]] = 0.0
    pin = project_camera_points(xc, p0, sensor)
    return full, pin


def _subcell_offsets(n_sub: int) -> np.ndarray:
    c = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    gu, gv = np.meshgrid(c, c)
    return np.stack([gu.ravel(), gv.ravel()], axis=1)


def render_coverage(
    dots: Dots,
    rvec,
    t,
    params,
    sensor: Sensor,
    *,
    supersample: int = 8,
    margin_px: float = 0.0,
    rim_samples: int = 1024,
    max_bbox_pixels: int = 20_000_000,
) -> tuple[np.ndarray, DotTruth]:
    """Coverage image (H, W) float64 in [0, 1] and the ground truth of every dot.

    ``supersample``: sub-cells per pixel side in pixels cut by an edge; ``margin_px``: the
    margin (e.g. 3σ of the blur) a dot must keep from the image border to be ``in_frame``;
    ``rim_samples``: rim points for the bounding boxes and Green's theorem.
    Raises :class:`RenderError` for dots not wholly in front of the camera.
    """
    params = np.asarray(params, float)
    R = matrix_from_rvec(rvec)
    t = np.asarray(t, float).reshape(3)
    W, H = sensor.width, sensor.height
    n = len(dots)
    cov = np.zeros((H, W))
    centre_full, centre_pin = _project_centres(dots, R, t, params, sensor)
    area_g, cent_g = green_centroids(dots, rvec, t, params, sensor, rim_samples)
    areas = np.zeros(n)
    cents = np.zeros((n, 2))
    bboxes = np.zeros((n, 4))
    in_frame = np.zeros(n, dtype=bool)
    offs = _subcell_offsets(supersample)
    h = 1.0 / supersample
    for i in range(n):
        xc = rim_camera_points(dots.centres[i], dots.normals[i], dots.radii[i], R, t, rim_samples)
        if np.any(xc[:, 2] <= 0):
            raise RenderError(f"dot {int(dots.ids[i])} is not wholly in front of the camera")
        rim = project_camera_points(xc, params, sensor)
        lo = rim.min(axis=0)
        hi = rim.max(axis=0)
        bboxes[i] = [lo[0], lo[1], hi[0], hi[1]]
        in_frame[i] = bool(
            lo[0] - margin_px >= -0.5 and lo[1] - margin_px >= -0.5
            and hi[0] + margin_px <= W - 0.5 and hi[1] + margin_px <= H - 0.5
        )
        u_lo, v_lo = int(np.floor(lo[0])) - 2, int(np.floor(lo[1])) - 2
        u_hi, v_hi = int(np.ceil(hi[0])) + 2, int(np.ceil(hi[1])) + 2
        nu, nv = u_hi - u_lo + 1, v_hi - v_lo + 1
        if nu * nv > max_bbox_pixels:
            raise RenderError(f"dot {int(dots.ids[i])} covers too many pixels ({nu}×{nv})")
        uu, vv = np.meshgrid(np.arange(u_lo, u_hi + 1, dtype=float), np.arange(v_lo, v_hi + 1, dtype=float))
        dmap = _DotMap(dots.centres[i], dots.normals[i], dots.radii[i], R, t, params, sensor)
        s, gu, gv, valid = dmap.level(uu, vv)
        gn = np.hypot(gu, gv)
        with np.errstate(invalid="ignore", divide="ignore"):
            dist = np.where(valid, s / gn, np.inf)  # pixels to the edge, > 0 outside
        edge = np.abs(dist) <= 1.0
        local = np.where((dist < 0) & ~edge, 1.0, 0.0)
        if np.any(valid & ~edge & (dist < 0) & ((uu == u_lo) | (uu == u_hi) | (vv == v_lo) | (vv == v_hi))):
            raise RenderError(f"dot {int(dots.ids[i])}: its image leaves its bounding box")
        m_u = np.sum(local * uu)
        m_v = np.sum(local * vv)
        if np.any(edge):
            eu = uu[edge]
            ev = vv[edge]
            su = (eu[:, None] + offs[None, :, 0]).ravel()
            sv = (ev[:, None] + offs[None, :, 1]).ravel()
            ss, sgu, sgv, svalid = dmap.level(su, sv)
            sgn = np.hypot(sgu, sgv)
            with np.errstate(invalid="ignore", divide="ignore"):
                tt = np.where(svalid & (sgn > 0), -ss / (sgn * h), -np.inf)  # in sub-cell units
                frac = _halfplane_fraction(tt, sgu / sgn, sgv / sgn)
            frac = np.where(np.isfinite(tt), frac, 0.0)
            frac = frac.reshape(len(eu), -1)
            pix = frac.mean(axis=1)
            local[edge] = pix
            m_u += h * h * np.sum(frac * (eu[:, None] + offs[None, :, 0]))
            m_v += h * h * np.sum(frac * (ev[:, None] + offs[None, :, 1]))
        a = float(local.sum())
        areas[i] = a
        cents[i] = [m_u / a, m_v / a] if a > 0 else [np.nan, np.nan]
        # paste the part inside the image
        cu0, cv0 = max(u_lo, 0), max(v_lo, 0)
        cu1, cv1 = min(u_hi, W - 1), min(v_hi, H - 1)
        if cu0 <= cu1 and cv0 <= cv1:
            cov[cv0 : cv1 + 1, cu0 : cu1 + 1] += local[cv0 - v_lo : cv1 - v_lo + 1, cu0 - u_lo : cu1 - u_lo + 1]
    np.clip(cov, 0.0, 1.0, out=cov)
    truth = DotTruth(
        ids=dots.ids.copy(),
        projected_centre_px=centre_full,
        undistorted_projected_centre_px=centre_pin,
        centroid_px=cents,
        area_px=areas,
        centroid_green_px=cent_g,
        area_green_px=area_g,
        bbox=bboxes,
        in_frame=in_frame,
    )
    return cov, truth


# ---------------------------------------------------------------------------- shading


@dataclass(frozen=True)
class RenderOptions:
    """How coverage becomes an image.

    Grey levels (``background``, ``foreground``, ``noise_sigma``) are in 8-bit units
    (0–255); 16-bit output scales them by 257. ``None`` levels follow the polarity:
    dark-on-light is background 200, dots 40; light-on-dark the reverse.
    ``illumination``: relative gain change across the image along ``illumination_angle_deg``
    (0.4 means the gain goes from 0.8 to 1.2). ``blur_sigma`` in pixels.
    """

    blur_sigma: float = 0.0
    noise_sigma: float = 0.0
    illumination: float = 0.0
    illumination_angle_deg: float = 0.0
    bit_depth: int = 8
    polarity: str = "dark-on-light"
    background: float | None = None
    foreground: float | None = None
    supersample: int = 8

    def levels(self) -> tuple[float, float]:
        light, dark = 200.0, 40.0
        bg_default, fg_default = (light, dark) if self.polarity == "dark-on-light" else (dark, light)
        bg = bg_default if self.background is None else float(self.background)
        fg = fg_default if self.foreground is None else float(self.foreground)
        return bg, fg

    def as_dict(self) -> dict:
        bg, fg = self.levels()
        return {
            "blur_sigma_px": float(self.blur_sigma),
            "noise_sigma_grey": float(self.noise_sigma),
            "illumination": float(self.illumination),
            "illumination_angle_deg": float(self.illumination_angle_deg),
            "bit_depth": int(self.bit_depth),
            "polarity": self.polarity,
            "background_grey": bg,
            "foreground_grey": fg,
            "grey_scale": 257.0 if self.bit_depth == 16 else 1.0,
            "supersample": int(self.supersample),
        }


def illumination_gain(shape: tuple[int, int], amount: float, angle_deg: float) -> np.ndarray:
    """Multiplicative gain (H, W): 1 ± amount/2 linearly across the image along the angle."""
    h, w = shape
    if amount == 0.0:
        return np.ones((h, w))
    a = np.radians(angle_deg)
    dx, dy = np.cos(a), np.sin(a)
    u = (np.arange(w) - (w - 1) / 2.0)[None, :]
    v = (np.arange(h) - (h - 1) / 2.0)[:, None]
    extent = abs(dx) * (w - 1) + abs(dy) * (h - 1)
    proj = (u * dx + v * dy) / max(extent, 1.0)  # in [-1/2, 1/2]
    return 1.0 + amount * proj


def shade(coverage: np.ndarray, options: RenderOptions, rng: np.random.Generator | None = None,
          quantise: bool = True) -> np.ndarray:
    """Coverage (H, W) → image: levels, illumination, blur, noise, quantisation.

    With ``quantise=False`` returns the float image (grey levels of the output bit depth).
    """
    import cv2

    bg, fg = options.levels()
    scale = 257.0 if options.bit_depth == 16 else 1.0
    img = (bg + (fg - bg) * coverage) * scale
    if options.illumination:
        img = img * illumination_gain(img.shape, options.illumination, options.illumination_angle_deg)
    if options.blur_sigma > 0:
        sig = float(options.blur_sigma)
        k = 2 * int(np.ceil(4.0 * sig)) + 1
        img = cv2.GaussianBlur(img, (k, k), sigmaX=sig, sigmaY=sig, borderType=cv2.BORDER_REPLICATE)
    if options.noise_sigma > 0:
        if rng is None:
            raise ValueError("noise needs a random generator")
        img = img + rng.normal(0.0, options.noise_sigma * scale, img.shape)
    if not quantise:
        return img
    top = 65535 if options.bit_depth == 16 else 255
    dtype = np.uint16 if options.bit_depth == 16 else np.uint8
    return np.clip(np.rint(img), 0, top).astype(dtype)


@dataclass
class RenderResult:
    image: np.ndarray
    coverage: np.ndarray
    truth: DotTruth
    rvec: np.ndarray
    t: np.ndarray
    options: RenderOptions = field(default_factory=RenderOptions)


def render_view(dots: Dots, rvec, t, params, sensor: Sensor, options: RenderOptions = RenderOptions(),
                seed: int | None = 0) -> RenderResult:
    """Render one view: coverage, shading and ground truth. Deterministic for a given seed."""
    margin = 3.0 * float(options.blur_sigma)
    cov, truth = render_coverage(dots, rvec, t, params, sensor, supersample=options.supersample,
                                 margin_px=margin)
    rng = np.random.default_rng(seed)
    img = shade(cov, options, rng)
    return RenderResult(img, cov, truth, np.asarray(rvec, float), np.asarray(t, float), options)


# ---------------------------------------------------------------------------- poses


def _axis_angle(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float)
    return matrix_from_rvec(axis / np.linalg.norm(axis) * angle)


def _rims_px(dots: Dots, R, t, params, sensor, n_samples=64):
    out = []
    zmin = np.inf
    for i in range(len(dots)):
        xc = rim_camera_points(dots.centres[i], dots.normals[i], dots.radii[i], R, t, n_samples)
        zmin = min(zmin, float(xc[:, 2].min()))
        out.append(project_camera_points(xc, params, sensor))
    return np.concatenate(out), zmin


def generate_poses(
    sensor: Sensor,
    params,
    target,
    n_views: int,
    seed: int = 0,
    tilt_range_deg: tuple[float, float] = (0.0, 60.0),
    fill: float = 0.7,
    roll_range_deg: tuple[float, float] = (-30.0, 30.0),
    margin_px: float = 8.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses (rvec, t) that keep every dot's rim inside the image with ``margin_px``.

    Tilts (angle between the target normal and the optical axis) are stratified over
    ``tilt_range_deg``; tilt directions are spread round the circle, in-plane rotations drawn
    from ``roll_range_deg``; the target's projection spans about ``fill`` of the image along
    its tighter axis and is shifted at random inside the room left. x_cam = R·X + t.
    """
    dots = dots_from_target(target)
    params = np.asarray(params, float)
    rng = np.random.default_rng(seed)
    W, H = sensor.width, sensor.height
    centre = dots.centres.mean(axis=0)
    normal = dots.normals.mean(axis=0)
    normal /= np.linalg.norm(normal)
    # rotation taking the target's mean normal to the camera's +z axis
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(normal, z)
    if np.linalg.norm(axis) < 1e-12:
        R0 = np.eye(3) if normal @ z > 0 else _axis_angle([1.0, 0.0, 0.0], np.pi)
    else:
        R0 = _axis_angle(axis, np.arccos(np.clip(normal @ z, -1.0, 1.0)))
    f_px = params[IDX["f"]] * sensor.Du * params[IDX["s_u"]]
    extent_mm = np.ptp(dots.centres @ R0.T, axis=0)[:2].max() + 2 * dots.radii.max()
    lo, hi = tilt_range_deg
    phase = rng.uniform(0, 2 * np.pi)
    poses = []
    for k in range(n_views):
        for _attempt in range(50):
            tilt = np.radians(lo + (hi - lo) * (k + rng.uniform()) / n_views) if n_views > 1 else np.radians(
                rng.uniform(lo, hi))
            direction = phase + 2 * np.pi * (k * 0.618034 % 1.0) + rng.normal(0, 0.2)
            roll = np.radians(rng.uniform(*roll_range_deg))
            tilt_axis = np.array([np.cos(direction), np.sin(direction), 0.0])
            R = _axis_angle(tilt_axis, tilt) @ _axis_angle(z, roll) @ R0
            # distance so that the target spans `fill` of the tighter image side
            Z = f_px * extent_mm / (fill * min(W, H))
            t = np.array([0.0, 0.0, Z]) - R @ centre
            ok = False
            for _ in range(30):
                rim, zmin = _rims_px(dots, R, t, params, sensor)
                if zmin <= 0:
                    t[2] *= 1.5
                    continue
                span = np.ptp(rim, axis=0)
                ratio = max(span[0] / W, span[1] / H) / fill
                if abs(ratio - 1.0) < 0.02:
                    ok = True
                    break
                t[2] += (R @ centre + t)[2] * (ratio - 1.0)
            if not ok:
                continue
            # centre the projection, then shift it at random inside the room left
            rim, _ = _rims_px(dots, R, t, params, sensor)
            mid = 0.5 * (rim.min(axis=0) + rim.max(axis=0))
            room = np.array([W, H]) - 1.0 - np.ptp(rim, axis=0) - 2 * margin_px
            if np.any(room < 0):
                continue
            target_mid = np.array([(W - 1) / 2.0, (H - 1) / 2.0]) + rng.uniform(-0.45, 0.45, 2) * room
            for _ in range(20):
                zc = (R @ centre + t)[2]
                shift_px = target_mid - mid
                t[0] += shift_px[0] * zc / f_px
                t[1] += shift_px[1] * zc / (params[IDX["f"]] * sensor.Dv)
                rim, _ = _rims_px(dots, R, t, params, sensor)
                mid = 0.5 * (rim.min(axis=0) + rim.max(axis=0))
                if np.max(np.abs(target_mid - mid)) < 0.5:
                    break
            rim, zmin = _rims_px(dots, R, t, params, sensor, n_samples=256)
            if zmin > 0 and rim.min() >= margin_px - 0.5 and np.all(rim.max(axis=0) <= np.array([W, H]) - 0.5 - margin_px):
                poses.append((rvec_from_matrix(R), t.copy()))
                break
        else:
            raise RenderError(f"could not place view {k} inside the image (fill {fill}, tilt {np.degrees(tilt):.1f}°)")
    return poses

"""Step 4 (§3): the implicit inverse model of eqs 21–22, and exact undistortion.

Notation (the paper's)
----------------------
* (ũ', ṽ'): *distorted* metric image coordinates, mm — what a measured pixel gives through
  eq 22's ũ' = (u − u0)/(D_u·s_u), ṽ' = (v − v0)/D_v;
* (ũ, ṽ): *corrected* (undistorted, pinhole) metric coordinates, mm, ũ = f·x/z (eq 2);
* corrected pixels: the pinhole pixels of eq 3, u = D_u·s_u·ũ + u0, v = D_v·ṽ + v0.

The forward camera model (eqs 4–6, :func:`heikkila_cli.model.camera.distort`) maps (ũ, ṽ)
→ (ũ', ṽ').  The inverse model (eq 21)::

    ũ = [ũ' + ũ'(a1 r² + a2 r⁴) + 2 a3 ũ'ṽ' + a4 (r² + 2ũ'²)] / G
    ṽ = [ṽ' + ṽ'(a1 r² + a2 r⁴) + a3 (r² + 2ṽ'²) + 2 a4 ũ'ṽ'] / G
    G = (a5 r² + a6 ũ' + a7 ṽ' + a8) r² + 1,           r² = ũ'² + ṽ'²        (eq 22)

is linear in a1…a8 once multiplied by G, which gives eq 23, e = T·p, with the rows of T
and e as in the paper (e = ũ' − ũ, ṽ' − ṽ).  Eq 24 is solved here with an SVD-based least
squares solver on a column-scaled T (never the normal equations, whose condition number
is the square of T's), and may be refined by nonlinear least squares on the true
correction error in pixels.

Units of the coefficients: a1, a8 mm⁻²; a2, a5 mm⁻⁴; a3, a4 mm⁻¹; a6, a7 mm⁻³.

Exact undistortion is Newton's method on the forward model, per point, to a tolerance in
pixels, with a convergence certificate per point: a point that does not converge (or
converges to a point outside the region where the distortion is one-to-one) is returned as
NaN and counted, never silently wrong.  The hybrid method starts Newton from the inverse
model.  The per-point loops are compiled (:mod:`heikkila_cli.model.kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heikkila_cli.model import kernels
from heikkila_cli.model.camera import IDX, Sensor, distort, pixel_scale, pixels_to_metric
from heikkila_cli.names import DISTORTION_TERMS

N_COEFFS = 8
COEFF_NAMES = tuple(f"a{i}" for i in range(1, N_COEFFS + 1))
COEFF_UNITS = {
    "a1": "mm^-2", "a2": "mm^-4", "a3": "mm^-1", "a4": "mm^-1",
    "a5": "mm^-4", "a6": "mm^-3", "a7": "mm^-3", "a8": "mm^-2",
}
CHUNK = 1 << 13  # points per block handed to a thread
METHODS = ("inverse", "exact", "hybrid")


# ---------------------------------------------------------------------------- helpers


def metric_to_corrected_pixels(ut, vt, params: np.ndarray, sensor: Sensor):
    """Eq 3: corrected metric (ũ, ṽ) → corrected (pinhole) pixels."""
    su, sv = pixel_scale(params, sensor)
    return su * ut + params[IDX["u0"]], sv * vt + params[IDX["v0"]]


def _distortion_coeffs(params: np.ndarray) -> tuple[float, float, float, float, float]:
    return tuple(float(params[IDX[n]]) for n in DISTORTION_TERMS)  # type: ignore


def radial_fold_radius(params: np.ndarray) -> float:
    """The smallest radius r > 0 (mm) where the radial mapping r ↦ r(1 + k1 r² + k2 r⁴ + k3 r⁶)
    stops increasing (its derivative 1 + 3k1 r² + 5k2 r⁴ + 7k3 r⁶ vanishes); ``inf`` when it
    never does.  Beyond it the forward model folds over and is not invertible."""
    k1, k2, k3, _, _ = _distortion_coeffs(params)
    # polynomial in s = r²: 7k3 s³ + 5k2 s² + 3k1 s + 1
    coeffs = np.array([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0])
    nz = np.flatnonzero(coeffs != 0.0)
    coeffs = coeffs[nz[0]:]
    # a leading coefficient so small that the companion matrix would overflow only adds a
    # root beyond any radius (s > 1e300 mm²): drop it (e.g. a denormal k2)
    while len(coeffs) > 1 and np.abs(coeffs[1:]).max() > 1e300 * abs(coeffs[0]):
        coeffs = coeffs[1:]
    if len(coeffs) < 2:
        return float("inf")
    roots = np.roots(coeffs)
    real = roots[(np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)]
    if real.size == 0:
        return float("inf")
    return float(np.sqrt(real.real.min()))


# ---------------------------------------------------------------------------- the inverse model


@dataclass(frozen=True)
class InverseModel:
    """The eight coefficients of eqs 21–22 for one camera.

    ``a``: (8,) a1…a8; ``params``/``sensor``: the camera (intrinsic vector, Sensor) that
    gives ũ', ṽ' from pixels (eq 22) and corrected pixels from ũ, ṽ (eq 3).
    """

    a: np.ndarray
    params: np.ndarray
    sensor: Sensor

    def correct_pixels(self, u, v):
        """Distorted pixels → corrected (pinhole) pixels, through eqs 22, 21 and 3."""
        ud, vd = pixels_to_metric(u, v, self.params, self.sensor)
        ut, vt = apply_inverse(self.a, ud, vd)
        return metric_to_corrected_pixels(ut, vt, self.params, self.sensor)


def apply_inverse(a, ud, vd):
    """Eqs 21–22 with coefficients ``a`` (8,): distorted (ũ', ṽ') → corrected (ũ, ṽ), mm."""
    a = np.ascontiguousarray(a, dtype=float).reshape(N_COEFFS)
    shape = np.broadcast_shapes(np.shape(ud), np.shape(vd))
    ud, vd = (np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), shape)).ravel() for x in (ud, vd))
    ut, vt = np.empty(ud.size), np.empty(ud.size)
    kernels.inverse_model(a, ud, vd, ut, vt)
    return ut.reshape(shape), vt.reshape(shape)


def inverse_jacobian_coeffs(a, ud, vd) -> np.ndarray:
    """∂(ũ, ṽ)/∂(a1…a8) of eq 21 at the points (ũ', ṽ'). Returns (2, N, 8)."""
    a = np.asarray(a, float)
    ud = np.asarray(ud, float).ravel()
    vd = np.asarray(vd, float).ravel()
    r2 = ud * ud + vd * vd
    g = denominator(a, ud, vd)
    ut, vt = apply_inverse(a, ud, vd)
    ju = np.stack(
        [ud * r2, ud * r2 * r2, 2.0 * ud * vd, r2 + 2.0 * ud * ud,
         -ut * r2 * r2, -ut * ud * r2, -ut * vd * r2, -ut * r2], axis=1) / g[:, None]
    jv = np.stack(
        [vd * r2, vd * r2 * r2, r2 + 2.0 * vd * vd, 2.0 * ud * vd,
         -vt * r2 * r2, -vt * ud * r2, -vt * vd * r2, -vt * r2], axis=1) / g[:, None]
    return np.stack([ju, jv])


# ---------------------------------------------------------------------------- tie points


@dataclass(frozen=True)
class TieGrid:
    """Tie points of §3: an equally spaced grid of corrected points (ũ, ṽ) and their
    distorted images (ũ', ṽ') under the camera model.

    ``extent_px``: (u_min, u_max, v_min, v_max) of the grid in corrected pixels;
    arrays are flat (n_u·n_v,), row-major over v then u, in mm.
    """

    n_u: int
    n_v: int
    margin: float
    extent_px: tuple[float, float, float, float]
    ut: np.ndarray
    vt: np.ndarray
    ud: np.ndarray
    vd: np.ndarray
    cover: str = "image"

    @property
    def n(self) -> int:
        return int(self.ut.size)


def image_area_px(sensor: Sensor) -> tuple[float, float, float, float]:
    """The image area in pixels (origin at the centre of the top-left pixel): pixel
    centres run 0 … W−1, and the area their squares cover is −0.5 … W−0.5."""
    return -0.5, sensor.width - 0.5, -0.5, sensor.height - 0.5


def tie_grid(params, sensor: Sensor, n: int | tuple[int, int] = 40, margin: float = 0.1,
             cover: str = "image") -> TieGrid:
    """The tie-point grid: ``n`` × ``n`` points (or ``(n_u, n_v)``) equally spaced in the
    *corrected* (undistorted) plane and distorted with eqs 4–5.

    ``cover="image"`` (the paper's choice): the grid spans the image area extended by
    ``margin`` (a fraction of the width/height) on each side, in corrected pixels.
    ``cover="measured"``: the span is widened, where needed, to the corrected image of the
    *measured* (distorted) image area extended likewise, so that every measured pixel's
    correction is interpolated, not extrapolated — under strong barrel distortion the image
    corners correct to points outside the first span.
    """
    params = np.asarray(params, dtype=float)
    n_u, n_v = (n, n) if np.isscalar(n) else (int(n[0]), int(n[1]))
    if n_u < 3 or n_v < 3:
        raise ValueError("the tie-point grid needs at least 3 points along each axis")
    if not (0.0 <= margin < 5.0):
        raise ValueError("margin must be in [0, 5)")
    if cover not in ("image", "measured"):
        raise ValueError("cover must be 'image' or 'measured'")
    u_lo, u_hi, v_lo, v_hi = image_area_px(sensor)
    w, h = u_hi - u_lo, v_hi - v_lo
    ext = (u_lo - margin * w, u_hi + margin * w, v_lo - margin * h, v_hi + margin * h)
    if cover == "measured":
        bu, bv = rectangle_outline((u_lo, u_hi, v_lo, v_hi), 256)
        uc, vc, ok, _ = undistort_pixels(bu, bv, params, sensor, "exact")
        if ok.any():
            ext = (min(ext[0], float(uc[ok].min())), max(ext[1], float(uc[ok].max())),
                   min(ext[2], float(vc[ok].min())), max(ext[3], float(vc[ok].max())))
    uu, vv = np.meshgrid(np.linspace(ext[0], ext[1], n_u), np.linspace(ext[2], ext[3], n_v))
    ut, vt = pixels_to_metric(uu.ravel(), vv.ravel(), params, sensor)  # eq 3 inverted: pinhole
    ud, vd = distort(ut, vt, params)  # eqs 4–5
    return TieGrid(n_u, n_v, float(margin), tuple(float(x) for x in ext), ut, vt, ud, vd, cover)


def rectangle_outline(rect, per_side: int) -> tuple[np.ndarray, np.ndarray]:
    """``per_side`` points along each side of (u_min, u_max, v_min, v_max), corners once."""
    u0, u1, v0, v1 = rect
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)
    u = np.concatenate([u0 + (u1 - u0) * t, np.full(per_side, u1), u1 - (u1 - u0) * t, np.full(per_side, u0)])
    v = np.concatenate([np.full(per_side, v0), v0 + (v1 - v0) * t, np.full(per_side, v1), v1 - (v1 - v0) * t])
    return u, v


def design_matrix(ud, vd, ut, vt) -> tuple[np.ndarray, np.ndarray]:
    """Eq 23: T (2N, 8) and e (2N,), rows interleaved u1, v1, u2, v2, … as in the paper."""
    ud, vd, ut, vt = (np.asarray(x, float).ravel() for x in (ud, vd, ut, vt))
    r2 = ud * ud + vd * vd
    r4 = r2 * r2
    n = ud.size
    T = np.empty((2 * n, N_COEFFS))
    T[0::2] = np.stack(
        [-ud * r2, -ud * r4, -2.0 * ud * vd, -(r2 + 2.0 * ud * ud),
         ut * r4, ut * ud * r2, ut * vd * r2, ut * r2], axis=1)
    T[1::2] = np.stack(
        [-vd * r2, -vd * r4, -(r2 + 2.0 * vd * vd), -2.0 * ud * vd,
         vt * r4, vt * ud * r2, vt * vd * r2, vt * r2], axis=1)
    e = np.empty(2 * n)
    e[0::2] = ud - ut
    e[1::2] = vd - vt
    return T, e


@dataclass
class FitReport:
    """How eq 24 was solved: ranks, condition numbers and the refinement's outcome."""

    rank: int
    condition_number: float  # of T as it is
    condition_number_scaled: float  # of T with unit-norm columns (what was solved)
    singular_values_scaled: list[float]
    algebraic_rms_mm: float  # √mean(e − T·p)²
    refine: dict | None = None
    pole: dict | None = None  # set when the plain solution put a pole of eq 22 inside the tie grid

    def as_dict(self) -> dict:
        d = {
            "solver": "least squares via SVD (numpy.linalg.lstsq) on column-scaled T, eq 24",
            "rank": self.rank,
            "condition_number": self.condition_number,
            "condition_number_scaled": self.condition_number_scaled,
            "singular_values_scaled": self.singular_values_scaled,
            "algebraic_rms_mm": self.algebraic_rms_mm,
        }
        if self.refine is not None:
            d["refine"] = self.refine
        if self.pole is not None:
            d["pole"] = self.pole
        return d


def solve_eq24(T: np.ndarray, e: np.ndarray, drop: int = 0) -> tuple[np.ndarray, FitReport]:
    """Least-squares p̂ of e = T·p (eq 24) without forming TᵀT: columns are scaled to unit
    norm (their magnitudes differ by orders, r⁴ against r), then solved by SVD; ``drop``
    leaves out that many directions of the smallest singular values (a truncated SVD)."""
    scale = np.linalg.norm(T, axis=0)
    scale[scale == 0.0] = 1.0
    Ts = T / scale
    if drop:
        U, sv, Vt = np.linalg.svd(Ts, full_matrices=False)
        k = len(sv) - drop
        p_s, rank = Vt[:k].T @ ((U[:, :k].T @ e) / sv[:k]), k
    else:
        p_s, _, rank, sv = np.linalg.lstsq(Ts, e, rcond=None)
    p = p_s / scale
    sv_raw = np.linalg.svd(T, compute_uv=False)
    report = FitReport(
        rank=int(rank),
        condition_number=float(sv_raw[0] / sv_raw[-1]) if sv_raw[-1] > 0 else float("inf"),
        condition_number_scaled=float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf"),
        singular_values_scaled=[float(x) for x in sv],
        algebraic_rms_mm=float(np.sqrt(np.mean((e - T @ p) ** 2))),
    )
    return p, report


POLE_MARGIN = 0.1  # eq 22's denominator must stay above this over the tie grid


def denominator(a, ud, vd) -> np.ndarray:
    """Eq 22's denominator 1 + a5·r⁴ + a6·ũ'·r² + a7·ṽ'·r² + a8·r² at distorted points."""
    ud, vd = np.asarray(ud, float), np.asarray(vd, float)
    r2 = ud * ud + vd * vd
    return 1.0 + r2 * (a[4] * r2 + a[5] * ud + a[6] * vd + a[7])


def correction_error_px(a, ud, vd, ut, vt, params, sensor: Sensor) -> np.ndarray:
    """The correction error of eqs 21–22 in pixels: (N, 2) [Δu, Δv] = corrected pixels from
    the model minus the true corrected pixels."""
    su, sv = pixel_scale(np.asarray(params, float), sensor)
    uc, vc = apply_inverse(a, ud, vd)
    return np.stack([su * (uc - np.ravel(ut)), sv * (vc - np.ravel(vt))], axis=-1).reshape(-1, 2)


def refine_coeffs(a0, grid: TieGrid, params, sensor: Sensor) -> tuple[np.ndarray, dict]:
    """Nonlinear least squares (scipy's Levenberg–Marquardt) of a1…a8 on the true
    correction error in pixels over the tie points, started from ``a0``."""
    from scipy.optimize import least_squares

    su, sv = pixel_scale(np.asarray(params, float), sensor)
    w = np.array([su, sv])

    def residuals(a):
        return correction_error_px(a, grid.ud, grid.vd, grid.ut, grid.vt, params, sensor).ravel()

    def jacobian(a):
        j = inverse_jacobian_coeffs(a, grid.ud, grid.vd)  # (2, N, 8)
        return (j * w[:, None, None]).transpose(1, 0, 2).reshape(-1, N_COEFFS)

    r0 = residuals(a0)
    x_scale = np.maximum(np.abs(a0), 1e-12)
    sol = least_squares(residuals, a0, jac=jacobian, method="lm", x_scale=x_scale,
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200)
    a = sol.x
    if not np.all(np.isfinite(a)) or np.sum(sol.fun**2) > np.sum(r0**2):
        a, status = np.asarray(a0, float), "kept linear solution (refinement did not improve it)"
    else:
        status = sol.message
    info = {
        "method": "scipy.optimize.least_squares (lm) on the correction error in pixels over the tie points",
        "evaluations": int(sol.nfev),
        "status": str(status),
        "tie_rms_px_before": float(np.sqrt(np.mean(r0.reshape(-1, 2) ** 2) * 2)),
        "tie_rms_px_after": float(np.sqrt(np.mean(residuals(a).reshape(-1, 2) ** 2) * 2)),
    }
    return a, info


@dataclass
class InverseFit:
    model: InverseModel
    grid: TieGrid
    report: FitReport
    a_linear: np.ndarray = field(default_factory=lambda: np.zeros(N_COEFFS))


def fit_inverse(params, sensor: Sensor, n: int | tuple[int, int] = 40, margin: float = 0.1,
                refine: bool = False, cover: str = "image") -> InverseFit:
    """Fit eqs 21–22 for a camera: tie grid (:func:`tie_grid`) → eq 23 → eq 24, then
    optionally the nonlinear refinement of :func:`refine_coeffs`."""
    params = np.asarray(params, dtype=float)
    grid = tie_grid(params, sensor, n, margin, cover)
    T, e = design_matrix(grid.ud, grid.vd, grid.ut, grid.vt)
    a_lin, report = solve_eq24(T, e)
    g_min = float(denominator(a_lin, grid.ud, grid.vd).min())
    if not g_min > POLE_MARGIN:
        # eq 24 minimises the error times the denominator: along its weakest direction (a
        # numerator term and a denominator term nearly cancelling) it can move a pole into
        # the image at no algebraic cost. Without that direction the pole leaves.
        a_cut, cut_report = solve_eq24(T, e, drop=1)
        g_cut = float(denominator(a_cut, grid.ud, grid.vd).min())
        better = g_cut > g_min
        if better:
            a_lin, report = a_cut, cut_report
        report.pole = {"min_denominator_plain": g_min, "min_denominator": g_cut if better else g_min,
                       "dropped_directions": int(better),
                       "note": "the plain eq 24 solution had a pole (denominator of eq 22 ≤ "
                               f"{POLE_MARGIN}) inside the tie grid; solved again without its weakest direction"}
    a = a_lin
    if refine:
        a, report.refine = refine_coeffs(a_lin, grid, params, sensor)
    return InverseFit(InverseModel(np.asarray(a, float), params, sensor), grid, report, a_lin)


def error_stats(err: np.ndarray) -> dict:
    """max and RMS of the error length in pixels, and the largest |Δu|, |Δv| separately."""
    err = np.asarray(err, float).reshape(-1, 2)
    d = np.hypot(err[:, 0], err[:, 1])
    return {
        "n": int(d.size),
        "max_px": float(d.max()),
        "rms_px": float(np.sqrt(np.mean(d * d))),
        "max_abs_du_px": float(np.abs(err[:, 0]).max()),
        "max_abs_dv_px": float(np.abs(err[:, 1]).max()),
    }


def evaluate(model: InverseModel, grid: TieGrid | None = None, n_random: int = 2000, seed: int = 0,
             tol_px: float = 1e-12) -> dict:
    """Correction error of the inverse model in pixels.

    * ``tie_points``: over the tie grid (the fitting residual, Fig. 3);
    * ``random_points``: the paper's second experiment — ``n_random`` uniform random
      corrected points in the image area (seeded), distorted, then corrected;
    * ``random_distorted_points``: ``n_random`` uniform random *measured* (distorted) pixel
      positions anywhere in the image, the truth from exact undistortion (Newton to
      ``tol_px``): what a user's points see, including the image corners, which lie outside
      the corrected image area under barrel distortion.
    """
    p, s = model.params, model.sensor
    out: dict = {}
    if grid is not None:
        out["tie_points"] = error_stats(correction_error_px(model.a, grid.ud, grid.vd, grid.ut, grid.vt, p, s))
    rng = np.random.default_rng(seed)
    u_lo, u_hi, v_lo, v_hi = image_area_px(s)
    u = rng.uniform(u_lo, u_hi, n_random)
    v = rng.uniform(v_lo, v_hi, n_random)
    ut, vt = pixels_to_metric(u, v, p, s)
    ud, vd = distort(ut, vt, p)
    out["random_points"] = {"seed": int(seed), "space": "corrected image area, then distorted",
                            **error_stats(correction_error_px(model.a, ud, vd, ut, vt, p, s))}
    u = rng.uniform(u_lo, u_hi, n_random)
    v = rng.uniform(v_lo, v_hi, n_random)
    ud, vd = pixels_to_metric(u, v, p, s)
    res = undistort_metric(ud, vd, p, s, method="exact", tol_px=tol_px)
    ok = res.converged
    stats = {"seed": int(seed), "space": "distorted (measured) image area, truth by Newton",
             "not_invertible": int((~ok).sum())}
    if ok.any():
        stats.update(error_stats(correction_error_px(model.a, ud[ok], vd[ok], res.ut[ok], res.vt[ok], p, s)))
    out["random_distorted_points"] = stats
    return out


# ---------------------------------------------------------------------------- exact undistortion


@dataclass
class Undistorted:
    """Result of undistortion: corrected metric coordinates (mm; NaN where not converged),
    a per-point convergence mask and the Newton iterations each point took."""

    ut: np.ndarray
    vt: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray


def second_derivative_bound(coeffs, r: float) -> float:
    """M(r): a bound on |d²F/dε²| of eqs 4–5 along any unit direction, for |x| ≤ r (mm⁻¹).

    With F(x) = x·h(|x|²) + t(x), h(s) = 1 + k1 s + k2 s² + k3 s³ and t the quadratic
    tangential part, the second derivative of the radial part along a unit d is
    h'·(4d(x·d) + 2x) + 4h''·x(x·d)², of length ≤ 6|h'|·r + 4|h''|·r³; the tangential
    part's is constant, of length ≤ 8(|p1| + |p2|).  Over 0 ≤ s ≤ r², |h'| ≤ |k1| +
    2|k2|s + 3|k3|s² and |h''| ≤ 2|k2| + 6|k3|s (the triangle inequality).
    """
    b0, b1, b2, b3 = kernels.bound_coeffs(*coeffs)
    return float(r * (b0 + r * r * (b1 + r * r * b2)) + b3)


def undistort_metric(ud, vd, params, sensor: Sensor, method: str = "exact", model: InverseModel | None = None,
                     tol_px: float = 1e-10, max_iter: int = 50, workers: int = 1) -> Undistorted:
    """Distorted (ũ', ṽ') mm → corrected (ũ, ṽ) mm, arrays of any (matching) shape.

    ``method``: ``inverse`` (eqs 21–22 only), ``exact`` (Newton from the distorted point),
    ``hybrid`` (Newton from the inverse model's answer).  ``tol_px``: the bound on each
    returned point's error, in pixels (the certificate of :func:`kernels.undistort`).
    ``workers``: threads over blocks of points (the result does not depend on it).
    """
    return _undistort(ud, vd, (1.0, 0.0, 1.0, 0.0), params, sensor, method, model, tol_px, max_iter, workers)


def undistort_pixels(u, v, params, sensor: Sensor, method: str = "exact", model: InverseModel | None = None,
                     tol_px: float = 1e-10, max_iter: int = 50, workers: int = 1):
    """Distorted (measured) pixels → corrected pixels (eq 3's pinhole pixels,
    u = D_u·s_u·ũ + u0, v = D_v·ṽ + v0).

    Returns ``(u_c, v_c, converged, iterations)``; non-converged points are NaN.
    """
    params = np.asarray(params, dtype=float)
    su, sv = pixel_scale(params, sensor)
    affine = (su, float(params[IDX["u0"]]), sv, float(params[IDX["v0"]]))
    res = _undistort(u, v, affine, params, sensor, method, model, tol_px, max_iter, workers)
    return res.ut, res.vt, res.converged, res.iterations


def _undistort(pu, pv, affine, params, sensor, method, model, tol_px, max_iter, workers) -> Undistorted:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}")
    if method in ("inverse", "hybrid") and model is None:
        raise ValueError(f"method {method!r} needs an inverse model")
    if not (tol_px > 0.0):
        raise ValueError("tol_px must be positive")
    params = np.asarray(params, dtype=float)
    shape = np.broadcast_shapes(np.shape(pu), np.shape(pv))
    fu, fv = (np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), shape)).ravel() for x in (pu, pv))
    n = fu.size
    ou, ov = np.empty(n), np.empty(n)
    conv = np.empty(n, dtype=bool)
    iters = np.zeros(n, dtype=np.int32)
    a = np.zeros(N_COEFFS) if model is None else np.ascontiguousarray(model.a, dtype=float)
    c = _distortion_coeffs(params)
    args = (np.array(affine, float), kernels.METHOD[method], a, np.array(c), kernels.bound_coeffs(*c),
            max(pixel_scale(params, sensor)), float(tol_px), int(max_iter), radial_fold_radius(params) ** 2)

    def block(s: int, e: int) -> None:
        kernels.undistort(fu[s:e], fv[s:e], *args, ou[s:e], ov[s:e], conv[s:e], iters[s:e])

    if workers > 1 and n > CHUNK:  # the kernel releases the GIL; points are independent
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=int(workers)) as pool:
            list(pool.map(lambda s: block(s, min(s + CHUNK, n)), range(0, n, CHUNK)))
    else:
        block(0, n)
    return Undistorted(ou.reshape(shape), ov.reshape(shape), conv.reshape(shape), iters.reshape(shape))


def distort_pixels(u, v, params, sensor: Sensor):
    """Corrected (pinhole) pixels → distorted pixels: the forward model (eqs 3⁻¹, 4–6)."""
    params = np.asarray(params, dtype=float)
    ut, vt = pixels_to_metric(u, v, params, sensor)
    ud, vd = distort(ut, vt, params)
    return metric_to_corrected_pixels(ud, vd, params, sensor)


# ---------------------------------------------------------------------------- where the inverse model holds


def fitted_region_mask(u, v, uc, vc, params, sensor: Sensor, extent_px, tol_px: float = 1.0) -> np.ndarray:
    """True for the measured points (u, v) that lie inside the region the inverse model was
    fitted on, given its answers (uc, vc).

    The tie points cover the rectangle ``extent_px`` (u_min, u_max, v_min, v_max) in
    corrected pixels and the fitted region is its image under the camera model. A point is
    in that region exactly when some corrected point of the rectangle distorts onto it: the
    test is that the answer lies in the rectangle and distorts back onto the measured point
    within ``tol_px``. Elsewhere eqs 21–22 extrapolate and their answer can be far off while
    looking plausible.
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    uc = np.asarray(uc, float)
    vc = np.asarray(vc, float)
    u0, u1, v0, v1 = (float(x) for x in extent_px)
    with np.errstate(invalid="ignore", over="ignore"):
        inside = np.isfinite(uc) & np.isfinite(vc) & (uc >= u0) & (uc <= u1) & (vc >= v0) & (vc <= v1)
        du, dv = distort_pixels(np.where(inside, uc, u0), np.where(inside, vc, v0), params, sensor)
        back = np.hypot(du - u, dv - v) <= tol_px
    return inside & back


def fold_inside_image(params, sensor: Sensor) -> tuple[float, float] | None:
    """Where the forward model folds over inside the corrected image area: ``(fold radius,
    largest radius of the image area)`` in mm when the radial mapping stops increasing
    before the image corners, else None. No inverse model (and no undistortion) is unique
    beyond the fold."""
    params = np.asarray(params, float)
    r_fold = radial_fold_radius(params)
    if not np.isfinite(r_fold):
        return None
    u_lo, u_hi, v_lo, v_hi = image_area_px(sensor)
    cu = np.array([u_lo, u_hi, u_hi, u_lo])
    cv = np.array([v_lo, v_lo, v_hi, v_hi])
    ut, vt = pixels_to_metric(cu, cv, params, sensor)
    r_max = float(np.max(np.hypot(ut, vt)))
    return (float(r_fold), r_max) if r_fold < r_max else None

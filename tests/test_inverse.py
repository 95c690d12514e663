"""Step 4: the implicit inverse model (eqs 21–24) and exact undistortion.

Ground truth comes from the forward camera model through an independent path
(``camera.project`` of 3-D points: distorted pixels; ``camera.project_undistorted``:
corrected pixels), never from the inverse module itself.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from heikkila_cli.model.camera import IDX, Sensor, project_camera_points, project_undistorted
from heikkila_cli.model import inverse as inv

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
# Table 1 (k3 = 0)
TABLE1 = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])


def strong(factor=3.0):
    p = TABLE1.copy()
    p[IDX["k1"]] *= factor
    return p


def truth_pairs(params, n=3000, seed=7, margin=0.0, measured=False):
    """Random rays whose pinhole image lies in the image area (widened by ``margin`` of its
    size on each side): (distorted px, corrected px), both from camera.py's projection
    functions (eqs 1–6); with ``measured`` only the rays whose distorted pixel lies in the
    (measured) image area."""
    rng = np.random.default_rng(seed)
    w, h = SONY.width, SONY.height
    u = rng.uniform(-0.5 - margin * w, w - 0.5 + margin * w, n)
    v = rng.uniform(-0.5 - margin * h, h - 0.5 + margin * h, n)
    f = params[IDX["f"]]
    # camera point on the ray of pinhole pixel (u, v): x/z = ũ/f
    x = (u - params[IDX["u0"]]) / (SONY.Du * params[IDX["s_u"]]) / f
    y = (v - params[IDX["v0"]]) / SONY.Dv / f
    z = rng.uniform(300.0, 3000.0, n)
    xc = np.stack([x * z, y * z, z], axis=1)
    dist = project_camera_points(xc, params, SONY)
    corr = project_undistorted(xc, np.zeros(3), np.zeros(3), params, SONY)
    if not measured:
        return dist, corr
    keep = (dist[:, 0] >= -0.5) & (dist[:, 0] <= w - 0.5) & (dist[:, 1] >= -0.5) & (dist[:, 1] <= h - 0.5)
    return dist[keep], corr[keep]


def image_grid(nu=193, nv=145):
    """Distorted pixel positions over the whole image, borders and corners included."""
    uu, vv = np.meshgrid(np.linspace(-0.5, SONY.width - 0.5, nu), np.linspace(-0.5, SONY.height - 0.5, nv))
    return uu.ravel(), vv.ravel()


def forward_px(uc, vc, params):
    """Corrected pixels → distorted pixels with camera.project_camera_points (independent)."""
    f = params[IDX["f"]]
    x = (uc - params[IDX["u0"]]) / (SONY.Du * params[IDX["s_u"]]) / f
    y = (vc - params[IDX["v0"]]) / SONY.Dv / f
    d = project_camera_points(np.stack([x, y, np.ones_like(x)], axis=1), params, SONY)
    return d[:, 0], d[:, 1]


# ---------------------------------------------------------------------------- eqs 21–24


def test_design_matrix_is_eq23_of_eq21():
    """e − T·p equals G·(eq 21 − ũ) for any p: T and e are eq 21 multiplied out by G."""
    rng = np.random.default_rng(1)
    ud, vd, ut, vt = (rng.uniform(-3, 3, 50) for _ in range(4))
    a = rng.normal(0, 1e-3, 8)
    T, e = inv.design_matrix(ud, vd, ut, vt)
    r2 = ud**2 + vd**2
    G = (a[4] * r2 + a[5] * ud + a[6] * vd + a[7]) * r2 + 1.0  # eq 22
    # eq 21 written out here, independently of apply_inverse
    mu = (ud + ud * (a[0] * r2 + a[1] * r2**2) + 2 * a[2] * ud * vd + a[3] * (r2 + 2 * ud**2)) / G
    mv = (vd + vd * (a[0] * r2 + a[1] * r2**2) + a[2] * (r2 + 2 * vd**2) + 2 * a[3] * ud * vd) / G
    lhs = e - T @ a
    np.testing.assert_allclose(lhs[0::2], G * (mu - ut), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(lhs[1::2], G * (mv - vt), rtol=1e-10, atol=1e-13)
    cu, cv = inv.apply_inverse(a, ud, vd)
    np.testing.assert_allclose(cu, mu, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(cv, mv, rtol=1e-13, atol=1e-15)


def test_tie_grid_is_undistorted_grid_distorted_by_camera_model():
    g = inv.tie_grid(TABLE1, SONY, 40, 0.1)
    assert g.n == 1600
    # extent: image area (−0.5 … W−0.5) extended by 10 % of its size on each side
    assert g.extent_px == pytest.approx((-0.5 - 76.8, 767.5 + 76.8, -0.5 - 57.6, 575.5 + 57.6))
    uc, vc = inv.metric_to_corrected_pixels(g.ut, g.vt, TABLE1, SONY)
    assert np.allclose(np.unique(np.round(uc, 9)).size, 40)
    du, dv = forward_px(uc, vc, TABLE1)
    su, sv = inv.pixel_scale(TABLE1, SONY)
    np.testing.assert_allclose(su * g.ud + TABLE1[IDX["u0"]], du, atol=1e-9)
    np.testing.assert_allclose(sv * g.vd + TABLE1[IDX["v0"]], dv, atol=1e-9)


def test_paper_experiment_table1():
    """Table 1 camera, 40 × 40 grid, eq 24: < 0.001 px over 2000 random points in the image."""
    fit = inv.fit_inverse(TABLE1, SONY, 40, 0.1)
    ev = inv.evaluate(fit.model, fit.grid, n_random=2000, seed=0)
    print("\nTable 1:", json.dumps({k: {kk: ev[k][kk] for kk in ("max_px", "rms_px")} for k in ev}),
          "cond", fit.report.condition_number, "scaled", fit.report.condition_number_scaled)
    assert ev["random_points"]["max_px"] < 1e-3
    assert ev["random_distorted_points"]["max_px"] < 1e-3
    assert ev["random_distorted_points"]["not_invertible"] == 0
    # the tie grid reaches 10 % outside the image, where the fit is worse: reported, and bounded
    assert ev["tie_points"]["max_px"] < 0.01
    assert fit.report.rank == 8
    assert fit.report.condition_number_scaled < fit.report.condition_number
    # independent truth: 3-D rays projected by camera.py
    dist, corr = truth_pairs(TABLE1)
    uc, vc = fit.model.correct_pixels(dist[:, 0], dist[:, 1])
    err = np.hypot(uc - corr[:, 0], vc - corr[:, 1])
    assert err.max() < 1e-3
    assert err.max() > 1e-6  # an 8-parameter approximation, not exact: the test can tell


def test_strong_distortion_reported_honestly():
    """k1 at 3× Table 1: the inverse model alone is ~0.01 px; hybrid is exact."""
    p = strong(3.0)
    lin = inv.fit_inverse(p, SONY)
    ref = inv.fit_inverse(p, SONY, refine=True)
    ev_lin = inv.evaluate(lin.model, lin.grid)
    ev_ref = inv.evaluate(ref.model, ref.grid)
    print("\n3x k1 linear:", ev_lin["random_points"]["max_px"], ev_lin["random_distorted_points"]["max_px"],
          "refined:", ev_ref["random_points"]["max_px"], ev_ref["random_distorted_points"]["max_px"])
    assert ev_lin["random_points"]["max_px"] < 0.02  # measured 0.012 px
    assert ev_ref["tie_points"]["rms_px"] < ev_lin["tie_points"]["rms_px"]  # refinement minimises this
    dist, corr = truth_pairs(p)
    uc, vc, ok, _ = inv.undistort_pixels(dist[:, 0], dist[:, 1], p, SONY, "hybrid", lin.model)
    assert ok.all()
    assert np.hypot(uc - corr[:, 0], vc - corr[:, 1]).max() < 1e-6


@pytest.mark.parametrize("v0", [260.0, 291.0])
def test_no_pole_of_eq22_inside_the_image(v0):
    """A wide lens with k1, k2 both negative (hypothesis found it): the plain eq 24 solution
    drifts along its weakest direction (a1 against a8) until eq 22's denominator crosses zero
    inside the tie grid, and corrects by 0.8–36 px wrong at no algebraic cost. The fit must
    see the pole and solve without that direction: corrections within 0.03 px of the 3-D
    truth (the model's own limit here is ~0.01 px)."""
    p = np.array([1.0, 6.0, 340.0, v0, -0.0022662751228316558, -3.397026834515373e-05, 0.0, 0.0, 0.0])
    fit = inv.fit_inverse(p, SONY)
    assert fit.report.pole is not None and fit.report.pole["dropped_directions"] == 1
    assert fit.report.pole["min_denominator_plain"] <= inv.POLE_MARGIN < fit.report.pole["min_denominator"]
    assert fit.report.as_dict()["pole"] == fit.report.pole
    dist, corr = truth_pairs(p)
    uc, vc = fit.model.correct_pixels(dist[:, 0], dist[:, 1])
    assert np.hypot(uc - corr[:, 0], vc - corr[:, 1]).max() < 0.03
    # a camera without the problem keeps the plain solution (and its artefact is unchanged)
    assert inv.fit_inverse(TABLE1, SONY).report.pole is None
    assert "pole" not in inv.fit_inverse(TABLE1, SONY).report.as_dict()


def test_refinement_never_worse_on_tie_points():
    fit = inv.fit_inverse(TABLE1, SONY, refine=True)
    r = fit.report.refine
    assert r["tie_rms_px_after"] <= r["tie_rms_px_before"]
    assert not np.array_equal(fit.a_linear, fit.model.a)


def test_cover_measured_widens_grid_for_strong_barrel():
    p = strong(3.0)
    a = inv.fit_inverse(p, SONY, cover="image")
    b = inv.fit_inverse(p, SONY, cover="measured")
    assert b.grid.extent_px[0] < a.grid.extent_px[0] and b.grid.extent_px[3] > a.grid.extent_px[3]
    ea = inv.evaluate(a.model, a.grid)["random_distorted_points"]["max_px"]
    eb = inv.evaluate(b.model, b.grid)["random_distorted_points"]["max_px"]
    assert eb < ea  # image corners are interpolated, not extrapolated


def test_fit_is_deterministic():
    a = inv.fit_inverse(TABLE1, SONY, refine=True).model.a
    b = inv.fit_inverse(TABLE1, SONY, refine=True).model.a
    assert np.array_equal(a, b)


# ---------------------------------------------------------------------------- exact and hybrid


@pytest.mark.parametrize("factor", [1.0, 3.0])
@pytest.mark.parametrize("method", ["exact", "hybrid"])
def test_round_trip_whole_image(method, factor):
    """distorted pixel → undistort → forward model (camera.py) → same pixel, < 1e-8 px."""
    p = strong(factor)
    model = inv.fit_inverse(p, SONY).model
    u, v = image_grid()
    uc, vc, ok, it = inv.undistort_pixels(u, v, p, SONY, method, model)
    assert ok.all()
    du, dv = forward_px(uc, vc, p)
    assert np.hypot(du - u, dv - v).max() < 1e-8
    # against the 3-D truth too
    dist, corr = truth_pairs(p)
    uc, vc, ok, _ = inv.undistort_pixels(dist[:, 0], dist[:, 1], p, SONY, method, model)
    assert ok.all() and np.hypot(uc - corr[:, 0], vc - corr[:, 1]).max() < 1e-8


@pytest.mark.parametrize("tol", [1e-4, 1e-7, 1e-10])
def test_tolerance_is_a_bound_on_the_error(tol):
    p = strong(3.0)
    model = inv.fit_inverse(p, SONY).model
    dist, corr = truth_pairs(p, n=20000, seed=3)
    for method in ("exact", "hybrid"):
        uc, vc, ok, _ = inv.undistort_pixels(dist[:, 0], dist[:, 1], p, SONY, method, model, tol_px=tol)
        assert ok.all()
        err = np.hypot(uc - corr[:, 0], vc - corr[:, 1])
        assert err.max() <= tol + 1e-11, (method, err.max())


def test_hybrid_needs_fewer_iterations_than_exact():
    model = inv.fit_inverse(TABLE1, SONY).model
    u, v = image_grid(101, 77)
    _, _, _, it_e = inv.undistort_pixels(u, v, TABLE1, SONY, "exact")
    _, _, _, it_h = inv.undistort_pixels(u, v, TABLE1, SONY, "hybrid", model)
    assert it_h.mean() < it_e.mean()


def test_beyond_the_fold_is_nan_never_wrong():
    """k1 strongly negative, k2 = 0: r(1 + k1 r²) peaks at r = 1/√(−3k1); measured points
    beyond that distorted radius have no preimage and must come back as NaN."""
    p = TABLE1.copy()
    p[IDX["k1"]], p[IDX["k2"]] = -0.03, 0.0
    p[IDX["p1"]] = p[IDX["p2"]] = 0.0
    r_fold = 1.0 / np.sqrt(0.09)
    assert inv.radial_fold_radius(p) == pytest.approx(r_fold, rel=1e-12)
    rd_max = r_fold * (1 - 0.03 * r_fold**2)  # largest distorted radius, mm
    u, v = image_grid(97, 73)
    ud, vd = inv.pixels_to_metric(u, v, p, SONY)
    rd = np.hypot(ud, vd)
    assert (rd > rd_max).any() and (rd < rd_max).any()
    for method in ("exact", "hybrid"):
        model = inv.fit_inverse(p, SONY, margin=0.0).model if method == "hybrid" else None
        uc, vc, ok, _ = inv.undistort_pixels(u, v, p, SONY, method, model)
        assert not ok[rd > rd_max * (1 + 1e-9)].any()
        assert np.isnan(uc[~ok]).all() and np.isnan(vc[~ok]).all()
        good = ok
        assert good[rd < rd_max * 0.999].all()
        du, dv = forward_px(uc[good], vc[good], p)
        assert np.hypot(du - u[good], dv - v[good]).max() < 1e-8
        # the preimages found lie on the physical branch, inside the fold
        ut, vt = inv.pixels_to_metric(uc[good], vc[good], p, SONY)
        assert (np.hypot(ut, vt) <= r_fold).all()


def test_shapes_and_chunks():
    model = inv.fit_inverse(TABLE1, SONY).model
    rng = np.random.default_rng(0)
    n = inv.CHUNK * 2 + 17  # several blocks and a ragged one
    u = rng.uniform(0, 767, n).reshape(1, -1)
    v = rng.uniform(0, 575, n).reshape(1, -1)
    for method in ("inverse", "exact", "hybrid"):
        uc, vc, ok, _ = inv.undistort_pixels(u, v, TABLE1, SONY, method, model)
        assert uc.shape == u.shape and ok.shape == u.shape
        one = inv.undistort_pixels(u[0, :5], v[0, :5], TABLE1, SONY, method, model)
        # each point's answer depends on that point alone, not on the others in its block
        np.testing.assert_array_equal(one[0], uc[0, :5])
        np.testing.assert_array_equal(one[1], vc[0, :5])
        two = inv.undistort_pixels(u, v, TABLE1, SONY, method, model, workers=2)
        np.testing.assert_array_equal(two[0], uc)


@pytest.mark.parametrize("factor", [1.0, 3.0])
def test_hybrid_every_measured_point_within_its_tolerance(factor):
    """Over the whole measured image, corners included: every point converges and lies
    within tol_px of the 3-D truth (+ 1e-12 px, ~3× the truth's own rounding, ~3e-13 px).
    On the strong camera some points need more than the two steps of the common path
    (they go through the general Newton): both paths are checked."""
    p = strong(factor)
    model = inv.fit_inverse(p, SONY).model
    dist, corr = truth_pairs(p, n=40000, seed=11, margin=0.3, measured=True)
    assert dist.shape[0] > 15000
    for tol in (1e-7, 1e-10):
        uc, vc, ok, it = inv.undistort_pixels(dist[:, 0], dist[:, 1], p, SONY, "hybrid", model, tol_px=tol)
        assert ok.all()
        err = np.hypot(uc - corr[:, 0], vc - corr[:, 1])
        assert err.max() <= tol + 1e-12, (tol, err.max())
    if factor == 3.0:
        assert (it <= 2).mean() > 0.9 and (it >= 3).any()


def test_inverse_model_dividing_by_zero_is_nan_and_hybrid_still_certified():
    """An inverse model whose G (eq 22) is 0 at the measured point: the inverse method gives
    NaN (not an exception, not a number), the hybrid starts from the distorted point instead
    and is certified; the reference is scipy's root finder on camera.distort."""
    from scipy.optimize import root

    from heikkila_cli.model.camera import distort, pixel_scale

    p = strong(3.0)
    a = np.zeros(8)
    a[7] = -1.0  # G = 1 + a8·r² = 0 at r = 1 mm
    model = inv.InverseModel(a, p, SONY)
    ud, vd = np.array([1.0, 0.6, -2.0]), np.array([0.0, 0.8, 1.5])  # r = 1, 1, 2.5 mm
    res = inv.undistort_metric(ud, vd, p, SONY, "inverse", model)
    assert not res.converged[:2].any() and np.isnan(res.ut[:2]).all() and np.isnan(res.vt[:2]).all()
    assert res.converged[2] and np.isfinite(res.ut[2])
    hyb = inv.undistort_metric(ud, vd, p, SONY, "hybrid", model)
    assert hyb.converged.all()
    s_max = max(pixel_scale(p, SONY))
    for i in range(3):
        sol = root(lambda x: np.array(distort(x[0], x[1], p)) - [ud[i], vd[i]], [ud[i], vd[i]], tol=1e-15)
        assert sol.success
        assert s_max * np.hypot(hyb.ut[i] - sol.x[0], hyb.vt[i] - sol.x[1]) <= 1e-10 + 1e-12


def test_zero_distortion_is_identity():
    p = TABLE1.copy()
    p[[IDX["k1"], IDX["k2"], IDX["p1"], IDX["p2"]]] = 0.0
    u, v = image_grid(11, 9)
    for method in ("exact", "hybrid"):
        model = inv.fit_inverse(p, SONY).model
        uc, vc, ok, _ = inv.undistort_pixels(u, v, p, SONY, method, model)
        assert ok.all() and np.abs(uc - u).max() < 1e-9 and np.abs(vc - v).max() < 1e-9


def test_second_derivative_bound_holds():
    """M(r) bounds the second directional derivative of eqs 4–5 (checked by finite differences)."""
    p = strong(3.0)
    p[IDX["k3"]] = 2e-7
    coeffs = inv._distortion_coeffs(p)
    rng = np.random.default_rng(5)
    x = rng.uniform(-4, 4, (2000, 2))
    d = rng.normal(size=(2000, 2))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = 1e-3
    from heikkila_cli.model.camera import distort

    def F(z):
        return np.stack(distort(z[:, 0], z[:, 1], p), axis=1)

    second = (F(x + h * d) - 2 * F(x) + F(x - h * d)) / h**2
    r = np.linalg.norm(x, axis=1) + h
    bound = np.array([inv.second_derivative_bound(coeffs, ri) for ri in r])
    assert (np.linalg.norm(second, axis=1) <= bound * (1 + 1e-6) + 1e-9).all()

"""Steps 1–2 against ground truth: synthetic cameras with known parameters."""

import numpy as np
import pytest
from synthetic import SONY, TABLE1, cube_view, planar_views

from heikkila_cli.model.camera import IDX, PARAM_NAMES, project
from heikkila_cli.model.dlt import DegenerateError, decompose_dlt, dlt, initialise
from heikkila_cli.model.estimate import ViewData, calibrate, fixed_set, refine


def _assert_recovered(params, truth, rel=1e-8, abs_=1e-9):
    for i, name in enumerate(PARAM_NAMES):
        if abs(truth[i]) > 1e-3:
            assert abs(params[i] - truth[i]) <= rel * abs(truth[i]), name
        else:
            assert abs(params[i] - truth[i]) <= max(abs_, rel * abs(truth[i])), name


def test_dlt_recovers_pinhole_camera_exactly():
    truth = TABLE1.copy()
    truth[4:] = 0.0  # no distortion: the DLT model is exact
    view, (rvec, t) = cube_view(truth)
    A = dlt(view.object, view.image)
    assert np.isclose(np.linalg.norm(A[2, :3]), 1.0)
    params, R, t_est = decompose_dlt(A, SONY)
    assert np.allclose(params[:4], truth[:4], rtol=1e-9)
    from heikkila_cli.model.rotation import matrix_from_rvec

    assert np.allclose(R, matrix_from_rvec(rvec), atol=1e-9)
    assert np.allclose(t_est, t, rtol=1e-9)


@pytest.mark.parametrize("faces", [2, 3])
def test_single_view_3d_target_noise_free(faces):
    view, _ = cube_view(TABLE1, faces=faces)
    cal = calibrate([view], SONY, fixed=fixed_set(2))
    assert cal.result.converged
    _assert_recovered(cal.result.params, TABLE1)
    assert cal.result.rms_px < 1e-9


def test_planar_views_noise_free():
    views, poses = planar_views(TABLE1, n_views=6)
    cal = calibrate(views, SONY, fixed=fixed_set(2))
    assert cal.result.converged
    _assert_recovered(cal.result.params, TABLE1)
    for (r, t), (r0, t0) in zip(cal.result.poses, poses):
        assert np.allclose(r, r0, atol=1e-9) and np.allclose(t, t0, rtol=1e-9)


def test_fixed_parameters_stay_fixed():
    truth = TABLE1.copy()
    truth[IDX["s_u"]] = 1.0
    truth[IDX["p1"]] = truth[IDX["p2"]] = 0.0
    views, _ = planar_views(truth, n_views=5)
    cal = calibrate(views, SONY, fixed={"s_u", "p1", "p2", "k3"}, fixed_values={"s_u": 1.0})
    p = cal.result.params
    assert p[IDX["s_u"]] == 1.0 and p[IDX["p1"]] == 0.0 and p[IDX["p2"]] == 0.0
    assert np.isnan(cal.result.std[IDX["s_u"]])
    _assert_recovered(p, truth)


def test_three_radial_terms():
    truth = TABLE1.copy()
    truth[IDX["k3"]] = -2e-6
    views, _ = planar_views(truth, n_views=8)
    cal = calibrate(views, SONY, fixed=fixed_set(3))
    _assert_recovered(cal.result.params, truth, rel=1e-7)


def test_same_optimum_as_scipy_least_squares():
    """An independent optimiser (scipy's trust-region least squares, dense Jacobian by
    finite differences) reaches the same minimum of eq 10 on noisy data."""
    from scipy.optimize import least_squares

    views, _ = planar_views(TABLE1, n_views=5, noise=0.05, seed=4)
    cal = calibrate(views, SONY, fixed={"k3"})
    free = [i for i, n in enumerate(PARAM_NAMES) if n != "k3"]

    def unpack(x):
        p = TABLE1.copy() * 0
        p[free] = x[: len(free)]
        return p, x[len(free):].reshape(-1, 6)

    def fun(x):
        p, poses = unpack(x)
        return np.concatenate([(project(v.object, q[:3], q[3:], p, SONY) - v.image).ravel() for v, q in zip(views, poses)])

    x0 = np.concatenate([cal.initial_params[free], np.concatenate([np.concatenate(q) for q in cal.initial_poses])])
    sol = least_squares(fun, x0, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=20000)
    p_ls, poses_ls = unpack(sol.x)
    rms_ls = np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 2) ** 2, axis=1)))
    assert abs(rms_ls - cal.result.rms_px) < 1e-9
    for i in free:
        assert abs(p_ls[i] - cal.result.params[i]) < 1e-3 * cal.result.std[i], PARAM_NAMES[i]
    # absolute: the two solutions (each camera with its own poses) put every point at the same
    # pixel to 1e-5 px (measured 4e-7)
    for v, q, q_ls in zip(views, cal.result.poses, poses_ls):
        moved = project(v.object, q_ls[:3], q_ls[3:], p_ls, SONY) - project(v.object, q[0], q[1], cal.result.params, SONY)
        assert np.abs(moved).max() < 1e-5


def test_reported_sigma_is_honest():
    """Over 120 seeded trials with 0.05 px noise, about 95 % of the estimates lie within ±2σ."""
    names = ["f", "u0", "v0", "k1"]
    hits = {n: 0 for n in names}
    trials = 120
    for trial in range(trials):
        views, _ = planar_views(TABLE1, n_views=6, noise=0.05, seed=100 + trial)
        res = calibrate(views, SONY, fixed={"k3"}).result
        for n in names:
            i = IDX[n]
            hits[n] += abs(res.params[i] - TABLE1[i]) <= 2 * res.std[i]
    for n in names:
        frac = hits[n] / trials
        assert 0.9 <= frac <= 0.99, (n, frac)


def test_matches_opencv_calibrate_camera():
    """Same points, equivalent model (k1, k2, p1, p2, k3 = 0): same RMS within 1e-4 px, and the
    same parameters after conversion (fx = f·D_u·s_u, fy = f·D_v, k1·f², k2·f⁴, p1·f, p2·f)."""
    import cv2

    views, _ = planar_views(TABLE1, n_views=10, noise=0.05, seed=7)
    res = calibrate(views, SONY, fixed={"k3"}).result
    # float64 points: float32 would change the problem
    obj = [v.object.reshape(-1, 1, 3).astype(np.float64) for v in views]
    img = [v.image.reshape(-1, 1, 2).astype(np.float64) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    rms_cv, K, dist, _, _ = cv2.calibrateCamera(obj, img, SONY.image_size, None, None, flags=cv2.CALIB_FIX_K3, criteria=crit)
    assert abs(rms_cv - res.rms_px) < 1e-4
    s_u, f, u0, v0, k1, k2, _, p1, p2 = res.params
    ours = np.array([f * SONY.Du * s_u, f * SONY.Dv, u0, v0, k1 * f**2, k2 * f**4, p1 * f, p2 * f])
    theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist.ravel()[[0, 1, 2, 3]]])
    # the same camera in absolute terms: measured 6e-8 px (fx, fy, cx, cy) and 8e-12 (distortion)
    assert np.all(np.abs(ours - theirs)[:4] < 1e-6) and np.all(np.abs(ours - theirs)[4:] < 1e-7)
    # and agreement well inside one σ of each parameter
    sig = np.array([
        res.std[IDX["f"]] * SONY.Du, res.std[IDX["f"]] * SONY.Dv, res.std[IDX["u0"]], res.std[IDX["v0"]],
        res.std[IDX["k1"]] * f**2, res.std[IDX["k2"]] * f**4, res.std[IDX["p1"]] * f, res.std[IDX["p2"]] * f,
    ])
    assert np.all(np.abs(ours - theirs) < 0.01 * sig)


def test_degenerate_inputs_are_explained():
    views, _ = planar_views(TABLE1, n_views=1)
    with pytest.raises(DegenerateError, match="single view of a coplanar target"):
        initialise([v.object for v in views], [v.image for v in views], SONY)
    line = ViewData("line", np.arange(10), np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)], np.random.rand(10, 2))
    with pytest.raises(DegenerateError, match="collinear"):
        initialise([line.object], [line.image], SONY)
    view, _ = cube_view()
    with pytest.raises(DegenerateError, match="at least 6"):
        initialise([view.object[[0, 1, 2, 3, 60]]], [view.image[[0, 1, 2, 3, 60]]], SONY)


def test_refine_converges_from_perturbed_start_with_many_views():
    views, poses = planar_views(TABLE1, n_views=40, seed=3)
    p0 = TABLE1.copy()
    p0[IDX["f"]] *= 1.03
    p0[4:] = 0
    res = refine(views, SONY, p0, [(r + 0.01, t * 1.02) for r, t in poses], fixed={"k3"})
    assert res.converged
    _assert_recovered(res.params, TABLE1)

"""Property-based tests (hypothesis) of the camera model and the estimate."""

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from synthetic import SONY, TABLE1, planar_views

from heikkila_cli.model.camera import PARAM_NAMES, project, projection_jacobian
from heikkila_cli.model.estimate import ViewData, calibrate
from heikkila_cli.model.rotation import matrix_from_rvec, rvec_from_matrix

finite = dict(allow_nan=False, allow_infinity=False)
intrinsics = st.tuples(
    st.floats(0.95, 1.05, **finite),  # s_u
    st.floats(4.0, 25.0, **finite),  # f
    st.floats(300.0, 460.0, **finite),
    st.floats(240.0, 340.0, **finite),
    st.floats(-6e-3, 6e-3, **finite),
    st.floats(-1e-4, 1e-4, **finite),
    st.floats(-1e-6, 1e-6, **finite),
    st.floats(-2e-4, 2e-4, **finite),
    st.floats(-2e-4, 2e-4, **finite),
).map(np.array)
rotation = st.tuples(*[st.floats(-2.5, 2.5, **finite)] * 3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(params=intrinsics, rvec=rotation, seed=st.integers(0, 2**31))
def test_jacobian_agrees_with_central_differences(params, rvec, seed):
    rng = np.random.default_rng(seed)
    R = matrix_from_rvec(rvec)
    # points in front of the camera, within a ~±35° field of view
    xc = np.c_[rng.uniform(-0.6, 0.6, (12, 2)) * 500.0, np.full(12, 500.0)] + rng.normal(0, 5, (12, 3))
    t = np.array([0.0, 0.0, 0.0])
    X = (xc - t) @ R  # R·X + t = xc
    _, j_intr, j_pose = projection_jacobian(X, rvec, t, params, SONY)
    # steps: relative for s_u, f, u0, v0; for the distortion terms (which enter linearly, so
    # central differences are exact but for rounding) a step that moves points by ~0.1 px
    scale = {"k1": 1e-3, "k2": 1e-5, "k3": 1e-7, "p1": 1e-4, "p2": 1e-4}
    for i, name in enumerate(PARAM_NAMES):
        h = scale[name] if name in scale else 1e-6 * abs(params[i])
        d = np.zeros(9)
        d[i] = h
        num = (project(X, rvec, t, params + d, SONY) - project(X, rvec, t, params - d, SONY)) / (2 * h)
        assert np.allclose(num, j_intr[:, :, i], rtol=1e-5, atol=1e-6 * np.abs(num).max() + 1e-12)
    pose = np.r_[rvec, t]
    for i in range(6):
        d = np.zeros(6)
        d[i] = 1e-6 if i < 3 else 1e-4
        a, b = pose + d, pose - d
        num = (project(X, a[:3], a[3:], params, SONY) - project(X, b[:3], b[3:], params, SONY)) / (2 * d[i])
        assert np.allclose(num, j_pose[:, :, i], rtol=1e-5, atol=1e-6 * np.abs(num).max() + 1e-12)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rvec=rotation, shift=st.tuples(*[st.floats(-500, 500, **finite)] * 3), seed=st.integers(0, 1000))
def test_calibration_invariant_to_rigid_motion_of_target(rvec, shift, seed):
    """Moving the target's coordinate frame (the same rigid motion for every view) changes
    the poses only: the intrinsics are the same to rounding."""
    views, _ = planar_views(TABLE1, n_views=5, noise=0.05, seed=seed % 7)
    ref = calibrate(views, SONY, fixed={"k3"}).result
    Q = matrix_from_rvec(rvec)
    moved = [ViewData(v.name, v.ids, v.object @ Q.T + np.array(shift), v.image, v.normal) for v in views]
    res = calibrate(moved, SONY, fixed={"k3"}).result
    assert res.converged
    for i, n in enumerate(PARAM_NAMES):
        if n == "k3":
            continue
        assert abs(res.params[i] - ref.params[i]) <= 1e-4 * ref.std[i], n
    assert abs(res.rms_px - ref.rms_px) < 1e-10
    _same_camera_to_pixels(views, ref, res.params)


def _same_camera_to_pixels(views, ref, params, tol_px=1e-5):
    """Absolute companion of the σ-relative bounds: the two intrinsic sets put every point
    (seen from the reference poses) at the same pixel to ``tol_px`` (measured ≤ 2e-6 px)."""
    for v, (r, t) in zip(views, ref.poses):
        d = project(v.object, r, t, params, SONY) - project(v.object, r, t, ref.params, SONY)
        assert np.abs(d).max() < tol_px


@settings(max_examples=10, deadline=None)
@given(perm=st.permutations(list(range(6))))
def test_calibration_invariant_to_view_order(perm):
    views, _ = planar_views(TABLE1, n_views=6, noise=0.05, seed=3)
    ref = calibrate(views, SONY, fixed={"k3"}).result
    res = calibrate([views[i] for i in perm], SONY, fixed={"k3"}).result
    for i, n in enumerate(PARAM_NAMES):
        if n != "k3":
            assert abs(res.params[i] - ref.params[i]) <= 1e-4 * ref.std[i], n
    for k, i in enumerate(perm):
        assert np.allclose(res.poses[k][1], ref.poses[i][1], rtol=1e-7)
    _same_camera_to_pixels(views, ref, res.params)


@settings(max_examples=40, deadline=None)
@given(rvec=rotation)
def test_rotation_vector_round_trip(rvec):
    R = matrix_from_rvec(rvec)
    assert np.allclose(matrix_from_rvec(rvec_from_matrix(R)), R, atol=1e-12)


mild = st.tuples(
    st.floats(0.98, 1.02, **finite), st.floats(6.0, 16.0, **finite),
    st.floats(340.0, 420.0, **finite), st.floats(260.0, 320.0, **finite),
    st.floats(-4e-3, 4e-3, **finite), st.floats(-5e-5, 5e-5, **finite), st.just(0.0),
    st.floats(-5e-5, 5e-5, **finite), st.floats(-5e-5, 5e-5, **finite),
).map(np.array)
# at this box's corners (k1 and k2 of one sign) the inverse model alone errs by up to 0.021 px,
# beyond the paper's 0.01 px for "realistic" distortion: hence the bound below is the model's
# own reported fit error, which must be honest


@settings(max_examples=30, deadline=None)
@given(params=mild, seed=st.integers(0, 2**31))
# hypothesis found this once: a denormal k2 overflowed the fold radius's companion matrix
@example(params=np.array([1.0, 6.0, 340.0, 260.0, 0.0, 2.225073858507e-311, 0.0, 0.0, 0.0]), seed=0)
# and this one broke a fixed 0.01 px bound on the inverse model alone (0.0101 px at k1·f² = −0.14)
@example(params=np.array([1.0, 6.0, 340.0, 260.0, -0.00390625, -3.822509203883768e-05, 0.0, 0.0,
                          1.8536414370009456e-05]), seed=0)
# and these put a pole of eq 22 inside the image (inverse model 0.8–36 px wrong; now solved
# again without the weakest direction)
@example(params=np.array([1.0, 6.0, 340.0, 260.0, -0.0022662751228316558, -3.397026834515373e-05, 0.0, 0.0,
                          0.0]), seed=0)
@example(params=np.array([1.0, 6.0, 340.0, 291.0, -0.0022662751228316558, -3.397026834515373e-05, 0.0, 0.0,
                          0.0]), seed=0)
def test_projection_correction_round_trip(params, seed):
    """distort (the forward model) → undistort (exact and hybrid) returns the point to 1e-8 px;
    the inverse model alone to the accuracy its fit reports (the inverse-model artefact's
    ``residuals``), which must be honest: no random point does much worse."""
    from heikkila_cli.model.inverse import distort_pixels, evaluate, fit_inverse, undistort_pixels

    rng = np.random.default_rng(seed)
    u = rng.uniform(0, SONY.width - 1, 300)
    v = rng.uniform(0, SONY.height - 1, 300)
    ud, vd = distort_pixels(u, v, params, SONY)
    for method in ("exact", "hybrid"):
        model = fit_inverse(params, SONY).model if method == "hybrid" else None
        uc, vc, ok, _ = undistort_pixels(ud, vd, params, SONY, method=method, model=model)
        assert ok.all()
        assert np.max(np.hypot(uc - u, vc - v)) < 1e-8
    fit = fit_inverse(params, SONY)
    ui, vi, ok, _ = undistort_pixels(ud, vd, params, SONY, method="inverse", model=fit.model)
    ev = evaluate(fit.model, fit.grid)
    reported = max(ev["random_points"]["max_px"], ev["random_distorted_points"]["max_px"])
    err = np.max(np.hypot(ui - u, vi - v))
    assert err <= 1.2 * reported + 1e-6, (err, reported)
    assert err < 0.05  # absolute: mild distortion (|k1·f²| ≤ 0.15) stays within 0.05 px

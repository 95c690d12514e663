"""The camera model (eqs 1–6): analytic Jacobian against central differences, rotations."""

import numpy as np
import pytest

from heikkila_cli.model.camera import PARAM_NAMES, Sensor, distort, project, projection_jacobian
from heikkila_cli.model.rotation import (
    euler_from_matrix,
    matrix_from_euler,
    matrix_from_rvec,
    left_jacobians,
    skew,
    rvec_from_matrix,
)

SENSOR = Sensor((768, 576), (6.2031, 4.6515), 8.5)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_eq1_is_rz_ry_rx():
    rng = np.random.default_rng(3)
    for _ in range(20):
        o, p, k = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)
        M = matrix_from_euler(o, p, k)
        assert np.allclose(M, _rz(k) @ _ry(p) @ _rx(o), atol=1e-15)
        assert np.allclose(euler_from_matrix(M), (o, p, k), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 2.0, np.pi - 1e-7, np.pi])
def test_rotation_vector_round_trip(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w = axis * angle
    R = matrix_from_rvec(w)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(matrix_from_rvec(rvec_from_matrix(R)), R, atol=1e-12)
    # against OpenCV's Rodrigues, an independent implementation
    import cv2

    assert np.allclose(cv2.Rodrigues(w.reshape(3, 1))[0], R, atol=1e-12)


def test_rotation_vector_derivatives_numeric():
    rng = np.random.default_rng(5)
    for w in [np.zeros(3), rng.normal(size=3) * 0.1, rng.normal(size=3)]:
        Jl, R = left_jacobians(w[None])[0], matrix_from_rvec(w)
        analytic = [skew(Jl[:, i]) @ R for i in range(3)]  # ∂R/∂w_i = [J_l·e_i]× R
        for i in range(3):
            h = np.zeros(3)
            h[i] = 1e-6
            numeric = (matrix_from_rvec(w + h) - matrix_from_rvec(w - h)) / 2e-6
            assert np.allclose(analytic[i], numeric, atol=1e-9)


def _random_case(rng):
    params = np.array([
        rng.uniform(0.98, 1.02), rng.uniform(6, 12), rng.uniform(350, 420), rng.uniform(260, 320),
        rng.uniform(-5e-3, 5e-3), rng.uniform(-1e-4, 1e-4), rng.uniform(-2e-6, 2e-6),
        rng.uniform(-1e-4, 1e-4), rng.uniform(-1e-4, 1e-4),
    ])
    X = rng.uniform(-120, 120, (30, 3))
    w = rng.normal(size=3) * 0.5
    t = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(500, 800)])
    return params, X, w, t


@pytest.mark.parametrize("seed", range(5))
def test_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    params, X, w, t = _random_case(rng)
    uv, j_intr, j_pose = projection_jacobian(X, w, t, params, SENSOR)
    assert np.allclose(uv, project(X, w, t, params, SENSOR))
    for i, name in enumerate(PARAM_NAMES):
        h = 1e-5 * max(abs(params[i]), 1e-6)
        dp = np.zeros_like(params)
        dp[i] = h
        numeric = (project(X, w, t, params + dp, SENSOR) - project(X, w, t, params - dp, SENSOR)) / (2 * h)
        scale = np.max(np.abs(numeric))
        assert np.max(np.abs(numeric - j_intr[:, :, i])) <= 1e-6 * scale, name
    pose = np.concatenate([w, t])
    for i in range(6):
        h = 1e-6 if i < 3 else 1e-4
        dp = np.zeros(6)
        dp[i] = h
        a, b = pose + dp, pose - dp
        numeric = (project(X, a[:3], a[3:], params, SENSOR) - project(X, b[:3], b[3:], params, SENSOR)) / (2 * h)
        scale = np.max(np.abs(numeric))
        assert np.max(np.abs(numeric - j_pose[:, :, i])) <= 1e-6 * scale, f"pose {i}"


def test_distortion_matches_eq18_polynomial():
    """Eq 18 written out for two radial and two tangential terms (an independent expansion)."""
    rng = np.random.default_rng(9)
    k1, k2, p1, p2 = -3.186e-3, 4.755e-5, -3.275e-5, -1.565e-5
    params = np.array([1.0, 8.0, 0, 0, k1, k2, 0.0, p1, p2])
    u, v = rng.uniform(-3, 3, 50), rng.uniform(-2.5, 2.5, 50)
    ud, vd = distort(u, v, params)
    eq18_u = k2 * u**5 + 2 * k2 * u**3 * v**2 + k2 * u * v**4 + k1 * u**3 + k1 * u * v**2 + 3 * p2 * u**2 + 2 * p1 * u * v + p2 * v**2 + u
    eq18_v = k2 * u**4 * v + 2 * k2 * u**2 * v**3 + k2 * v**5 + k1 * u**2 * v + k1 * v**3 + p1 * u**2 + 2 * p2 * u * v + 3 * p1 * v**2 + v
    assert np.allclose(ud, eq18_u, atol=1e-13)
    assert np.allclose(vd, eq18_v, atol=1e-13)


def test_projection_against_opencv():
    """Our model equals cv2.projectPoints with fx = f·D_u·s_u, fy = f·D_v, k1·f², k2·f⁴, p1·f, p2·f."""
    import cv2

    rng = np.random.default_rng(11)
    params, X, w, t = _random_case(rng)
    s_u, f, u0, v0, k1, k2, k3, p1, p2 = params
    K = np.array([[f * SENSOR.Du * s_u, 0, u0], [0, f * SENSOR.Dv, v0], [0, 0, 1]])
    dist = np.array([k1 * f**2, k2 * f**4, p1 * f, p2 * f, k3 * f**6])
    cv_uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), w, t, K, dist)
    assert np.allclose(cv_uv.reshape(-1, 2), project(X, w, t, params, SENSOR), atol=1e-8)


def test_planar_symmetries_of_grids():
    from heikkila_cli.targets import CircleGrid, planar_symmetries

    rect = CircleGrid("symmetric-circle-grid", 8, 11, 20.0, 5.0).object_points()
    square = CircleGrid("symmetric-circle-grid", 5, 5, 20.0, 5.0).object_points()
    assert len(planar_symmetries(rect)) == 4 and len(planar_symmetries(rect, mirrors=False)) == 2
    assert len(planar_symmetries(square)) == 8 and len(planar_symmetries(square, mirrors=False)) == 4
    half_turn = planar_symmetries(rect, mirrors=False)[1]
    assert np.allclose(rect[half_turn][:, :2] - rect[:, :2].mean(0), -(rect[:, :2] - rect[:, :2].mean(0)))

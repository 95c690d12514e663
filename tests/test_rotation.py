"""model/rotation.py against independent truths: scipy's Rotation (eq 1's ZYX order and
Rodrigues' formula) and central differences of the rotation for the left Jacobian."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from heikkila_cli.model import rotation as rot

RNG = np.random.default_rng(20261215)
ANGLES = RNG.uniform(-np.pi, np.pi, (50, 3)) * np.array([1.0, 0.49, 1.0])  # φ inside ±π/2


@pytest.mark.parametrize("omega,phi,kappa", [tuple(a) for a in ANGLES[:20]])
def test_eq1_is_rz_ry_rx(omega, phi, kappa):
    """Eq 1: M = R_z(κ)·R_y(φ)·R_x(ω) — scipy's intrinsic 'ZYX' with angles (κ, φ, ω)."""
    truth = Rotation.from_euler("ZYX", [kappa, phi, omega]).as_matrix()
    assert np.max(np.abs(rot.matrix_from_euler(omega, phi, kappa) - truth)) < 1e-14


def test_eq1_elementary_rotations_are_right_handed():
    """A small ω turns the camera's y axis towards +z (right-handed R_x), and so on."""
    e = 1e-3
    Rx = rot.matrix_from_euler(e, 0.0, 0.0)
    assert Rx[2, 1] == pytest.approx(np.sin(e)) and Rx[1, 2] == pytest.approx(-np.sin(e))
    Ry = rot.matrix_from_euler(0.0, e, 0.0)
    assert Ry[0, 2] == pytest.approx(np.sin(e)) and Ry[2, 0] == pytest.approx(-np.sin(e))
    Rz = rot.matrix_from_euler(0.0, 0.0, e)
    assert Rz[1, 0] == pytest.approx(np.sin(e)) and Rz[0, 1] == pytest.approx(-np.sin(e))


def test_euler_round_trip():
    for omega, phi, kappa in ANGLES:
        got = rot.euler_from_matrix(rot.matrix_from_euler(omega, phi, kappa))
        assert np.allclose(got, (omega, phi, kappa), atol=1e-12)


@pytest.mark.parametrize("phi", [np.pi / 2, -np.pi / 2])
def test_euler_at_gimbal_lock_reproduces_the_matrix(phi):
    M = rot.matrix_from_euler(0.3, phi, -0.7)
    omega, phi2, kappa = rot.euler_from_matrix(M)
    assert kappa == 0.0
    assert np.max(np.abs(rot.matrix_from_euler(omega, phi2, kappa) - M)) < 1e-12


def _rvecs():
    axes = RNG.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    # generic angles, tiny ones (Taylor branch) and ones close to π (the axis branch)
    thetas = np.concatenate([RNG.uniform(0.0, np.pi, 30), [1e-10, 3e-9, 5e-7, 2e-6],
                             np.pi - np.array([1e-3, 1e-5, 1e-7, 0.0, 5e-5, 2e-4])])
    return axes * thetas[:, None]


@pytest.mark.parametrize("w", list(_rvecs()))
def test_rodrigues_against_scipy(w):
    truth = Rotation.from_rotvec(w).as_matrix()
    assert np.max(np.abs(rot.matrix_from_rvec(w) - truth)) < 1e-14
    assert np.max(np.abs(rot.matrices_from_rvecs(w[None])[0] - truth)) < 1e-14


@pytest.mark.parametrize("w", list(_rvecs()))
def test_rvec_from_matrix_round_trip(w):
    M = Rotation.from_rotvec(w).as_matrix()
    got = rot.rvec_from_matrix(M)
    theta = np.linalg.norm(w)
    assert np.linalg.norm(got) <= np.pi + 1e-12
    # at θ = π the vectors w and −w are the same rotation: compare the rotations, and the
    # vectors themselves away from π
    assert np.max(np.abs(Rotation.from_rotvec(got).as_matrix() - M)) < 1e-14
    if np.pi - theta > 1e-3:
        assert np.max(np.abs(got - w)) < 1e-12 + 1e-10 * theta


def test_skew_is_the_cross_product():
    a, b = RNG.normal(size=(2, 3))
    assert np.allclose(rot.skew(a) @ b, np.cross(a, b), atol=1e-15)


@pytest.mark.parametrize("scale", [1.0, 2.5, 1e-6, 1e-9, 3.0])
def test_left_jacobian_against_central_differences(scale):
    """∂R/∂w_i · Rᵀ = [J_l·e_i]×: checked by central differences of scipy's exp map."""
    ws = RNG.normal(size=(8, 3))
    ws = ws / np.linalg.norm(ws, axis=1, keepdims=True) * scale
    J = rot.left_jacobians(ws)
    h = 1e-6
    for w, Jl in zip(ws, J):
        R = Rotation.from_rotvec(w).as_matrix()
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            dR = (Rotation.from_rotvec(w + e).as_matrix() - Rotation.from_rotvec(w - e).as_matrix()) / (2 * h)
            S = dR @ R.T
            col = np.array([S[2, 1], S[0, 2], S[1, 0]])
            assert np.max(np.abs(col - Jl[:, i])) < 1e-8

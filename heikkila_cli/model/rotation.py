"""Rotations: the paper's ω, φ, κ (eq 1) and rotation vectors.

The paper's rotation matrix M (eq 1) is M = R_z(κ)·R_y(φ)·R_x(ω) with the usual
right-handed elementary rotations, and x_cam = M·X + t.  Angles here are in radians;
the artefacts report degrees.  The estimation uses rotation vectors (axis × angle, as
OpenCV's Rodrigues), which have no gimbal lock at φ = ±90°.
"""

from __future__ import annotations

import numpy as np


def matrix_from_euler(omega: float, phi: float, kappa: float) -> np.ndarray:
    """Rotation matrix M of eq 1 from ω, φ, κ (radians). Returns a (3, 3) array."""
    so, co = np.sin(omega), np.cos(omega)
    sp, cp = np.sin(phi), np.cos(phi)
    sk, ck = np.sin(kappa), np.cos(kappa)
    return np.array(
        [
            [cp * ck, so * sp * ck - co * sk, co * sp * ck + so * sk],
            [cp * sk, so * sp * sk + co * ck, co * sp * sk - so * ck],
            [-sp, so * cp, co * cp],
        ]
    )


def euler_from_matrix(m: np.ndarray) -> tuple[float, float, float]:
    """ω, φ, κ (radians) of eq 1 from a rotation matrix; φ in [-π/2, π/2]."""
    m = np.asarray(m, dtype=float)
    phi = float(np.arcsin(np.clip(-m[2, 0], -1.0, 1.0)))
    if abs(m[2, 0]) < 1.0 - 1e-12:
        omega = float(np.arctan2(m[2, 1], m[2, 2]))
        kappa = float(np.arctan2(m[1, 0], m[0, 0]))
    else:  # gimbal lock: only ω ∓ κ is defined; put it all into ω
        kappa = 0.0
        omega = float(np.arctan2(-m[1, 2], m[1, 1]))
    return omega, phi, kappa


def eulers_from_matrices(m: np.ndarray) -> np.ndarray:
    """:func:`euler_from_matrix` of each of the matrices (V, 3, 3) → (V, 3): ω, φ, κ."""
    m = np.asarray(m, dtype=float).reshape(-1, 3, 3)
    phi = np.arcsin(np.clip(-m[:, 2, 0], -1.0, 1.0))
    regular = np.abs(m[:, 2, 0]) < 1.0 - 1e-12
    omega = np.where(regular, np.arctan2(m[:, 2, 1], m[:, 2, 2]), np.arctan2(-m[:, 1, 2], m[:, 1, 1]))
    kappa = np.where(regular, np.arctan2(m[:, 1, 0], m[:, 0, 0]), 0.0)
    return np.stack([omega, phi, kappa], axis=1)


def skew(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix [w]× of a 3-vector."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def matrix_from_rvec(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix from a rotation vector (Rodrigues' formula). Returns (3, 3)."""
    w = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(w))
    k = skew(w)
    if theta < 1e-8:
        # second-order Taylor expansion; exact to rounding for such small angles
        return np.eye(3) + k + 0.5 * (k @ k)
    return np.eye(3) + (np.sin(theta) / theta) * k + ((1.0 - np.cos(theta)) / theta**2) * (k @ k)


def rvec_from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix, with angle in [0, π].

    θ = atan2(|s|, (tr M − 1)/2) with s the axial vector of M's antisymmetric part
    (s = sin θ·a), which stays accurate to rounding near 0 and near π, where arccos of the
    trace loses half the digits. Up to π/2 the vector is s·θ/sin θ; beyond, the axis comes
    from the symmetric part, (M + Mᵀ)/2 − cos θ·I = (1 − cos θ)·a·aᵀ, with the sign of s.
    """
    m = np.asarray(m, dtype=float)
    cos_t = (np.trace(m) - 1.0) / 2.0
    axis_s = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0
    sin_t = float(np.linalg.norm(axis_s))
    theta = float(np.arctan2(sin_t, cos_t))
    if theta < 1e-6:
        return axis_s  # sin θ ≈ θ
    if theta <= np.pi / 2:
        return axis_s * (theta / sin_t)
    b = (m + m.T) / 2.0 - np.clip(cos_t, -1.0, 1.0) * np.eye(3)
    i = int(np.argmax(np.diag(b)))
    a = b[:, i] / np.sqrt(max(b[i, i], 1e-300))
    a /= np.linalg.norm(a)
    if np.dot(a, axis_s) < 0:
        a = -a
    return a * theta


def _skew_batch(w: np.ndarray) -> np.ndarray:
    """[w]× for each row of w (V, 3) → (V, 3, 3)."""
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def matrices_from_rvecs(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (V, 3, 3) of rotation vectors (V, 3); vectorised Rodrigues."""
    w = np.asarray(rvecs, dtype=float).reshape(-1, 3)
    theta2 = np.sum(w * w, axis=1)
    theta = np.sqrt(theta2)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / np.where(small, 1.0, theta2))
    k = _skew_batch(w)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def left_jacobians(rvecs: np.ndarray) -> np.ndarray:
    """Left Jacobians J_l(w) of SO(3) for rotation vectors (V, 3) → (V, 3, 3).

    ∂R/∂w_i = [J_l·e_i]× R, so ∂(R·X)/∂w_i = (J_l·e_i) × (R·X): a cross product per point
    instead of a 3×3×3 tensor. J_l = I + (1 − cos θ)/θ²·[w]× + (θ − sin θ)/θ³·[w]×².
    """
    w = np.asarray(rvecs, dtype=float).reshape(-1, 3)
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-5
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / t**3)
    k = _skew_batch(w)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)

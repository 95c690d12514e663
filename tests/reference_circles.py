"""Reference implementations for the tests: independent of the code they check.

* :func:`conic_centres`: the ellipse centre and the projected circle centre from the image
  conic Q' = H⁻ᵀ·diag(1, 1, −ρ²)·H⁻¹ with H = diag(f, f, 1)·[R·e1, R·e2, R·C + t], a
  derivation independent of eqs 11–16 (checks eqs 15–16 and docs/ERRATA.md);
* :func:`eq14_conic`: eq 14 expanded into the six coefficients of a general conic;
* :func:`polygon_centroid_bias`: the centroid of the polygon through many projected rim
  points (shoelace formula), against the Green's-theorem centroid of step 3.
"""

from __future__ import annotations

import numpy as np

from heikkila_cli.model.camera import Sensor
from heikkila_cli.model.circles import _broadcast_pose, _inputs, _project_centres, _rim_pixels, plane_basis


def eq14_conic(k, l, m, n, p, q, r, s, t):  # noqa: E741
    """Eq 14 as the six coefficients (A, B, C, D, E, F) of
    A·ũ² + 2B·ũṽ + C·ṽ² + 2D·ũ + 2E·ṽ + F = 0, each (N,)."""
    return (
        n * n + k * k - r * r,
        k * l + n * p - r * s,
        l * l + p * p - s * s,
        k * m + n * q - r * t,
        l * m + p * q - s * t,  # ERRATA: the printed term lacks its y
        m * m + q * q - t * t,
    )





def homographies(centres, normals, R, t, f) -> np.ndarray:
    """H = diag(f, f, 1)·[R·e1, R·e2, R·C + t] for each dot, (N, 3, 3): the map from
    (a, b, 1) in the dot's plane (C + a·e1 + b·e2) to homogeneous (ũ, ṽ, 1)."""
    C = np.asarray(centres, dtype=float).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=float)
    nrm = np.broadcast_to(nrm, C.shape) if nrm.ndim == 1 else nrm.reshape(C.shape)
    R, t = _broadcast_pose(R, t, len(C))
    e1, e2 = plane_basis(nrm)
    cols = np.stack(
        [np.einsum("nij,nj->ni", R, e1), np.einsum("nij,nj->ni", R, e2), np.einsum("nij,nj->ni", R, C) + t],
        axis=2,
    )
    return np.array([f, f, 1.0])[None, :, None] * cols


def conic_centres(centres, normals, radius, R, t, f):
    """Ellipse centre and projected circle centre, each (N, 2) mm, from the image conic
    Q' = H⁻ᵀ·diag(1, 1, −ρ²)·H⁻¹ (an implementation independent of eqs 11–16)."""
    C = np.asarray(centres, dtype=float).reshape(-1, 3)
    rho = np.broadcast_to(np.asarray(radius, dtype=float), (len(C),))
    H = homographies(C, normals, R, t, f)
    Hi = np.linalg.inv(H)
    D = np.zeros((len(C), 3, 3))
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = -(rho**2)
    Q = np.einsum("nji,njk,nkl->nil", Hi, D, Hi)
    # centre of the conic xᵀQx = 0: Q[:2, :2]·c = −Q[:2, 2]
    centre = np.linalg.solve(Q[:, :2, :2], -Q[:, :2, 2][..., None])[..., 0]
    h0 = H[:, :, 2]
    return centre, h0[:, :2] / h0[:, 2:3]



def polygon_centroid_bias(centres, normals, radius, R, t, params, sensor: Sensor, n_vertices: int = 20000):
    """Reference: the centroid of the polygon through ``n_vertices`` projected rim points
    (shoelace formula, error O(1/N²)), minus the projected centre. For tests and checks."""
    params = np.asarray(params, dtype=float)
    C, nrm, rho, R, t = _inputs(centres, normals, radius, R, t)
    e1, e2 = plane_basis(nrm)
    origin = _project_centres(C, R, t, params, sensor)
    theta = 2.0 * np.pi * np.arange(n_vertices) / n_vertices
    uv, _ = _rim_pixels(C, e1, e2, rho, R, t, params, sensor, theta)
    p = uv - origin[:, None, :]
    q = np.roll(p, -1, axis=1)
    cross = p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1]
    a6 = 3.0 * np.sum(cross, axis=1)
    cx = np.sum((p[..., 0] + q[..., 0]) * cross, axis=1) / a6
    cy = np.sum((p[..., 1] + q[..., 1]) * cross, axis=1) / a6
    return np.stack([cx, cy], axis=-1)

"""Board warp: a target that is not flat, as a parabolic bow along its two axes.

A planar target (points Z = 0 in its own frame) is modelled as the surface

    Z(x, y) = b_x·(1 − x_n²) + b_y·(1 − y_n²),   x_n = (2x − x_min − x_max)/(x_max − x_min) ∈ [−1, 1]

(y_n likewise): b_x, b_y (mm) are the heights of the board's centre line above its edges
along x and along y (positive along the target's +Z, OpenCV's z axis, which points into the
board, away from a camera looking at its printed side). mrcal models a target's deformation
the same way. The extent is the board's (the span of its points), fixed with the target so
that every subset of views uses the same normalisation.

Pure numpy: no I/O.
"""

from __future__ import annotations

import numpy as np

WARP_NAMES = ("warp_x", "warp_y")
PLANAR_TOL = 1e-9  # mm: |Z| of a planar target's points in its own frame


def extent_of(points: np.ndarray) -> np.ndarray:
    """(x_min, x_max, y_min, y_max) of target points (N, 3) mm."""
    P = np.asarray(points, float)
    return np.array([P[:, 0].min(), P[:, 0].max(), P[:, 1].min(), P[:, 1].max()])


def check_planar(points: np.ndarray) -> None:
    if np.max(np.abs(np.asarray(points, float)[:, 2])) > PLANAR_TOL:
        raise ValueError("board warp applies to planar targets (points with Z = 0 in the target frame)")


def normalised(xy: np.ndarray, extent) -> tuple[np.ndarray, np.ndarray, float, float]:
    x0, x1, y0, y1 = (float(e) for e in extent)
    sx = 2.0 / (x1 - x0) if x1 > x0 else 0.0
    sy = 2.0 / (y1 - y0) if y1 > y0 else 0.0
    xy = np.asarray(xy, float)
    return (xy[..., 0] - 0.5 * (x0 + x1)) * sx, (xy[..., 1] - 0.5 * (y0 + y1)) * sy, sx, sy


def basis(points: np.ndarray, extent) -> np.ndarray:
    """(N, 2): ∂Z/∂(b_x, b_y) = (1 − x_n², 1 − y_n²)."""
    xn, yn, _, _ = normalised(points, extent)
    return np.stack([1.0 - xn * xn, 1.0 - yn * yn], axis=-1)


def height(points: np.ndarray, b, extent) -> np.ndarray:
    """Z (N,) of the bowed surface over the points' (x, y)."""
    return basis(points, extent) @ np.asarray(b, float)


def warped_points(points: np.ndarray, b, extent) -> np.ndarray:
    """The points (N, 3) moved onto the bowed surface (Z added)."""
    P = np.asarray(points, float).copy()
    P[:, 2] = P[:, 2] + height(P, b, extent)
    return P


def warped_normals(points: np.ndarray, normals: np.ndarray, b, extent) -> np.ndarray:
    """Unit normals (N, 3) of the bowed surface at the points, on the side of ``normals``."""
    xn, yn, sx, sy = normalised(points, extent)
    bx, by = (float(v) for v in b)
    zx = -2.0 * bx * xn * sx  # ∂Z/∂x
    zy = -2.0 * by * yn * sy
    n = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    side = np.sign(np.asarray(normals, float)[:, 2])
    side[side == 0] = 1.0
    return n * side[:, None]

"""Synthetic cameras and views with known parameters, for the tests (no images)."""

from __future__ import annotations

import numpy as np

from heikkila_cli.model.camera import Sensor, project
from heikkila_cli.model.estimate import ViewData
from heikkila_cli.model.rotation import matrix_from_euler, rvec_from_matrix
from heikkila_cli.targets import CircleGrid

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
# The paper's Table 1, in PARAM_NAMES order (s_u, f, u0, v0, k1, k2, k3, p1, p2)
TABLE1 = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])


def look_at(eye, centre, up=(0.0, 0.0, 1.0)):
    """Pose (rvec, t) of a camera at ``eye`` looking at ``centre`` (x_cam = R·X + t)."""
    eye, centre = np.asarray(eye, float), np.asarray(centre, float)
    z = centre - eye
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return rvec_from_matrix(R), -R @ eye


def cube_points(faces: int = 3, n: int = 8, pitch: float = 15.0):
    """Dots on ``faces`` (2 or 3) perpendicular faces of a cube: (N, 3) points and normals."""
    pts, normals = [], []
    a = np.arange(1, n + 1) * pitch
    for x in a:
        for y in a:
            pts.append([x, 0.0, y])
            normals.append([0.0, 1.0, 0.0])
            pts.append([0.0, x, y])
            normals.append([1.0, 0.0, 0.0])
            if faces == 3:
                pts.append([x, y, 0.0])
                normals.append([0.0, 0.0, 1.0])
    return np.array(pts), np.array(normals)


def cube_view(params=TABLE1, sensor=SONY, faces=3, noise=0.0, seed=0, distance=330.0):
    X, N = cube_points(faces)
    centre = X.mean(axis=0)
    direction = np.array([1.0, 0.9, 1.1 if faces == 3 else 0.25])
    eye = centre + direction / np.linalg.norm(direction) * distance
    rvec, t = look_at(eye, centre)
    uv = project(X, rvec, t, params, sensor)
    rng = np.random.default_rng(seed)
    uv = uv + rng.normal(0.0, noise, uv.shape) if noise else uv
    return ViewData("cube", np.arange(len(X)), X, uv, N), (rvec, t)


def planar_poses(n_views=6, seed=0, distance=(420.0, 560.0), tilt=(15.0, 45.0)):
    """Poses viewing an 11 × 8 grid (centred near the origin) from varied tilts."""
    rng = np.random.default_rng(seed)
    poses = []
    for k in range(n_views):
        tilt_deg = rng.uniform(*tilt)
        azimuth = 2 * np.pi * k / n_views + rng.uniform(-0.3, 0.3)
        omega = np.radians(tilt_deg) * np.cos(azimuth)
        phi = np.radians(tilt_deg) * np.sin(azimuth)
        kappa = rng.uniform(-0.4, 0.4)
        R = matrix_from_euler(omega, phi, kappa)
        t = np.array([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(*distance)])
        poses.append((rvec_from_matrix(R), t))
    return poses


def planar_views(params=TABLE1, sensor=SONY, n_views=6, noise=0.0, seed=0, grid=None, **kw):
    grid = grid or CircleGrid("symmetric-circle-grid", 8, 11, 20.0, 5.0)
    X = grid.object_points() - np.array([100.0, 70.0, 0.0])
    poses = planar_poses(n_views, seed, **kw)
    rng = np.random.default_rng(seed + 1000)
    views = []
    for k, (rvec, t) in enumerate(poses):
        uv = project(X, rvec, t, params, sensor)
        if noise:
            uv = uv + rng.normal(0.0, noise, uv.shape)
        views.append(ViewData(f"view{k:03d}", grid.ids(), X.copy(), uv, grid.normals()))
    return views, poses


def write_table(path, view: ViewData, normals=True):
    with open(path, "w") as fh:
        fh.write("# X Y Z u v nx ny nz\n")
        for i in range(view.n):
            row = list(view.object[i]) + list(view.image[i])
            if normals and view.normal is not None:
                row += list(view.normal[i])
            fh.write(" ".join(repr(float(x)) for x in row) + "\n")


def parallel_views(params=TABLE1, sensor=SONY, n_views=5, noise=0.05, seed=0, distance=500.0):
    """Views of the 11 × 8 grid all parallel to the image plane at one distance (rolled only):
    a degenerate set in which f cannot be separated from the distance."""
    grid = CircleGrid("symmetric-circle-grid", 8, 11, 20.0, 5.0)
    X = grid.object_points() - np.array([100.0, 70.0, 0.0])
    rng = np.random.default_rng(seed)
    views = []
    for k in range(n_views):
        rvec = rvec_from_matrix(matrix_from_euler(0.0, 0.0, rng.uniform(-1, 1)))
        t = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), distance])
        uv = project(X, rvec, t, params, sensor) + rng.normal(0, noise, (len(X), 2))
        views.append(ViewData(f"v{k}", grid.ids(), X, uv, grid.normals()))
    return views

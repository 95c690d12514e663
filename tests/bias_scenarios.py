"""Ground-truth scenarios for step 3 (used by tests/test_correct_bias.py and benchmarks/bias.py).

Each scenario renders its dots with ``heikkila_cli.synth`` (supersampled coverage of the
distorted image of every dot) and takes synth's coverage centroids, plus Gaussian noise, as
the observations: what an ideal centroid detector would measure. (Image-based detection is
the ``detect`` command's business; these scenarios isolate step 3.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heikkila_cli import synth
from heikkila_cli.model.camera import Sensor
from heikkila_cli.model.estimate import ViewData
from heikkila_cli.targets import CircleGrid

# 1280 × 960, 5 µm pixels, f = 8 mm (1600 px), k1·f² = −0.144 (≈ −5 % at the corners)
SENSOR = Sensor((1280, 960), (6.4, 4.8), 8.0, "synthetic-1280")
TRUTH = np.array([1.0005, 8.0, 645.0, 478.0, -2.25e-3, 0.0, 0.0, 4e-5, -3e-5])


@dataclass
class Scenario:
    name: str
    sensor: Sensor
    truth: np.ndarray
    radius: float
    target: dict
    views: list[ViewData]  # observations: coverage centroids + noise
    true_poses: list[tuple[np.ndarray, np.ndarray]]
    diameters_px: np.ndarray  # equivalent diameter of every dot image
    noise_px: float


def _observe(name, dots, rvec, t, params, sensor, rng, noise):
    _, truth = synth.render_coverage(dots, rvec, t, params, sensor, supersample=8)
    if not np.all(truth.in_frame):
        raise RuntimeError(f"{name}: a dot leaves the image")
    uv = truth.centroid_px + rng.normal(0.0, noise, truth.centroid_px.shape)
    view = ViewData(name, dots.ids.copy(), dots.centres.copy(), uv, dots.normals.copy())
    return view, 2.0 * np.sqrt(truth.area_px / np.pi)


def planar(n_views: int = 12, noise: float = 0.005, seed: int = 0, radius: float = 6.0) -> Scenario:
    """An asymmetric 4 × 11 grid (20 mm, dots of ``radius`` mm) at tilts of 30–60°."""
    grid = CircleGrid("asymmetric-circle-grid", 11, 4, 20.0, radius)
    dots = synth.dots_from_target(grid)
    poses = synth.generate_poses(SENSOR, TRUTH, dots, n_views, seed=seed, tilt_range_deg=(30.0, 60.0), fill=0.8)
    rng = np.random.default_rng(seed + 1000)
    views, diam = [], []
    for k, (rvec, t) in enumerate(poses):
        v, d = _observe(f"view{k:02d}", dots, rvec, t, TRUTH, SENSOR, rng, noise)
        views.append(v)
        diam.append(d)
    return Scenario("planar grid, tilts 30–60°", SENSOR, TRUTH, radius, grid.as_dict(), views, poses,
                    np.concatenate(diam), noise)


def corner_dots(n: int = 8, spacing: float = 20.0, radius: float = 5.5, faces: int = 3) -> synth.Dots:
    """Dots on two or three mutually perpendicular faces meeting at the origin (a 3-D
    target like a cube corner): face z = 0 (normal +z), y = 0 (+y), x = 0 (+x); dots on
    an n × n grid starting one spacing away from the shared edges."""
    g = spacing * (np.arange(n) + 1.0)
    a, b = (x.ravel() for x in np.meshgrid(g, g))
    zero = np.zeros_like(a)
    parts = [
        (np.column_stack([a, b, zero]), [0.0, 0.0, 1.0]),
        (np.column_stack([a, zero, b]), [0.0, 1.0, 0.0]),
        (np.column_stack([zero, a, b]), [1.0, 0.0, 0.0]),
    ][:faces]
    C = np.concatenate([p for p, _ in parts])
    N = np.concatenate([np.tile(nv, (len(p), 1)) for p, nv in parts])
    return synth.Dots(C, N, radius, np.arange(len(C)))


def corner(noise: float = 0.005, seed: int = 0, faces: int = 3, radius: float = 5.5) -> Scenario:
    """A single view of a 3-D corner target (``faces`` = 2 or 3 perpendicular faces)."""
    dots = corner_dots(radius=radius, faces=faces)
    (rvec, t), = synth.generate_poses(SENSOR, TRUTH, dots, 1, seed=seed, tilt_range_deg=(0.0, 10.0), fill=0.85,
                                      roll_range_deg=(-10.0, 10.0))
    rng = np.random.default_rng(seed + 2000)
    view, diam = _observe("corner", dots, rvec, t, TRUTH, SENSOR, rng, noise)
    target = {"type": "3d-corner", "faces": faces, "dot_radius_mm": radius}
    return Scenario(f"3-D target, {faces} faces, one view", SENSOR, TRUTH, radius, target, [view], [(rvec, t)],
                    diam, noise)

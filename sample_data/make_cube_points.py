"""Regenerate sample_data/cube/: one view of a three-face 3-D target, as a point table.

The camera is the paper's Table 1 camera ("sony"), the target three perpendicular faces of a
cube with 8 × 8 dots each (15 mm pitch, 3 mm radius). Each observation is what a centroid
detector measures — the area centroid of the dot's distorted image (synth's Green's-theorem
truth), not the projection of the dot's centre — plus 0.02 px noise (seeded), so step 3 has
its real work to do. The truth is written beside the table.
Run from the repository root: python sample_data/make_cube_points.py
"""

import os

import numpy as np

from heikkila_cli.artefacts import dumps
from heikkila_cli.model.camera import Sensor
from heikkila_cli.model.rotation import rvec_from_matrix
from heikkila_cli.synth import Dots, green_centroids

RADIUS = 3.0
HERE = os.path.dirname(os.path.abspath(__file__))
TRUTH = {"s_u": 1.0039, "f_mm": 8.3431, "u0": 367.6093, "v0": 305.8503, "k1": -3.186e-3,
         "k2": 4.755e-5, "k3": 0.0, "p1": -3.275e-5, "p2": -1.565e-5}


def main():
    sensor = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
    params = np.array([TRUTH[k] for k in ("s_u", "f_mm", "u0", "v0", "k1", "k2", "k3", "p1", "p2")])
    pts, normals = [], []
    a = np.arange(1, 9) * 15.0
    for x in a:
        for y in a:
            pts += [[x, y, 0.0], [x, 0.0, y], [0.0, x, y]]
            normals += [[0, 0, 1.0], [0, 1.0, 0], [1.0, 0, 0]]
    X, N = np.array(pts), np.array(normals)
    centre = np.array([60.0, 60.0, 60.0])
    eye = centre + np.array([1.0, 0.8, 1.1]) / np.linalg.norm([1.0, 0.8, 1.1]) * 300.0
    z = centre - eye
    z /= np.linalg.norm(z)
    x_axis = np.cross([0.0, 0.0, 1.0], z)
    x_axis /= np.linalg.norm(x_axis)
    R = np.stack([x_axis, np.cross(z, x_axis), z])
    t = -R @ eye
    rvec = rvec_from_matrix(R)
    _, uv = green_centroids(Dots(X, N, RADIUS, None), rvec, t, params, sensor)
    rng = np.random.default_rng(1997)
    noisy = uv + rng.normal(0.0, 0.02, uv.shape)
    os.makedirs(os.path.join(HERE, "cube"), exist_ok=True)
    with open(os.path.join(HERE, "cube", "cube_view.txt"), "w") as fh:
        fh.write("# three-face cube seen by the 'sony' camera of the paper's Table 1: area centroids of the\n")
        fh.write("# dots' images (radius 3 mm) + 0.02 px noise. Regenerate: python sample_data/make_cube_points.py\n")
        fh.write("X Y Z u v nx ny nz\n")
        for p, q, n in zip(X, noisy, N):
            fh.write(f"{p[0]:.3f} {p[1]:.3f} {p[2]:.3f} {q[0]:.6f} {q[1]:.6f} {n[0]:.0f} {n[1]:.0f} {n[2]:.0f}\n")
    truth = {"intrinsics": TRUTH, "rvec": rvec, "t": t, "noise_px": 0.02, "dot_radius_mm": RADIUS,
             "observations": "area centroids of the dots' distorted images, plus noise"}
    with open(os.path.join(HERE, "cube", "truth.json"), "w") as fh:
        fh.write(dumps(truth))


if __name__ == "__main__":
    main()

"""Step 3 (§2.3): the ellipse model (eqs 11–17) and the exact centroid model.

Ground truth here is independent of the code under test: the image conic of ERRATA.md for
eqs 15–16, the polygon centroid of a densely sampled projected rim for the boundary
integral, the geometry of special cases (fronto-parallel dots, vanishing radius), and the
fact that the area centroid of an ellipse is its centre (so without distortion the two
models must coincide).
"""

from __future__ import annotations

import numpy as np
import pytest

import reference_circles

from heikkila_cli.model import circles
from heikkila_cli.model.camera import Sensor, project
from heikkila_cli.model.rotation import matrix_from_euler, matrix_from_rvec

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
# a camera with ordinary distortion: k1·r² ≈ −4 % at the image corner
PARAMS = np.array([1.0012, 8.5, 380.0, 290.0, -3.0e-3, 1.5e-5, 0.0, 2.0e-4, -1.5e-4])
NO_DIST = np.concatenate([PARAMS[:4], np.zeros(5)])


def random_dots(rng, n, planar=False, max_angle_deg=80.0):
    """Random dots seen from random poses: centres (N, 3), unit normals (N, 3), radii (N,),
    per-dot rotations (N, 3, 3) and translations (N, 3). Each dot lies 300–1500 mm in front
    of the camera, within the field of view, with its normal at most ``max_angle_deg`` from
    the line of sight (beyond that the dot is seen nearly edge-on)."""
    C = rng.uniform(-100.0, 100.0, (n, 3))
    if planar:
        C[:, 2] = 0.0
        nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    else:
        nrm = rng.normal(size=(n, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    R = np.array([matrix_from_rvec(r) for r in rng.normal(size=(n, 3)) * 0.7])
    depth = rng.uniform(300.0, 1500.0, n)
    lateral = rng.uniform(-0.3, 0.3, (n, 2)) * depth[:, None]
    c_cam = np.column_stack([lateral, depth])
    t = c_cam - np.einsum("nij,nj->ni", R, C)
    n_cam = np.einsum("nij,nj->ni", R, nrm)
    cos = np.abs(np.sum(n_cam * c_cam, axis=1)) / np.linalg.norm(c_cam, axis=1)
    keep = cos > np.cos(np.radians(max_angle_deg))
    rho = rng.uniform(0.2, 15.0, n)
    return C[keep], nrm[keep], rho[keep], R[keep], t[keep]


def cube_faces(rng):
    """A 3-D target: dots on three faces of a 200-mm cube (normals +X, +Y, +Z), viewed
    from a corner so that all three faces are visible."""
    g = np.linspace(20.0, 180.0, 5)
    a, b = [x.ravel() for x in np.meshgrid(g, g)]
    zero = np.zeros_like(a)
    faces = [  # (points, normal)
        (np.column_stack([a, b, zero]), [0.0, 0.0, 1.0]),
        (np.column_stack([a, zero, b]), [0.0, -1.0, 0.0]),
        (np.column_stack([zero, a, b]), [-1.0, 0.0, 0.0]),
    ]
    C = np.concatenate([p for p, _ in faces])
    nrm = np.concatenate([np.tile(nv, (len(p), 1)) for p, nv in faces])
    # camera at (−600, −500, 700) looking at the cube's centre
    eye = np.array([-600.0, -500.0, 700.0]) + rng.uniform(-50, 50, 3)
    centre = np.array([100.0, 100.0, 100.0])
    z = centre - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ eye
    return C, nrm, R, t


# ---------------------------------------------------------------------------- eqs 15–16 = image conic


def test_eq15_16_agree_with_image_conic_random():
    rng = np.random.default_rng(20240501)
    C, nrm, rho, R, t = random_dots(rng, 3000)
    assert len(C) > 2000
    for f in (4.0, 8.5, 25.0):
        ell, cen = circles.ellipse_centres(C, nrm, rho, R, t, f)
        ell_ref, cen_ref = reference_circles.conic_centres(C, nrm, rho, R, t, f)
        assert np.max(np.abs(cen - cen_ref)) < 1e-12
        assert np.max(np.abs(ell - ell_ref)) < 1e-12
        # the test is not vacuous: the bias is far above the tolerance
        assert np.max(np.abs(ell - cen)) > 1e-4


def test_eq15_16_agree_with_image_conic_planar_target():
    rng = np.random.default_rng(7)
    C, nrm, rho, R, t = random_dots(rng, 1000, planar=True)
    ell, cen = circles.ellipse_centres(C, nrm, rho, R, t, 8.5)
    ell_ref, cen_ref = reference_circles.conic_centres(C, nrm, rho, R, t, 8.5)
    assert np.max(np.abs(ell - ell_ref)) < 1e-12
    assert np.max(np.abs(cen - cen_ref)) < 1e-12


def test_eq15_16_agree_with_image_conic_cube_faces():
    rng = np.random.default_rng(3)
    for _ in range(10):
        C, nrm, R, t = cube_faces(rng)
        rho = rng.uniform(1.0, 10.0)
        ell, cen = circles.ellipse_centres(C, nrm, rho, R, t, 8.5)
        ell_ref, cen_ref = reference_circles.conic_centres(C, nrm, rho, R, t, 8.5)
        assert np.max(np.abs(ell - ell_ref)) < 1e-12
        assert np.max(np.abs(cen - cen_ref)) < 1e-12
        assert np.min(np.linalg.norm(ell - cen, axis=1)) > 1e-6  # every face is oblique


def test_eq16_is_the_pinhole_projection_of_the_centre():
    rng = np.random.default_rng(11)
    C, nrm, rho, R, t = random_dots(rng, 500)
    _, cen = circles.ellipse_centres(C, nrm, rho, R, t, 8.5)
    xc = np.einsum("nij,nj->ni", R, C) + t
    np.testing.assert_allclose(cen, 8.5 * xc[:, :2] / xc[:, 2:3], rtol=0, atol=1e-12)


def test_eq15_centre_lies_on_the_axis_of_the_sampled_rim():
    """An independent geometric check: the ellipse centre is the midpoint of the rim's
    extreme points along any direction (here u and v), found by dense sampling."""
    rng = np.random.default_rng(5)
    C, nrm, rho, R, t = random_dots(rng, 50)
    f = 8.5
    ell, _ = circles.ellipse_centres(C, nrm, rho, R, t, f)
    e1, e2 = circles.plane_basis(nrm)
    th = np.linspace(0, 2 * np.pi, 200001)[None, :, None]
    rim = C[:, None, :] + rho[:, None, None] * (np.cos(th) * e1[:, None] + np.sin(th) * e2[:, None])
    xc = np.einsum("nij,nmj->nmi", R, rim) + t[:, None, :]
    uv = f * xc[..., :2] / xc[..., 2:3]
    mid = (uv.max(axis=1) + uv.min(axis=1)) / 2
    np.testing.assert_allclose(ell, mid, rtol=0, atol=1e-9)


def test_eq14_coefficients_describe_the_rim():
    """Rim points of the circle, projected by the pinhole, satisfy eq 14."""
    rng = np.random.default_rng(9)
    C, nrm, rho, R, t = random_dots(rng, 200)
    f = 8.5
    a, al, be, ga = circles.cone_frame(C, nrm, rho, R, t)
    A, B, Cq, D, E, F = reference_circles.eq14_conic(*circles.conic_coefficients(a, al, be, ga, f))
    e1, e2 = circles.plane_basis(nrm)
    th = rng.uniform(0, 2 * np.pi, (len(C), 1))
    rim = C + rho[:, None] * (np.cos(th) * e1 + np.sin(th) * e2)
    xc = np.einsum("nij,nj->ni", R, rim) + t
    u, v = f * xc[:, 0] / xc[:, 2], f * xc[:, 1] / xc[:, 2]
    val = A * u * u + 2 * B * u * v + Cq * v * v + 2 * D * u + 2 * E * v + F
    # the value at the projected centre (inside the ellipse) sets the scale
    xc0 = np.einsum("nij,nj->ni", R, C) + t
    u0, v0 = f * xc0[:, 0] / xc0[:, 2], f * xc0[:, 1] / xc0[:, 2]
    val0 = A * u0 * u0 + 2 * B * u0 * v0 + Cq * v0 * v0 + 2 * D * u0 + 2 * E * v0 + F
    assert np.all(val0 * np.sign(A) < 0)  # the centre is inside
    assert np.max(np.abs(val / val0)) < 1e-9


def test_ellipse_bias_eq17_scales_by_du_su_and_dv():
    rng = np.random.default_rng(2)
    C, nrm, rho, R, t = random_dots(rng, 100)
    ell, cen = reference_circles.conic_centres(C, nrm, rho, R, t, PARAMS[1])
    got = circles.ellipse_bias(C, nrm, rho, R, t, PARAMS, SONY)
    np.testing.assert_allclose(got[:, 0], SONY.Du * PARAMS[0] * (ell - cen)[:, 0], atol=1e-10)
    np.testing.assert_allclose(got[:, 1], SONY.Dv * (ell - cen)[:, 1], atol=1e-10)


# ---------------------------------------------------------------------------- the centroid model


def test_centroid_matches_dense_polygon_with_distortion():
    rng = np.random.default_rng(13)
    C, nrm, rho, R, t = random_dots(rng, 60)
    strong = PARAMS.copy()
    strong[4] = -8e-3  # ≈ −11 % at the corner
    for params in (PARAMS, strong):
        got, n_used = circles.centroid_bias(C, nrm, rho, R, t, params, SONY, return_samples=True)
        ref = reference_circles.polygon_centroid_bias(C, nrm, rho, R, t, params, SONY, n_vertices=40000)
        assert np.max(np.abs(got - ref)) < 1e-6
        assert n_used <= 256
        # distortion matters: the exact model differs from the paper's here
        assert np.max(np.abs(got - circles.ellipse_bias(C, nrm, rho, R, t, params, SONY))) > 1e-3


def test_centroid_discretisation_error_below_1e_4_px():
    """N versus 2N with a tolerance of 1e-4 px, for large dots (≈ 60–120 px) under strong
    distortion near the image corners; the returned value is converged far below that."""
    R = matrix_from_euler(np.radians(50), np.radians(-20), 0.3)
    pts = np.array([[x, y, 0.0] for x in (-250, 0, 250) for y in (-180, 0, 180)])
    t = np.array([0.0, 0.0, 600.0]) - R @ np.zeros(3)
    strong = PARAMS.copy()
    strong[4] = -8e-3
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    coarse, n_used = circles.centroid_bias(pts, normals, 15.0, R, t, strong, SONY, tol=1e-4, return_samples=True)
    fine = circles.centroid_bias(pts, normals, 15.0, R, t, strong, SONY, n_start=1024, tol=1e-12)
    assert np.max(np.abs(coarse - fine)) < 1e-4
    # and the default tolerance is tighter still
    default = circles.centroid_bias(pts, normals, 15.0, R, t, strong, SONY)
    assert np.max(np.abs(default - fine)) < 1e-8
    assert np.max(np.abs(fine)) > 0.1  # a real effect


def test_centroid_without_distortion_equals_ellipse_model():
    """The area centroid of an ellipse is its centre, and eq 17 is affine."""
    rng = np.random.default_rng(17)
    C, nrm, rho, R, t = random_dots(rng, 300)
    got = circles.centroid_bias(C, nrm, rho, R, t, NO_DIST, SONY)
    ref = circles.ellipse_bias(C, nrm, rho, R, t, NO_DIST, SONY)
    assert np.max(np.abs(ref)) > 0.05
    assert np.max(np.abs(got - ref)) < 1e-8


def test_centroid_of_a_3d_target():
    rng = np.random.default_rng(19)
    C, nrm, R, t = cube_faces(rng)
    got = circles.centroid_bias(C, nrm, 8.0, R, t, PARAMS, SONY)
    ref = reference_circles.polygon_centroid_bias(C, nrm, 8.0, R, t, PARAMS, SONY, n_vertices=40000)
    assert np.max(np.abs(got - ref)) < 1e-6
    assert np.min(np.linalg.norm(got, axis=1)) > 1e-4


# ---------------------------------------------------------------------------- special cases


@pytest.mark.parametrize("model", list(circles.BIAS_MODELS))
def test_zero_bias_for_fronto_parallel_dots_without_distortion(model):
    rng = np.random.default_rng(23)
    # target plane parallel to the image plane, rotated about the optical axis only
    R = matrix_from_euler(0.0, 0.0, 0.7)
    C = np.column_stack([rng.uniform(-200, 200, (50, 2)), np.zeros(50)])
    t = np.array([30.0, -20.0, 700.0])
    got = circles.bias(model, C, [0.0, 0.0, 1.0], 10.0, R, t, NO_DIST, SONY)
    assert np.max(np.abs(got)) < 1e-10
    # while a tilted plane, or distortion for the centroid model, gives a clear bias
    tilted = circles.bias(model, C, [0.0, 0.0, 1.0], 10.0, matrix_from_euler(0.6, 0.0, 0.7), t, NO_DIST, SONY)
    assert np.max(np.abs(tilted)) > 0.02
    if model == "centroid":
        dist = circles.bias(model, C, [0.0, 0.0, 1.0], 10.0, R, t, PARAMS, SONY)
        assert np.max(np.abs(dist)) > 0.005


@pytest.mark.parametrize("model", list(circles.BIAS_MODELS))
def test_bias_vanishes_as_radius_goes_to_zero(model):
    rng = np.random.default_rng(29)
    C, nrm, _, R, t = random_dots(rng, 200)
    prev = None
    for rho in (8.0, 4.0, 2.0, 1.0, 0.5):
        b = circles.bias(model, C, nrm, rho, R, t, PARAMS, SONY)
        if prev is not None:
            # leading term ∝ ρ²: halving ρ quarters the bias
            big = np.linalg.norm(prev, axis=1) > 1e-5
            ratio = np.linalg.norm(b, axis=1)[big] / np.linalg.norm(prev, axis=1)[big]
            assert np.all(np.abs(ratio - 0.25) < 0.03)
        prev = b
    tiny = circles.bias(model, C, nrm, 1e-4, R, t, PARAMS, SONY)
    assert np.max(np.abs(tiny)) < 1e-8


def test_bias_views_matches_per_view_calls():
    rng = np.random.default_rng(31)

    class V:
        def __init__(self, obj, nrm):
            self.object, self.normal = obj, nrm

    views, poses = [], []
    for i in range(3):
        obj = np.column_stack([rng.uniform(-100, 100, (10 + i, 2)), np.zeros(10 + i)])
        views.append(V(obj, np.tile([0.0, 0.0, 1.0], (len(obj), 1))))
        poses.append((matrix_from_euler(0.3 * i + 0.2, -0.2, 0.1), np.array([0.0, 0.0, 600.0 + 50 * i])))
    for model in list(circles.BIAS_MODELS):
        together = circles.bias_views(model, views, poses, 5.0, PARAMS, SONY)
        for v, (R, t), got in zip(views, poses, together):
            np.testing.assert_allclose(got, circles.bias(model, v.object, v.normal, 5.0, R, t, PARAMS, SONY),
                                       atol=1e-12)


def test_projected_centre_is_the_camera_models_projection():
    """The centroid offsets are relative to camera.project of the centre: check that
    the centroid itself (offset + projection) matches the dense polygon's centroid."""
    R = matrix_from_euler(0.8, 0.1, 0.0)
    rvec = np.array([0.8, 0.0, 0.0])
    R = matrix_from_rvec(rvec)
    t = np.array([10.0, 5.0, 500.0])
    C = np.array([[100.0, 80.0, 0.0], [-120.0, -60.0, 0.0]])
    off = circles.centroid_bias(C, [0, 0, 1.0], 6.0, R, t, PARAMS, SONY)
    proj = project(C, rvec, t, PARAMS, SONY)
    e1, e2 = circles.plane_basis(np.tile([0, 0, 1.0], (2, 1)))
    th = 2 * np.pi * np.arange(100000) / 100000
    cent = []
    for c, a, b in zip(C, e1, e2):
        rim = c + 6.0 * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)
        p = project(rim, rvec, t, PARAMS, SONY)
        q = np.roll(p, -1, axis=0)
        cr = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        cent.append([np.sum((p[:, 0] + q[:, 0]) * cr), np.sum((p[:, 1] + q[:, 1]) * cr)] / (3 * np.sum(cr)))
    np.testing.assert_allclose(off + proj, np.array(cent), atol=1e-6)


# ---------------------------------------------------------------------------- against synth's rendered truth


def _rendered_dots():
    """Dots of 10–60 px (equivalent diameter) rendered by ``synth`` at tilts of 30–60°
    under ordinary distortion; returns (diameter_px, measured offset, centroid model,
    ellipse model), the measured offset being synth's coverage centroid minus the
    projection of the dot centre."""
    from heikkila_cli import synth
    sensor = Sensor((1280, 960), (6.4, 4.8), 8.0, "synthetic")
    params = np.array([1.0005, 8.0, 645.0, 478.0, -2.25e-3, 0.0, 0.0, 4e-5, -3e-5])  # k1·f² = −0.144
    rng = np.random.default_rng(1)
    g = np.arange(7) * 22.0
    gx, gy = np.meshgrid(g, g[:5])
    C = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    normals = np.tile([0.0, 0.0, 1.0], (len(C), 1))
    out = []
    for k in range(6):
        radii = rng.uniform(1.2, 6.5, len(C))
        dots = synth.Dots(C, normals, radii, None)
        (rvec, t), = synth.generate_poses(sensor, params, dots, 1, seed=k,
                                         tilt_range_deg=(30 + 5 * k, 35 + 5 * k), fill=0.85)
        _, truth = synth.render_coverage(dots, rvec, t, params, sensor, supersample=8)
        R = matrix_from_rvec(rvec)
        out.append(np.column_stack([
            2 * np.sqrt(truth.area_px / np.pi),
            truth.centroid_px - truth.projected_centre_px,
            circles.centroid_bias(C, normals, radii, R, t, params, sensor),
            circles.ellipse_bias(C, normals, radii, R, t, params, sensor),
        ]))
    a = np.concatenate(out)
    a = a[(a[:, 0] >= 10) & (a[:, 0] <= 60)]
    return a[:, 0], a[:, 1:3], a[:, 3:5], a[:, 5:7]


def test_centroid_model_predicts_synth_coverage_centroids():
    diam, measured, cen, ell = _rendered_dots()
    assert len(diam) >= 120 and diam.min() < 15 and diam.max() > 50

    def rms(x):
        return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))

    lines = ["", "dot size [px]   n   centroid model RMS [px]   ellipse model RMS [px]   max |bias| [px]"]
    for lo, hi in ((10, 20), (20, 30), (30, 45), (45, 60), (10, 60)):
        m = (diam >= lo) & (diam <= hi)
        lines.append(f"{lo:>4}–{hi:<4}  {m.sum():>5}   {rms(measured[m] - cen[m]):>20.2e}   "
                     f"{rms(measured[m] - ell[m]):>20.2e}   {np.max(np.linalg.norm(measured[m], axis=1)):>12.3f}")
    print("\n".join(lines))
    assert rms(measured - cen) <= 0.005  # the requirement
    assert rms(measured - cen) <= 5e-4  # what it achieves, with margin (renderer-limited)
    # the paper's model, which ignores distortion, is an order of magnitude worse here
    assert rms(measured - ell) > 10 * rms(measured - cen)
    assert np.max(np.linalg.norm(measured, axis=1)) > 0.1  # the bias is real

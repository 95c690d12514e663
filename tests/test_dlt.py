"""Step 1 (model/dlt.py) against cameras built here: exact projections of known K, R, t must
give back K, R, t to rounding; degenerate data must be refused with a reason."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from heikkila_cli.model import dlt
from heikkila_cli.model.camera import IDX, N_INTRINSICS, Sensor

SENSOR = Sensor((1280, 960), (6.4, 4.8), 8.0, "t")  # D_u = D_v = 200 px/mm
F, SU, U0, V0 = 8.2, 1.004, 652.5, 471.25
K = np.array([[F * SENSOR.Du * SU, 0.0, U0], [0.0, F * SENSOR.Dv, V0], [0.0, 0.0, 1.0]])


def pinhole(X, R, t, K=K):
    """x = K·(R·X + t), written out here (no project() from the package)."""
    xc = X @ R.T + t
    return (xc[:, :2] / xc[:, 2:3]) * np.diag(K)[:2] + K[:2, 2]


def pose(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.4).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(400, 600)])
    return R, t


def cloud(n=40, seed=1):
    return np.random.default_rng(seed).uniform(-60, 60, (n, 3))


def test_dlt_recovers_the_projection_matrix():
    R, t = pose(3)
    X = cloud()
    A = dlt.dlt(X, pinhole(X, R, t))
    truth = K @ np.hstack([R, t[:, None]])
    truth /= np.linalg.norm(truth[2, :3])  # the constraint a31² + a32² + a33² = 1
    assert np.max(np.abs(A - truth) / np.abs(truth).max(axis=1, keepdims=True)) < 1e-9


def test_dlt_is_invariant_to_a_far_target_origin():
    """Hartley normalisation: the same geometry with the target frame 1e4 mm away."""
    R, t = pose(4)
    X = cloud(seed=2)
    shift = np.array([1e4, -2e4, 5e3])
    A0 = dlt.dlt(X, pinhole(X, R, t))
    A1 = dlt.dlt(X + shift, pinhole(X, R, t))  # target points moved, image the same
    # A1·[X + s; 1] = A0·[X; 1]: the last column absorbs the shift
    assert np.allclose(A1[:, :3], A0[:, :3], rtol=1e-7, atol=1e-9)
    assert np.allclose(A1[:, 3] + A1[:, :3] @ shift, A0[:, 3], rtol=1e-7)


def test_decompose_recovers_intrinsics_and_pose():
    R, t = pose(5)
    X = cloud(seed=3)
    params, R2, t2 = dlt.decompose_dlt(dlt.dlt(X, pinhole(X, R, t)), SENSOR)
    assert params[IDX["f"]] == pytest.approx(F, rel=1e-10)
    assert params[IDX["s_u"]] == pytest.approx(SU, rel=1e-10)
    assert params[IDX["u0"]] == pytest.approx(U0, abs=1e-7)
    assert params[IDX["v0"]] == pytest.approx(V0, abs=1e-7)
    assert np.all(params[[IDX[k] for k in ("k1", "k2", "k3", "p1", "p2")]] == 0.0)
    assert np.max(np.abs(R2 - R)) < 1e-10
    assert np.max(np.abs(t2 - t)) < 1e-7


def test_decompose_refuses_a_mirrored_projection():
    R, t = pose(6)
    X = cloud(seed=4)
    uv = pinhole(X, R, t)
    uv[:, 0] = 2 * U0 - uv[:, 0]  # a mirror image
    with pytest.raises(dlt.DegenerateError, match="mirrored"):
        dlt.decompose_dlt(dlt.dlt(X, uv), SENSOR)


def test_dlt_needs_six_non_coplanar_points():
    R, t = pose(7)
    X = cloud(5)
    with pytest.raises(dlt.DegenerateError, match="at least 6"):
        dlt.dlt(X, pinhole(X, R, t))
    Xp = cloud(30)
    Xp[:, 2] = 0.0
    with pytest.raises(dlt.DegenerateError, match="coplanar"):
        dlt.dlt(Xp, pinhole(Xp, R, t))


def test_point_set_shape():
    X = cloud(30)
    assert dlt.point_set_shape(X).rank == 3
    Xp = X.copy()
    Xp[:, 2] = 0.25 * Xp[:, 0] - 3.0  # a tilted plane
    s = dlt.point_set_shape(Xp)
    assert s.rank == 2
    normal = np.array([0.25, 0.0, -1.0]) / np.linalg.norm([0.25, 0.0, -1.0])
    assert abs(abs(s.basis[:, 2] @ normal) - 1.0) < 1e-12
    assert np.linalg.det(s.basis) == pytest.approx(1.0)
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    assert dlt.point_set_shape(line).rank == 1


def planar_views(n=5, seed=10):
    g = np.stack(np.meshgrid(np.arange(11) * 15.0 - 75, np.arange(8) * 15.0 - 52.5), -1).reshape(-1, 2)
    X = np.hstack([g, np.zeros((len(g), 1))])
    rng = np.random.default_rng(seed)
    views = []
    for k in range(n):
        tilt = np.radians(20 + 30 * k / max(n - 1, 1))
        axis = np.array([np.cos(2.4 * k), np.sin(2.4 * k), 0.0])
        R = Rotation.from_rotvec(axis * tilt).as_matrix() @ np.diag([1.0, -1.0, -1.0])
        t = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(450, 550)])
        views.append((X, R, t))
    return views


def test_homography_of_a_plane_is_k_r1_r2_t():
    X, R, t = planar_views(1)[0]
    H = dlt.homography(X[:, :2], pinhole(X, R, t))
    truth = K @ np.stack([R[:, 0], R[:, 1], t], axis=1)
    truth /= truth[2, 2]
    # the normalised DLT is exact on exact data (to rounding, ~1e-12 px here); a wrong
    # convention or normalisation would be off by pixels
    Xh = np.hstack([X[:, :2], np.ones((len(X), 1))])
    reproj = Xh @ H.T
    assert np.max(np.abs(reproj[:, :2] / reproj[:, 2:] - pinhole(X, R, t))) < 1e-9
    assert np.max(np.abs(H - truth) / np.abs(truth).max()) < 1e-12


def test_homographies_of_views_with_different_point_counts_in_one_batch():
    """The batch pads short views with zero rows: each view's H must still be K·[r1 r2 t] of
    its own pose, whatever the other views hold (a padding or masking slip mixes them)."""
    views = planar_views(4)
    rng = np.random.default_rng(5)
    keep = [np.sort(rng.choice(len(views[0][0]), size=m, replace=False)) for m in (88, 5, 40, 17)]
    Hs = dlt.homographies([X[k, :2] for (X, _, _), k in zip(views, keep)],
                          [pinhole(X[k], R, t) for (X, R, t), k in zip(views, keep)])
    for H, (X, R, t) in zip(Hs, views):
        truth = K @ np.stack([R[:, 0], R[:, 1], t], axis=1)
        assert np.max(np.abs(H - truth / truth[2, 2]) / np.abs(truth / truth[2, 2]).max()) < 1e-11


def test_homography_needs_four_points_not_on_a_line():
    with pytest.raises(dlt.DegenerateError, match="at least 4"):
        dlt.homography(np.zeros((3, 2)), np.zeros((3, 2)))
    x = np.linspace(0, 1, 6)
    line = np.stack([x, 2 * x], axis=1)
    with pytest.raises(dlt.DegenerateError, match="collinear"):
        dlt.homography(line, line * 3 + 1)


def test_planar_focal_lengths_and_poses_from_homographies():
    views = planar_views(4)
    Hs = [dlt.homography(X[:, :2], pinhole(X, R, t)) for X, R, t in views]
    fx, fy = dlt.planar_focal_lengths(Hs, U0, V0)
    assert fx == pytest.approx(K[0, 0], rel=1e-9)
    assert fy == pytest.approx(K[1, 1], rel=1e-9)
    for H, (X, R, t) in zip(Hs, views):
        R2, t2 = dlt.pose_from_homography(H, K)
        assert np.max(np.abs(R2 - R)) < 1e-6
        assert np.max(np.abs(t2 - t)) < 1e-4


def test_parallel_views_do_not_determine_f():
    X, R, t = planar_views(1)[0]
    R0 = np.diag([1.0, -1.0, -1.0])  # face-on: nothing constrains f
    Hs = [dlt.homography(X[:, :2], pinhole(X, R0, t + [dx, 0.0, 0.0])) for dx in (0.0, 20.0)]
    with pytest.raises(dlt.DegenerateError, match="focal length"):
        dlt.planar_focal_lengths(Hs, U0, V0)


def test_initialise_planar_views_exactly():
    views = planar_views(5)
    sensor = SENSOR
    params, poses, report = dlt.initialise([X for X, _, _ in views], [pinhole(X, R, t) for X, R, t in views],
                                           sensor, fixed_values={"u0": U0, "v0": V0})
    assert report["method"] == "homographies" and report["planar_views"] == 5
    assert params.shape == (N_INTRINSICS,)
    assert params[IDX["f"]] == pytest.approx(F, rel=1e-6)
    assert params[IDX["s_u"]] == pytest.approx(SU, rel=1e-6)
    for (rvec, t2), (_, R, t) in zip(poses, views):
        assert np.max(np.abs(Rotation.from_rotvec(rvec).as_matrix() - R)) < 1e-6
        assert np.max(np.abs(t2 - t)) < 1e-3


def test_initialise_single_3d_view_and_fixed_values():
    R, t = pose(8)
    X = cloud(seed=9)
    params, poses, report = dlt.initialise([X], [pinhole(X, R, t)], SENSOR, fixed_values={"s_u": 1.0})
    assert report["method"] == "dlt" and report["spatial_views"] == 1
    assert params[IDX["s_u"]] == 1.0  # fixed, overriding the linear estimate (1.004)
    assert params[IDX["f"]] == pytest.approx(F, rel=1e-9)


def test_initialise_refuses_what_cannot_be_estimated():
    X, R, t = planar_views(1)[0]
    with pytest.raises(dlt.DegenerateError, match="single view of a coplanar target"):
        dlt.initialise([X], [pinhole(X, R, t)], SENSOR)
    with pytest.raises(dlt.DegenerateError, match="at least 4"):
        dlt.initialise([X[:3], X], [pinhole(X[:3], R, t), pinhole(X, R, t)], SENSOR)
    line = np.zeros((6, 3))
    line[:, 0] = np.arange(6) * 10.0
    with pytest.raises(dlt.DegenerateError, match="collinear"):
        dlt.initialise([line, X], [pinhole(line, R, t), pinhole(X, R, t)], SENSOR)


def test_rq3_is_an_rq_decomposition_equal_to_lapacks_up_to_signs():
    """rq3 (numpy's QR, so that calibrate need not import scipy.linalg) against its
    definition and against scipy.linalg.rq (LAPACK's dgerqf) once the signs of K's diagonal
    are aligned: the same factors to rounding (2000 random and 3 ill-conditioned matrices)."""
    import scipy.linalg

    rng = np.random.default_rng(5)
    mats = [rng.normal(size=(3, 3)) for _ in range(2000)]
    mats += [np.diag([1e6, 1.0, 1e-6]) @ Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix(),
             np.array([[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]]), -np.eye(3)]
    for M in mats:
        K, Q = dlt.rq3(M)
        scale = np.abs(M).max()
        assert np.all(np.tril(K, -1) == 0.0)
        assert np.abs(K @ Q - M).max() <= 1e-14 * scale
        assert np.abs(Q @ Q.T - np.eye(3)).max() <= 1e-14
        K2, Q2 = scipy.linalg.rq(M)
        D = np.diag(np.sign(np.diag(K)) * np.sign(np.diag(K2)))
        assert np.abs(K @ D - K2).max() <= 1e-13 * scale
        assert np.abs(D @ Q - Q2).max() <= 1e-13

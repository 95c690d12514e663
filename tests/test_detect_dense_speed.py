"""The dense pass's own compiled helpers against the shared ones they stand in for: the
normal equations of the joint fit (numpy's, and the same bits as the row-by-row sums), the edge
distances with each neighbouring dot's kept (:func:`_distances` in mode 2, against edge
distances computed pixel by pixel), and the neighbours' model tails that the kernel leaves
out (below 1e-17)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from heikkila_cli.detect import _centroid as K  # the compiled per-dot pieces
from heikkila_cli.detect import centroid as C


def _row_sums(A, v, keep):
    """AᵀA and Aᵀv over the rows ``keep``, summed row by row (Python floats, in row order)."""
    m = A.shape[1]
    N, b = [[0.0] * m for _ in range(m)], [0.0] * m
    for t in np.flatnonzero(keep):
        a, vt = A[t].tolist(), float(v[t])
        for i in range(m):
            b[i] += a[i] * vt
            for j in range(m):
                N[i][j] += a[i] * a[j]
    return np.array(N), np.array(b)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_normal_is_the_normal_equations(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(300, 7)) * rng.uniform(0.01, 50.0, 7)
    A[:, 0] = 1.0
    v = rng.normal(size=300) * 20.0
    keep = rng.random(300) < 0.95
    inv, b = K.dense_normal(A, v, keep)
    np.testing.assert_allclose(inv, np.linalg.inv(A[keep].T @ A[keep]), rtol=1e-8)
    np.testing.assert_allclose(b, A[keep].T @ v[keep], rtol=1e-12)
    N, b_rows = _row_sums(A, v, keep)
    assert np.array_equal(b, b_rows) and np.array_equal(inv, K.inverse(N))


@pytest.mark.parametrize("seed, m", [(0, 3), (1, 3), (2, 1)])
def test_background_plane_is_least_squares(seed, m):
    """_plane against numpy's least squares, and the same bits as the row-by-row sums."""
    rng = np.random.default_rng(seed)
    rx, ry = rng.uniform(-20, 20, 400), rng.uniform(-15, 15, 400)
    v = 120.0 + 0.7 * rx - 0.4 * ry + rng.normal(0, 2.0, 400)
    keep = rng.random(400) < 0.9
    A = np.column_stack([np.ones(400), rx, ry])[:, :m]
    x, inv, r = K.plane(rx, ry, v, keep, m)
    ref = np.linalg.lstsq(A[keep], v[keep], rcond=None)[0]
    np.testing.assert_allclose(x[:m], ref, rtol=1e-10, atol=1e-10)
    assert np.all(x[m:] == 0.0)
    np.testing.assert_allclose(r, v - A @ ref, atol=1e-9)
    N, b = _row_sums(A, v, keep)
    assert np.array_equal(inv, K.inverse(N))


def _hex_state(clutter):
    """A hexagonal grid of 7 × 7 touching-when-blurred dots, and optionally a blob that is
    not a dot between two of them."""
    pts = np.array([(12.0 * i + 6.0 * (j % 2), 10.4 * j) for j in range(7) for i in range(7)]) + 20.0
    cov = np.tile(np.array([[20.0, 1.0], [1.0, 18.0]]), (len(pts), 1, 1))
    n = len(pts)
    if clutter:
        pts = np.vstack([pts, pts[24] + [6.0, 0.0]])
        cov = np.concatenate([cov, [np.eye(2)]])
    return C._State(pts.copy(), cov.copy(), n)


@pytest.mark.parametrize("clutter", [False, True])
def test_dense_distances_keep_each_dots_column_and_veto_clutter(clutter):
    """_distances in mode 2 against the edge distances computed here pixel by pixel: d_k of
    the dot, one column per neighbouring dot, d_other their minimum; a blob that is not a dot
    within the margin of the dot's cell vetoes (−1)."""
    st = _hex_state(clutter)
    grey = np.zeros((120, 140))
    k = 24
    sig, margin, band, _, _, _, _, _, _, _, q, dxr, dyr, near = K.window(k, st.nb, 0.5, *grey.shape, 0, st.reach)
    dxs, dys = K.pixels(dxr, dyr)
    q32 = np.array([q[0, 0], q[0, 1], q[1, 1]]).astype(np.float32)
    n = dxs.size
    d_k, d_other = np.empty(n, np.float32), np.empty(n, np.float32)
    d_dots = np.empty((n, near.size), np.float32)
    tail = C.DENSE_TAIL * sig
    nd = K.distances(dxs, dys, q32, k, near, st.nb, margin, band, d_k, d_other, 2, d_dots, tail)

    def edge(j):
        off = (st.c[k] - st.c[j]).astype(np.float32)
        return np.array([K.edge(x + off[0], y + off[1], *st.q[j]) for x, y in zip(dxs, dys)], np.float32)

    own = np.array([K.edge(x, y, *q32) for x, y in zip(dxs, dys)], np.float32)
    dots = near[st.nb[5][near]]
    assert len(dots) >= 6
    veto = any(np.any((edge(j) <= margin) & (own <= margin)) for j in near if not st.nb[5][j])
    assert veto == clutter
    if clutter:
        assert nd == -1
        return
    assert nd == len(dots) and np.array_equal(d_k, own)
    for col, j in enumerate(dots):
        # the neighbour's distance, or +inf on rows it cannot come within the model's tail of
        e, got = edge(j), d_dots[:, col]
        assert np.array_equal(got[np.isfinite(got)], e[np.isfinite(got)])
        assert np.all(e[~np.isfinite(got)] > tail) and np.all(np.isfinite(got[e <= tail]))
    assert np.isinf(d_dots[:, :nd]).any()  # rows out of some neighbour's reach
    assert np.array_equal(d_other, d_dots[:, :nd].min(axis=1))


@pytest.mark.parametrize("seed", range(3))
def test_cut_off_radius_bounds_the_edge_distance(seed):
    """Beyond the radius _beyond gives, every point's edge distance (float32, as the kernels
    compute it) exceeds the cut-off, for elongated ellipses too; and the radius is not far
    beyond the circle's own (radius + cut-off)."""
    rng = np.random.default_rng(seed)
    for _ in range(40):
        a, b = rng.uniform(1.0, 30.0), rng.uniform(0.3, 1.0)
        b *= a
        th = rng.uniform(0, np.pi)
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        q = R @ np.diag([1 / a ** 2, 1 / b ** 2]) @ R.T
        q32 = np.array([q[0, 0], q[0, 1], q[1, 1]], np.float32)
        cap = rng.uniform(0.5, 12.0)
        r2 = K.beyond(*q32, cap)
        ang = rng.uniform(0, 2 * np.pi, 400)
        rad = np.sqrt(r2) * rng.uniform(1.0, 1.5, 400)
        pts = (np.stack([np.cos(ang), np.sin(ang)], 1) * rad[:, None]).astype(np.float32)
        pts = pts[pts[:, 0].astype(float) ** 2 + pts[:, 1].astype(float) ** 2 > r2]
        d = np.array([K.edge(x, y, *q32) for x, y in pts])
        assert np.all(d > cap)
        if b == a:
            assert np.sqrt(r2) < 1.01 * (a + cap) + 0.02


def test_dense_tail_left_out_is_below_1e_17():
    assert ndtr(-C.DENSE_TAIL) < 1e-17

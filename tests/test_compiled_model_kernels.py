"""The camera model's compiled kernels (heikkila_cli/model/_kernels.pyx) against their plain
Python reference (tests/oracles/model_kernels.py, the numba source without the decorator)
on small scenes: bit for bit, except normal_blocks' BLAS product (≤ 1e-12 relative).  The
branch-free SIMD loops (inverse_model, undistort's passes) in each variant the CPU can run."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import model_kernels as ref
from synthetic import SONY, TABLE1

from heikkila_cli.model import _kernels
from heikkila_cli.model import kernels as K
from heikkila_cli.model.camera import IDX, pixel_scale
from heikkila_cli.model.inverse import _distortion_coeffs, fit_inverse, radial_fold_radius
from heikkila_cli.model.rotation import left_jacobians, matrices_from_rvecs

# the reference computes with numpy scalars: overflow and 0/0 warn there
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes(), np.flatnonzero(a.ravel().view(np.uint8) != b.ravel().view(np.uint8))[:10]


SIMD_VARIANTS = ["baseline"] + (["avx2"] if _kernels.SIMD == "avx2" else [])  # at import: the CPU's best


@pytest.fixture(params=SIMD_VARIANTS)
def simd(request):
    """Each variant of the SIMD loops that this CPU runs (x86-64 baseline, AVX2), in turn."""
    assert _kernels._use_simd(request.param == "avx2") == request.param
    yield request.param
    _kernels._use_simd(True)


def test_the_cpus_best_simd_variant_is_used():
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            flags = fh.read().split()
    except OSError:
        pytest.skip("no /proc/cpuinfo")
    if "avx2" in flags:
        assert _kernels.SIMD == "avx2"


def test_inverse_model(simd):
    rng = np.random.default_rng(1)
    a = rng.normal(0, 1e-3, 8)
    ud, vd = rng.uniform(-3, 3, 303), rng.uniform(-2.5, 2.5, 303)
    ud[:3] = [0.0, 1e300, np.nan]
    got, want = (np.empty(303), np.empty(303)), (np.empty(303), np.empty(303))
    K.inverse_model(a, ud, vd, *got)
    ref.inverse_model(a, ud, vd, *want)
    same(got[0], want[0])
    same(got[1], want[1])


def _camera(k1_scale):
    p = TABLE1.copy()
    p[IDX["k1"]] *= k1_scale
    c = np.array(_distortion_coeffs(p))
    return p, c, K.bound_coeffs(*c), max(pixel_scale(p, SONY)), radial_fold_radius(p) ** 2


@pytest.mark.parametrize("k1_scale", [1.0, 6.0])
@pytest.mark.parametrize("max_iter", [50, 3, 1])
@pytest.mark.parametrize("method", ["inverse", "exact", "hybrid"])
def test_undistort(method, max_iter, k1_scale, simd):
    """Table 1's camera and one with k1 at 6× (a radial fold inside the sampled points:
    Newton fails there, halves steps, runs out of iterations), over pixels beyond the image;
    n = 403: a second block of 147 points (HK_BLOCK = 256), which ends in a partial vector."""
    p, c, mb, s_max, r_fold2 = _camera(k1_scale)
    a = fit_inverse(TABLE1, SONY, n=12).model.a if method != "exact" else np.zeros(8)
    su, sv = pixel_scale(p, SONY)
    affine = np.array([su, p[IDX["u0"]], sv, p[IDX["v0"]]])
    rng = np.random.default_rng(2)
    n = 403
    pu, pv = rng.uniform(-300, 1100, n), rng.uniform(-250, 850, n)
    pu[:2] = [np.nan, 1e200]
    code = K.METHOD[method]
    out = []
    for impl in (K, ref):
        ou, ov, conv, iters = np.empty(n), np.empty(n), np.empty(n, bool), np.zeros(n, np.int32)
        impl.undistort(pu, pv, affine, code, a, c, mb, s_max, 1e-10, max_iter, r_fold2, ou, ov, conv, iters)
        out.append((ou, ov, conv, iters))
    for x, y in zip(*out):
        same(x, y)
    conv = out[0][2]
    if method != "inverse":
        assert not conv.all() and (max_iter == 1 or conv.any())
    if k1_scale > 1.0 and method == "exact" and max_iter == 50:
        assert np.isfinite(r_fold2) and (out[0][3] == 50).any()  # some run out of iterations


def test_zero_scales_raise_as_numba_did():
    """numba raised ZeroDivisionError on 1/s_u, 1/s_v and ·/a_u, ·/a_v (the reference, on
    numpy scalars, does not): the compiled wrappers check those scales first."""
    p, c, mb, s_max, r_fold2 = _camera(1.0)
    x = np.ones(4)
    for code in K.METHOD.values():
        for affine in ([0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]):
            with pytest.raises(ZeroDivisionError):
                K.undistort(x, x, np.array(affine), code, np.zeros(8), c, mb, s_max, 1e-10, 50, r_fold2,
                            np.empty(4), np.empty(4), np.empty(4, bool), np.zeros(4, np.int32))
    for a_u, a_v in ((0.0, 1.0), (1.0, 0.0)):
        with pytest.raises(ZeroDivisionError):
            K.remap_table(1.0, a_u, 1.0, a_v, *[0.0] * 5, 1.0, 0.0, 1.0, 0.0, *np.empty((2, 2, 3), np.float32))
    K.remap_table(1.0, 0.0, 1.0, 1.0, *[0.0] * 5, 1.0, 0.0, 1.0, 0.0, *np.empty((2, 3, 0), np.float32))


def test_remap_table():
    args = (14.6, 120.3, 9.2, 118.9, -3.2e-3, 4.8e-5, 2e-7, -3.3e-5, -1.6e-5, 121.4, 367.6, 117.2, 305.9)
    got = np.empty((23, 31), np.float32), np.empty((23, 31), np.float32)
    want = np.empty((23, 31), np.float32), np.empty((23, 31), np.float32)
    K.remap_table(*args, *got)
    ref.remap_table(*args, *want)
    same(got[0], want[0])
    same(got[1], want[1])


def _scene(V=4, per=25, seed=3):
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-80, 80, (V * per, 2)), rng.uniform(-5, 5, V * per)]
    W = rng.normal(0, 0.4, (V, 3))
    W[0] = [1e-9, 0.0, 0.0]  # the small-angle series
    W[1] = [3e-6, -1e-6, 0.0]
    T = np.c_[rng.normal(0, 30, (V, 2)), rng.uniform(300, 700, V)]
    return rng, X, W, T, np.repeat(np.arange(V), per).astype(np.int64), np.arange(0, V * per + 1, per, dtype=np.int64)


FREE = [np.arange(9, dtype=np.int64), np.array([0, 1, 2, 3, 4, 5, 7, 8], dtype=np.int64), np.array([1, 4], dtype=np.int64)]


@pytest.mark.parametrize("free", FREE, ids=len)
@pytest.mark.parametrize("want_jac", [True, False])
def test_projection_and_jacobian(free, want_jac):
    _, X, W, T, view_of, _ = _scene()
    n, m = len(X), free.size
    out = []
    for impl in (K, ref):
        pred, z = np.empty((n, 2)), np.empty(n)
        j_i = np.empty((n if want_jac else 0, 2, m))
        j_e = np.empty((n if want_jac else 0, 2, 6))
        impl.projection(X, view_of, matrices_from_rvecs(W).reshape(-1, 9), left_jacobians(W).reshape(-1, 9), T,
                        TABLE1, SONY.Du, SONY.Dv, free, want_jac, pred, j_i, j_e, z)
        out.append((pred, j_i, j_e, z))
    for x, y in zip(*out):
        same(x, y)


def _lm(impl, X, obs, starts, P, free, want_jac):
    n, V, m = len(X), len(P), free.size
    nb = V if want_jac else 0
    e = np.empty((n, 2))
    blocks = np.empty((nb, m, m)), np.empty((nb, m, 6)), np.empty((nb, 6, 6)), np.empty((nb, m)), np.empty((nb, 6))
    z = impl.lm_blocks(X, obs, starts, P, TABLE1, SONY.Du, SONY.Dv, free, want_jac, e, *blocks)
    return z, e, blocks


@pytest.mark.parametrize("free", FREE, ids=len)
def test_lm_blocks_view_sums_and_schur(free):
    rng, X, W, T, view_of, starts = _scene()
    obs = rng.uniform(0, 700, (len(X), 2))
    P = np.c_[W, T]
    m, V = free.size, len(P)
    for want_jac in (False, True):  # the blocks of want_jac below
        (z1, e1, b1), (z2, e2, b2) = (_lm(impl, X, obs, starts, P, free, want_jac) for impl in (K, ref))
        assert type(z1) is float and z1 == z2 and z1 > 0
        same(e1, e2)
        for x, y in zip(b1, b2):
            same(x, y)
    # views in two parts (as on threads): the same bits
    Av, B, C, gv, g_e = b1
    e, parts = np.empty_like(e1), [np.empty_like(x) for x in b1]
    for a, b in ((0, 1), (1, V)):
        K.lm_blocks(X, obs, starts[a:b + 1], P[a:b], TABLE1, SONY.Du, SONY.Dv, free, True, e, *(x[a:b] for x in parts))
    same(e, e1)
    for x, y in zip(parts, b1):
        same(x, y)
    sums = []
    for impl in (K, ref):
        A, g_i = np.full((m, m), np.nan), np.full(m, np.nan)
        impl.view_sums(Av, gv, A, g_i)
        sums.append((A, g_i))
    same(sums[0][0], sums[1][0])
    same(sums[0][1], sums[1][1])
    A, g_i = sums[0]
    d_i, d_e = np.diag(A) * 1.5, np.diagonal(C, axis1=1, axis2=2) * 1.25
    steps = []
    for impl in (K, ref):
        S, rhs, CinvBt, Cinv_g = np.empty((m, m)), np.empty(m), np.empty((V, 6, m)), np.empty((V, 6))
        assert impl.schur_step(A, B, C, g_i, g_e, 0.3, d_i, d_e, S, rhs, CinvBt, Cinv_g) is True
        di = np.linalg.solve(S, rhs)
        de = np.empty((V, 6))
        impl.schur_back(CinvBt, Cinv_g, di, de)
        steps.append((S, rhs, CinvBt, Cinv_g, de))
    for x, y in zip(*steps):
        same(x, y)
    C_bad = C.copy()
    C_bad[2, 4, 4] = -1e12
    for impl in (K, ref):
        assert impl.schur_step(A, B, C_bad, g_i, g_e, 0.3, d_i, d_e, *(np.empty_like(x) for x in steps[0][:4])) is False


def test_lm_blocks_point_at_depth_zero():
    """A point exactly at the camera's plane: z = 0 and an infinite residual (IEEE division;
    numba raised ZeroDivisionError), which the callers' z > 0 test rejects."""
    _, X, W, T, _, starts = _scene(V=2)
    P = np.c_[np.zeros((2, 3)), T]
    X[5, 2] = -T[0, 2]
    obs = np.zeros((len(X), 2))
    (z1, e1, b1), (z2, e2, b2) = (_lm(impl, X, obs, starts, P, FREE[0], True) for impl in (K, ref))
    assert z1 == z2 == 0.0 and not np.isfinite(e1[5]).all() and np.isfinite(np.delete(e1, 5, axis=0)).all()
    same(e1, e2)
    for x, y in zip(b1, b2):
        same(x, y)


@pytest.mark.parametrize("free", FREE[:2], ids=len)
def test_normal_blocks(free):
    rng, X, W, T, view_of, starts = _scene()
    n, m, V = len(X), free.size, len(W)
    j_i, j_e, z = np.empty((n, 2, m)), np.empty((n, 2, 6)), np.empty(n)
    K.projection(X, view_of, matrices_from_rvecs(W).reshape(-1, 9), left_jacobians(W).reshape(-1, 9), T, TABLE1,
                 SONY.Du, SONY.Dv, free, True, np.empty((n, 2)), j_i, j_e, z)
    e = rng.normal(0, 0.3, (n, 2))
    starts = starts.copy()
    starts[2] = starts[1]  # a view without points
    out = []
    for impl in (K, ref):
        blocks = np.zeros((m, m)), np.zeros((V, m, 6)), np.zeros((V, 6, 6)), np.zeros(m), np.zeros((V, 6))
        impl.normal_blocks(e, j_i, j_e, starts, *blocks)
        out.append(blocks)
    for x, y in zip(*out):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.abs(y).max())
    assert not out[0][2][1].any()

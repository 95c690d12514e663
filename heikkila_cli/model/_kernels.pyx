"""Compiled loops (Cython, built ahead of time by ``setup.py`` / ``pip install .``, not on
first use) for the per-point work of the camera model: the inverse model (eqs 21–22),
exact undistortion (Newton on eqs 4–5, certified), the image-correction tables, and the
projection of eqs 1–6 with its Jacobian and the normal-equation blocks and Schur-complement
step of Levenberg–Marquardt.

Plain sequential loops, one point at a time, in the arithmetic order of the numba kernels
they replace (bit-identical results): no fast-math, no FMA contraction (setup.py's flags),
no parallel reductions, so every result is the same in every run, whatever the number of
threads calling them.  The branch-free, element-wise loops (``inverse_model``, the SIMD
passes of ``undistort``) are C, in ``_undistort_simd.h``: compiled for x86-64's baseline
(SSE2) and for AVX2, the variant chosen at import by the CPU (``SIMD`` says which; numba
compiled them for the host CPU, AVX2 here).  Element-wise IEEE operations without FMA: each
variant gives the bits of the scalar code.  Every kernel releases the GIL for its loops
(``undistort`` and ``lm_blocks`` run in parts on threads).  :mod:`heikkila_cli.model.kernels`
re-exports them with the Python-side constants (``CHORD_RATE``,
:func:`~heikkila_cli.model.kernels.bound_coeffs`).

A float division by zero gives ±inf/NaN as in IEEE arithmetic (the numba kernels raised
``ZeroDivisionError`` there), except for the scale factors that the wrappers check first
(``undistort``'s s_u, s_v; ``remap_table``'s a_u, a_v), which still raise it.  A point at
depth exactly 0 gets z = 0 (inf residuals), which the callers' z > 0 test rejects.
"""

from libc.math cimport INFINITY, NAN, cos, fabs, isfinite, sin, sqrt
from libc.stdint cimport int32_t, int64_t
from libc.stdlib cimport free, malloc
from libc.string cimport memset
from cpython.pycapsule cimport PyCapsule_GetName, PyCapsule_GetPointer

cdef extern from *:
    # GCC at -O2 vectorizes only loops that need no run-time alias check (GCC < 12: none);
    # Clang does.  For the loops of this module (no value depends on it: no reassociation
    # without fast-math; "no-trapping-math" only concerns FP exception flags).
    """
    #if defined(__GNUC__) && !defined(__clang__)
    #pragma GCC optimize("tree-vectorize", "vect-cost-model=dynamic", "no-trapping-math")
    #endif
    """

cdef extern from "_undistort_simd.h":
    # undistort's branch-free loops and inverse_model's, in C: each compiled for x86-64's
    # baseline (SSE2) and for AVX2, dispatched at run time (the header says how, and why
    # both give the bits of the scalar code).
    cdef struct hk_point:
        double u
        double v

    cdef struct hk_inverse:  # a1…a8 of eqs 21–22 (by value: in registers in the loops)
        double a1, a2, a3, a4, a5, a6, a7, a8

    cdef struct hk_affine:  # pixel = scale·mm + offset, per axis (undistort's ``affine``)
        double su, cu, sv, cv

    cdef struct hk_certificate:  # undistort's c (k1…p2), mb (b0…b3), s_max, tol_px, r_fold2
        double k1, k2, k3, p1, p2
        double mb0, mb1, mb2, mb3
        double s_max, tol_px, r_fold2

    hk_inverse hk_inverse_coeffs(const double* a) noexcept nogil
    hk_point hk_inverse_point(hk_inverse c, double x, double y) noexcept nogil  # eqs 21–22 at one point
    int hk_simd_init(int want) noexcept nogil
    void hk_inverse_model(Py_ssize_t n, const double* a, const double* ud, const double* vd, double* ut,
                          double* vt) noexcept nogil
    void hk_inverse_only(Py_ssize_t n, const double* pu, const double* pv, hk_affine af, const double* a,
                         double* ou, double* ov, unsigned char* conv, int32_t* iters) noexcept nogil
    void hk_two_steps(Py_ssize_t n, const double* pu, const double* pv, hk_affine af, const double* a,
                      hk_certificate cc, double* ou, double* ov, unsigned char* conv, int32_t* iters) noexcept nogil


SIMD = "avx2" if hk_simd_init(True) else "baseline"  # the variant of the branch-free loops in use


def _use_simd(bint avx2):
    """For tests: the AVX2 variants if ``avx2`` and the CPU supports them, else the baseline
    ones; returns the variant now in use (also in ``SIMD``).  Not while a kernel runs."""
    global SIMD
    SIMD = "avx2" if hk_simd_init(avx2) else "baseline"
    return SIMD


cdef double chord_rate = 0.01
CHORD_RATE = chord_rate  # keep J while ‖J⁻¹‖·M·(distance from where it was taken) stays below this

cdef enum:
    N_INTRINSICS = 9  # s_u, f, u0, v0, k1, k2, k3, p1, p2 (the columns of ``full``)
    MAX_ROW = N_INTRINSICS + 7  # [J_i (≤ 9) | J_e (6) | e]


cdef enum Method:  # undistort's ``method``
    METHOD_INVERSE = 0  # eqs 21–22 only
    METHOD_EXACT = 1    # Newton from the distorted point
    METHOD_HYBRID = 2   # Newton from the inverse model's answer

METHOD = {"inverse": METHOD_INVERSE, "exact": METHOD_EXACT, "hybrid": METHOD_HYBRID}


cdef struct NewtonResult:
    double u
    double v
    bint converged
    int64_t iterations


cdef struct Distorted:  # eqs 4–5 at one point
    double r2       # |x|²
    double radial   # k1 r² + k2 r⁴ + k3 r⁶
    double u        # distorted ũ'
    double v        # distorted ṽ'


cdef struct CameraPointJacobian:  # d(u, v)/d(x, y, z) of the camera point
    double du_dx
    double du_dy
    double du_dz
    double dv_dx
    double dv_dy
    double dv_dz


# ---------------------------------------------------------------------------- step 4


def inverse_model(const double[::1] a, const double[::1] ud, const double[::1] vd, double[::1] ut, double[::1] vt):
    """Eqs 21–22 over flat arrays: distorted (ud, vd) → corrected (ut, vt), mm, in place."""
    cdef Py_ssize_t n = ud.shape[0]
    if a.shape[0] < 8 or vd.shape[0] < n or ut.shape[0] < n or vt.shape[0] < n:
        raise ValueError("inverse_model: a needs 8 coefficients, vd, ut and vt at least as many points as ud")
    if n == 0:
        return
    with nogil:
        hk_inverse_model(n, &a[0], &ud[0], &vd[0], &ut[0], &vt[0])


cdef NewtonResult _newton(double bu, double bv, double xu, double xv, const double* c, const double* mb,
                          double s_max, double tol_px, int64_t max_iter, double r_fold2) noexcept nogil:
    """Newton from (xu, xv) to F(x) = (bu, bv) until certified (:func:`undistort`)."""
    cdef double k1 = c[0], k2 = c[1], k3 = c[2], p1 = c[3], p2 = c[4]
    cdef double m00 = 0.0, m01 = 0.0, m11 = 0.0, jn = 0.0, d = 0.0
    cdef double x2, y2, xy, r2, rad, ru, rv, g, j00, j11, j01, det, idet, am00, am11
    cdef double du, dv, nu, nv, step, rb, s, q
    cdef bint have_j = False, ok = False, short
    cdef int64_t it = 0
    cdef int halvings
    cdef NewtonResult res
    while it < max_iter and not ok:
        it += 1
        x2 = xu * xu
        y2 = xv * xv
        xy = xu * xv
        r2 = x2 + y2
        rad = r2 * (k1 + r2 * (k2 + r2 * k3))
        ru = xu * (1.0 + rad) + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - bu
        rv = xv * (1.0 + rad) + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - bv
        if not have_j:  # J of eqs 4–5 at x (symmetric), inverted
            g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)
            j00 = 1.0 + rad + g * x2 + 2.0 * p1 * xv + 6.0 * p2 * xu
            j11 = 1.0 + rad + g * y2 + 6.0 * p1 * xv + 2.0 * p2 * xu
            j01 = g * xy + 2.0 * p1 * xu + 2.0 * p2 * xv
            det = j00 * j11 - j01 * j01
            if not det > 0.0:
                break
            idet = 1.0 / det
            m00 = j11 * idet
            m11 = j00 * idet
            m01 = -j01 * idet
            am00 = fabs(m00)
            am11 = fabs(m11)
            jn = (am11 if am11 > am00 else am00) + fabs(m01)  # numba's max(|m00|, |m11|)
            d = 0.0
        du = m00 * ru + m01 * rv
        dv = m01 * ru + m11 * rv
        nu = xu - du
        nv = xv - dv
        short = nu * nu + nv * nv > r_fold2
        if short:  # halve the step until it stays inside the fold (the old iterate is)
            for halvings in range(60):
                du *= 0.5
                dv *= 0.5
                nu = xu - du
                nv = xv - dv
                if nu * nu + nv * nv <= r_fold2:
                    break
        step = sqrt(du * du + dv * dv)
        if not isfinite(step):
            break
        rb = sqrt(r2) + d + 1.05 * step
        s = rb * rb
        q = jn * (rb * (mb[0] + s * (mb[1] + s * mb[2])) + mb[3])
        ok = not short and q * (d + 0.525 * step) <= 0.045 and (
            s_max * 1.05 * q * (d + 0.525 * step) * step <= tol_px)
        xu = nu
        xv = nv
        d += step
        have_j = q * (d + step) <= chord_rate
    res.u = xu
    res.v = xv
    res.converged = ok and isfinite(xu) and isfinite(xv) and xu * xu + xv * xv <= r_fold2
    res.iterations = it
    return res


def undistort(const double[::1] pu, const double[::1] pv, const double[::1] affine, int64_t method,
              const double[::1] a, const double[::1] c, const double[::1] mb, double s_max, double tol_px,
              int64_t max_iter, double r_fold2, double[::1] ou, double[::1] ov, unsigned char[::1] conv,
              int32_t[::1] iters):
    """Distorted → corrected points, each on its own (its answer does not depend on the
    others); ``method`` (:data:`METHOD`) 0 inverse model (eqs 21–22), 1 Newton from the
    distorted point, 2 Newton from the inverse model's answer.

    ``affine`` (s_u, o_u, s_v, o_v): the inputs are (pu, pv) = (s_u·ũ' + o_u, s_v·ṽ' + o_v)
    and the outputs (ou, ov) = (s_u·ũ + o_u, s_v·ṽ + o_v), (ũ, ṽ) in mm: pixels with eqs 22
    and 3, or mm with (1, 0, 1, 0).  ``c``: k1, k2, k3, p1, p2; ``mb``: :func:`bound_coeffs`.
    ``conv`` (bool) and ``iters`` (int32): each point's certificate and Newton iterations.

    Newton on F(x) = target, F of eqs 4–5: δ = J₀⁻¹·(F(x) − target), x₁ = x − δ, with J₀
    the Jacobian at the last anchor iterate, at distance d from x; it is re-evaluated (a
    full step, d = 0) unless the last steps predict a contraction ≤ ``CHORD_RATE`` with
    J₀ kept (a chord step).  With x* the root and M the bound on F'' over radius
    |x| + d + 1.05·|δ|: x₁ − x* = J₀⁻¹·(J₀ − J̄)(x − x*) with |J₀ − J̄| ≤ M·(d + |x − x*|/2),
    and |x − x*| ≤ 1.05·|δ| while ‖J₀⁻¹‖·M·(d + 0.525·|δ|) ≤ 0.045, so |x₁ − x*| ≤
    1.05·‖J₀⁻¹‖·M·(d + 0.525·|δ|)·|δ| (mm; ‖J₀⁻¹‖ by Gershgorin).  A point is converged
    once that bound, in pixels (× s_max), is at most ``tol_px``.  It fails (NaN) where J's
    determinant is not positive (the model folds over), a step is not finite, it runs out
    of iterations, or it ends beyond the radial fold (|x|² > r_fold2); a step that would
    cross the fold is halved until it does not and certifies nothing.

    Methods 0 and 2 run branch-free SIMD loops first (``hk_inverse_only``: the inverse
    model only; ``hk_two_steps``: from its answer, a Newton and a chord step, each certified
    as here; both in _undistort_simd.h); method 2 then runs this Newton, from the start, for
    the points that ``hk_two_steps`` did not certify (none on Table 1's camera, 0.4 % with
    k1 at 3×, benchmarks/undistort.py).
    A zero s_u or s_v raises ZeroDivisionError.
    """
    cdef double su = affine[0], cu = affine[1], sv = affine[2], cv = affine[3]
    cdef hk_affine af = hk_affine(su=su, cu=cu, sv=sv, cv=cv)
    cdef hk_certificate cc
    cdef hk_inverse at
    cdef Py_ssize_t i, n = pu.shape[0]
    cdef double isu, isv, bu, bv
    cdef hk_point x
    cdef NewtonResult r
    if su == 0.0 or sv == 0.0:
        raise ZeroDivisionError("float division by zero")
    if a.shape[0] < 8 or c.shape[0] < 5 or mb.shape[0] < 4 or pv.shape[0] < n or ou.shape[0] < n or (
            ov.shape[0] < n or conv.shape[0] < n or iters.shape[0] < n):
        raise ValueError("undistort: a needs 8 coefficients, c 5, mb 4, and every array as many points as pu")
    if n == 0:
        return
    at = hk_inverse_coeffs(&a[0])
    cc = hk_certificate(k1=c[0], k2=c[1], k3=c[2], p1=c[3], p2=c[4], mb0=mb[0], mb1=mb[1], mb2=mb[2], mb3=mb[3],
                        s_max=s_max, tol_px=tol_px, r_fold2=r_fold2)
    with nogil:
        if method == METHOD_INVERSE:
            hk_inverse_only(n, &pu[0], &pv[0], af, &a[0], &ou[0], &ov[0], &conv[0], &iters[0])
        else:
            if method == METHOD_HYBRID and max_iter >= 2:
                hk_two_steps(n, &pu[0], &pv[0], af, &a[0], cc, &ou[0], &ov[0], &conv[0], &iters[0])
            else:
                for i in range(n):
                    conv[i] = False
            isu = 1.0 / su
            isv = 1.0 / sv
            for i in range(n):
                if conv[i]:
                    continue
                bu = (pu[i] - cu) * isu
                bv = (pv[i] - cv) * isv
                x.u = bu
                x.v = bv
                if method == METHOD_HYBRID:
                    x = hk_inverse_point(at, bu, bv)
                    if not (isfinite(x.u) and isfinite(x.v)) or x.u * x.u + x.v * x.v > r_fold2:
                        x.u = bu  # start from the distorted point instead
                        x.v = bv
                r = _newton(bu, bv, x.u, x.v, &c[0], &mb[0], s_max, tol_px, max_iter, r_fold2)
                if r.converged:
                    ou[i] = su * r.u + cu
                    ov[i] = sv * r.v + cv
                    conv[i] = True
                else:
                    ou[i] = NAN
                    ov[i] = NAN
                    conv[i] = False
                iters[i] = <int32_t>r.iterations


# ---------------------------------------------------------------------------- step 2


cdef inline Distorted _distort_point(double ut, double vt, double k1, double k2, double k3, double p1,
                                     double p2) noexcept nogil:
    """Eqs 4–5 at one point."""
    cdef Distorted o
    o.r2 = ut * ut + vt * vt
    o.radial = o.r2 * (k1 + o.r2 * (k2 + o.r2 * k3))
    o.u = ut * (1.0 + o.radial) + 2.0 * p1 * ut * vt + p2 * (o.r2 + 2.0 * ut * ut)
    o.v = vt * (1.0 + o.radial) + p1 * (o.r2 + 2.0 * vt * vt) + 2.0 * p2 * ut * vt
    return o


def remap_table(double c_u, double a_u, double c_v, double a_v, double k1, double k2, double k3, double p1,
                double p2, double scale_u, double u0, double scale_v, double v0, float[:, ::1] map_x,
                float[:, ::1] map_y):
    """Image correction tables (``model.remap``): each output pixel (column j, row i) → its
    corrected metric point ((j − c_u)/a_u, (i − c_v)/a_v) → eqs 4–5 → eq 6's affine part,
    into the float32 tables ``map_x``, ``map_y`` (height, width).  A zero a_u or a_v raises
    ZeroDivisionError."""
    cdef Py_ssize_t h = map_x.shape[0], w = map_x.shape[1], i, j
    cdef double ut, vt
    cdef Distorted p
    if (h > 0 and a_v == 0.0) or (h > 0 and w > 0 and a_u == 0.0):
        raise ZeroDivisionError("float division by zero")
    with nogil:
        for i in range(h):
            vt = (<double>i - c_v) / a_v
            for j in range(w):
                ut = (<double>j - c_u) / a_u
                p = _distort_point(ut, vt, k1, k2, k3, p1, p2)
                map_x[i, j] = <float>(scale_u * p.u + u0)
                map_y[i, j] = <float>(scale_v * p.v + v0)


cdef inline CameraPointJacobian _point_jacobian(double* full, double ut, double vt, double xz, double yz, double iz,
                                                double r2, double radial, double ud, double f, double k1, double k2,
                                                double k3, double p1, double p2, double su, double sv,
                                                double Du) noexcept nogil:
    """At one point: ``full`` (2, 9), row-major, ← d(u, v)/d(all intrinsics) (its u0, v0
    entries set once by the caller); returns d(u, v)/d(x, y, z) of the camera point,
    diag(su, sv)·J_d·d(ũ, ṽ)/d(x, y, z)."""
    cdef double g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)
    cdef double d00 = 1.0 + radial + g * ut * ut + 2.0 * p1 * vt + 6.0 * p2 * ut
    cdef double d01 = g * ut * vt + 2.0 * p1 * ut + 2.0 * p2 * vt
    cdef double d11 = 1.0 + radial + g * vt * vt + 6.0 * p1 * vt + 2.0 * p2 * ut
    cdef double* f0 = full
    cdef double* f1 = full + N_INTRINSICS
    cdef double r4, uv2, fz
    cdef CameraPointJacobian cj
    f0[0] = Du * ud
    f0[1] = su * (d00 * xz + d01 * yz)
    f1[1] = sv * (d01 * xz + d11 * yz)
    r4 = r2 * r2
    uv2 = 2.0 * ut * vt
    f0[4] = su * ut * r2
    f1[4] = sv * vt * r2
    f0[5] = su * ut * r4
    f1[5] = sv * vt * r4
    f0[6] = su * ut * (r4 * r2)
    f1[6] = sv * vt * (r4 * r2)
    f0[7] = su * uv2
    f1[7] = sv * (r2 + 2.0 * vt * vt)
    f0[8] = su * (r2 + 2.0 * ut * ut)
    f1[8] = sv * uv2
    fz = f * iz
    cj.du_dx = su * d00 * fz
    cj.du_dy = su * d01 * fz
    cj.du_dz = -su * (d00 * ut + d01 * vt) * iz
    cj.dv_dx = sv * d01 * fz
    cj.dv_dy = sv * d11 * fz
    cj.dv_dz = -sv * (d01 * ut + d11 * vt) * iz
    return cj


cdef inline void _full_init(double* full) noexcept nogil:
    """d(u, v)/d(intrinsics) before the first point: zeros, with du/du0 = dv/dv0 = 1."""
    cdef int i
    for i in range(2 * N_INTRINSICS):
        full[i] = 0.0
    full[2] = 1.0
    full[N_INTRINSICS + 3] = 1.0


def projection(const double[:, ::1] X, const int64_t[:] view_of, const double[:, :] R, const double[:, :] Jl,
               const double[:, :] T, const double[::1] params, double Du, double Dv, const int64_t[:] free_idx,
               bint want_jac, double[:, ::1] pred, double[:, :, ::1] j_i, double[:, :, ::1] j_e, double[::1] z):
    """Eqs 1–6 at every point, and the Jacobian wrt the free intrinsics and the point's pose.

    ``R``, ``Jl`` (V, 9): each view's rotation matrix and left Jacobian of SO(3), row-major;
    ``T`` (V, 3); ``free_idx``: the intrinsic columns of ``j_i`` (M, 2, m). Fills ``pred``
    (M, 2), ``z`` (M,) and, with ``want_jac``, ``j_i`` and ``j_e`` (M, 2, 6), as
    :func:`heikkila_cli.model.camera.batched_projection` documents.
    """
    cdef double s_u = params[0], f = params[1], u0 = params[2], v0 = params[3], k1 = params[4]
    cdef double k2 = params[5], k3 = params[6], p1 = params[7], p2 = params[8]
    cdef double su = Du * s_u, sv = Dv
    cdef double full[2 * N_INTRINSICS]
    cdef Py_ssize_t n, k, c, i, m = free_idx.shape[0]
    cdef double X0, X1, X2, rx0, rx1, rx2, zz, iz, xz, yz, ut, vt, a0, a1, a2, e0, e1, e2
    cdef Distorted dp
    cdef CameraPointJacobian cj
    _full_init(full)
    with nogil:
        for n in range(X.shape[0]):
            k = view_of[n]
            X0 = X[n, 0]
            X1 = X[n, 1]
            X2 = X[n, 2]
            rx0 = R[k, 0] * X0 + R[k, 1] * X1 + R[k, 2] * X2
            rx1 = R[k, 3] * X0 + R[k, 4] * X1 + R[k, 5] * X2
            rx2 = R[k, 6] * X0 + R[k, 7] * X1 + R[k, 8] * X2
            zz = rx2 + T[k, 2]
            iz = 1.0 / zz
            xz = (rx0 + T[k, 0]) * iz
            yz = (rx1 + T[k, 1]) * iz
            ut = f * xz
            vt = f * yz
            dp = _distort_point(ut, vt, k1, k2, k3, p1, p2)
            pred[n, 0] = su * dp.u + u0
            pred[n, 1] = sv * dp.v + v0
            z[n] = zz
            if not want_jac:
                continue
            cj = _point_jacobian(full, ut, vt, xz, yz, iz, dp.r2, dp.radial, dp.u, f, k1, k2, k3, p1, p2, su, sv, Du)
            for c in range(m):
                j_i[n, 0, c] = full[free_idx[c]]
                j_i[n, 1, c] = full[N_INTRINSICS + free_idx[c]]
            # ∂(R·X)/∂w_i = (J_l·e_i) × (R·X)
            for i in range(3):
                a0 = Jl[k, i]
                a1 = Jl[k, 3 + i]
                a2 = Jl[k, 6 + i]
                e0 = a1 * rx2 - a2 * rx1
                e1 = a2 * rx0 - a0 * rx2
                e2 = a0 * rx1 - a1 * rx0
                j_e[n, 0, i] = cj.du_dx * e0 + cj.du_dy * e1 + cj.du_dz * e2
                j_e[n, 1, i] = cj.dv_dx * e0 + cj.dv_dy * e1 + cj.dv_dz * e2
            j_e[n, 0, 3] = cj.du_dx
            j_e[n, 0, 4] = cj.du_dy
            j_e[n, 0, 5] = cj.du_dz
            j_e[n, 1, 3] = cj.dv_dx
            j_e[n, 1, 4] = cj.dv_dy
            j_e[n, 1, 5] = cj.dv_dz


# BLAS dgemm of scipy.linalg.cython_blas (the one numba's np.dot calls), looked up on first use
ctypedef void (*dgemm_t)(char* transa, char* transb, int* m, int* n, int* k, double* alpha, double* a,
                         int* lda, double* b, int* ldb, double* beta, double* c, int* ldc) noexcept nogil
cdef dgemm_t _dgemm = NULL


cdef dgemm_t _get_dgemm() except NULL:
    global _dgemm
    if _dgemm == NULL:
        from scipy.linalg import cython_blas

        capsule = cython_blas.__pyx_capi__["dgemm"]
        _dgemm = <dgemm_t>PyCapsule_GetPointer(capsule, PyCapsule_GetName(capsule))
    return _dgemm


def normal_blocks(const double[:, :] e, const double[:, :, :] j_i, const double[:, :, :] j_e,
                  const int64_t[::1] starts, double[:, :] A, double[:, :, :] B, double[:, :, :] C, double[:] g_i,
                  double[:, :] g_e):
    """Blocks of JᵀJ and Jᵀe, view by view (points ``starts[v]`` … ``starts[v + 1]``): the
    Gram matrix of [J_i J_e e] of each view (one BLAS product, dgemm as numba's np.dot
    called it), A (m, m) and g_i (m,) summed over the views in order, B (V, m, 6),
    C (V, 6, 6), g_e (V, 6).  A and g_i start at zero."""
    cdef dgemm_t dgemm = _get_dgemm()
    cdef Py_ssize_t m = j_i.shape[2], w = m + 7, n_max = 0, v, n, q, r, a, b, rows
    cdef Py_ssize_t V = starts.shape[0] - 1
    cdef double* blk
    cdef double* G
    cdef char transa = b'n', transb = b't'
    cdef int gm, gn, gk, lda, ldb, ldc
    cdef double alpha = 1.0, beta = 0.0
    for v in range(V):
        if starts[v + 1] - starts[v] > n_max:
            n_max = starts[v + 1] - starts[v]
    blk = <double*>malloc(max(2 * n_max * w, 1) * sizeof(double))
    G = <double*>malloc(w * w * sizeof(double))
    if blk == NULL or G == NULL:
        free(blk)
        free(G)
        raise MemoryError()
    with nogil:
        for v in range(V):
            rows = 2 * (starts[v + 1] - starts[v])
            for n in range(starts[v], starts[v + 1]):
                q = 2 * (n - starts[v])
                for r in range(2):
                    for a in range(m):
                        blk[(q + r) * w + a] = j_i[n, r, a]
                    for a in range(6):
                        blk[(q + r) * w + m + a] = j_e[n, r, a]
                    blk[(q + r) * w + m + 6] = e[n, r]
            if rows == 0:  # numba's np.dot of an empty product: zeros
                memset(G, 0, w * w * sizeof(double))
            else:  # G = blk[:rows]ᵀ·blk[:rows], the arguments numba passed (C-order blk as column-major blkᵀ)
                gm = <int>w
                gn = <int>w
                gk = <int>rows
                lda = <int>w
                ldb = <int>w
                ldc = <int>w
                dgemm(&transa, &transb, &gm, &gn, &gk, &alpha, blk, &lda, blk, &ldb, &beta, G, &ldc)
            for a in range(m):
                for b in range(m):
                    A[a, b] += G[a * w + b]
            for a in range(m):
                g_i[a] += G[a * w + m + 6]
            for a in range(m):
                for b in range(6):
                    B[v, a, b] = G[a * w + m + b]
            for a in range(6):
                for b in range(6):
                    C[v, a, b] = G[(m + a) * w + m + b]
            for a in range(6):
                g_e[v, a] = G[(m + a) * w + m + 6]
    free(blk)
    free(G)


cdef inline void _rotation(double w0, double w1, double w2, double* R, double* Jl) noexcept nogil:
    """Rodrigues' rotation matrix R and the left Jacobian Jl of SO(3) of w, row-major (9,),
    with the series of :func:`heikkila_cli.model.rotation.matrices_from_rvecs` and
    :func:`~heikkila_cli.model.rotation.left_jacobians` at small angles."""
    cdef double t2 = w0 * w0 + w1 * w1 + w2 * w2
    cdef double t = sqrt(t2)
    cdef double a, b, c, d, eye
    cdef double k[9]
    cdef double ww[9]
    cdef int i
    if t < 1e-8:
        a = 1.0
        b = 0.5
    else:
        a = sin(t) / t
        b = (1.0 - cos(t)) / t2
    if t < 1e-5:
        c = 0.5 - t2 / 24.0
        d = 1.0 / 6.0 - t2 / 120.0
    else:
        c = (1.0 - cos(t)) / t2
        d = (t - sin(t)) / (t2 * t)
    # [w]× and [w]×² (symmetric: w wᵀ − |w|² I)
    k[0] = 0.0; k[1] = -w2; k[2] = w1
    k[3] = w2; k[4] = 0.0; k[5] = -w0
    k[6] = -w1; k[7] = w0; k[8] = 0.0
    ww[0] = w0 * w0 - t2; ww[1] = w0 * w1; ww[2] = w0 * w2
    ww[3] = w1 * w0; ww[4] = w1 * w1 - t2; ww[5] = w1 * w2
    ww[6] = w2 * w0; ww[7] = w2 * w1; ww[8] = w2 * w2 - t2
    for i in range(9):
        eye = 1.0 if i % 4 == 0 else 0.0
        R[i] = eye + a * k[i] + b * ww[i]
        Jl[i] = eye + c * k[i] + d * ww[i]


def lm_blocks(const double[:, ::1] X, const double[:, ::1] obs, const int64_t[::1] starts, const double[:, :] P,
              const double[::1] params, double Du, double Dv, const int64_t[::1] free_idx, bint want_jac,
              double[:, ::1] e, double[:, :, ::1] A, double[:, :, ::1] B, double[:, :, ::1] C, double[:, ::1] g_i,
              double[:, ::1] g_e):
    """Residuals e = model − observed (M, 2) of eqs 1–6 at the poses P (V, 6: rvec, t) and,
    with ``want_jac``, the blocks of JᵀJ and Jᵀe for Levenberg–Marquardt without storing J:
    per view (points ``starts[v]`` … ``starts[v + 1]``) the Gram matrix of the rows
    [J_i J_e e] is summed point by point, and A (V, m, m), B (V, m, 6), C (V, 6, 6),
    g_i (V, m), g_e (V, 6) are each view's parts (:func:`view_sums` adds A and g_i over the
    views). ``starts`` index X, obs and e; P and the blocks are the views' own rows, so a
    range of views is a slice of each (one thread a range; the GIL is released). Returns
    the smallest depth z (a point behind the camera makes it ≤ 0)."""
    cdef double s_u = params[0], f = params[1], u0 = params[2], v0 = params[3], k1 = params[4]
    cdef double k2 = params[5], k3 = params[6], p1 = params[7], p2 = params[8]
    cdef double su = Du * s_u, sv = Dv
    cdef Py_ssize_t m = free_idx.shape[0], w = m + 7, V = starts.shape[0] - 1
    cdef double full[2 * N_INTRINSICS]
    cdef double row0[MAX_ROW]
    cdef double row1[MAX_ROW]
    cdef double G[MAX_ROW][MAX_ROW]
    cdef double R[9]
    cdef double Jl[9]
    cdef double z_min = INFINITY
    cdef double t0, t1, t2, X0, X1, X2, rx0, rx1, rx2, zz, iz, xz, yz, ut, vt, e0, e1, a0, a1, a2
    cdef double q0, q1, q2, ra0, ra1
    cdef Py_ssize_t v, n, c, i, a, b
    cdef Distorted dp
    cdef CameraPointJacobian cj
    if m > N_INTRINSICS:
        raise ValueError(f"at most {N_INTRINSICS} free intrinsics, got {m}")
    if V > 0 and not (0 <= starts[0] and starts[V] <= min(X.shape[0], obs.shape[0], e.shape[0]) and P.shape[0] >= V):
        raise ValueError("starts beyond the points, or fewer poses than views")
    if want_jac and not (min(A.shape[0], B.shape[0], C.shape[0], g_i.shape[0], g_e.shape[0]) >= V
                         and A.shape[1] == A.shape[2] == B.shape[1] == g_i.shape[1] == m):
        raise ValueError("block arrays too small for the views")
    _full_init(full)
    with nogil:
        for v in range(V):
            _rotation(P[v, 0], P[v, 1], P[v, 2], R, Jl)
            t0 = P[v, 3]
            t1 = P[v, 4]
            t2 = P[v, 5]
            if want_jac:
                for a in range(w):
                    for b in range(w):
                        G[a][b] = 0.0
            for n in range(starts[v], starts[v + 1]):
                X0 = X[n, 0]
                X1 = X[n, 1]
                X2 = X[n, 2]
                rx0 = R[0] * X0 + R[1] * X1 + R[2] * X2
                rx1 = R[3] * X0 + R[4] * X1 + R[5] * X2
                rx2 = R[6] * X0 + R[7] * X1 + R[8] * X2
                zz = rx2 + t2
                z_min = zz if zz < z_min else z_min  # numba's min(z_min, zz)
                iz = 1.0 / zz
                xz = (rx0 + t0) * iz
                yz = (rx1 + t1) * iz
                ut = f * xz
                vt = f * yz
                dp = _distort_point(ut, vt, k1, k2, k3, p1, p2)
                e0 = su * dp.u + u0 - obs[n, 0]
                e1 = sv * dp.v + v0 - obs[n, 1]
                e[n, 0] = e0
                e[n, 1] = e1
                if not want_jac:
                    continue
                cj = _point_jacobian(full, ut, vt, xz, yz, iz, dp.r2, dp.radial, dp.u, f, k1, k2, k3, p1, p2,
                                     su, sv, Du)
                for c in range(m):
                    row0[c] = full[free_idx[c]]
                    row1[c] = full[N_INTRINSICS + free_idx[c]]
                for i in range(3):
                    a0 = Jl[i]
                    a1 = Jl[3 + i]
                    a2 = Jl[6 + i]
                    q0 = a1 * rx2 - a2 * rx1
                    q1 = a2 * rx0 - a0 * rx2
                    q2 = a0 * rx1 - a1 * rx0
                    row0[m + i] = cj.du_dx * q0 + cj.du_dy * q1 + cj.du_dz * q2
                    row1[m + i] = cj.dv_dx * q0 + cj.dv_dy * q1 + cj.dv_dz * q2
                row0[m + 3] = cj.du_dx
                row0[m + 4] = cj.du_dy
                row0[m + 5] = cj.du_dz
                row0[m + 6] = e0
                row1[m + 3] = cj.dv_dx
                row1[m + 4] = cj.dv_dy
                row1[m + 5] = cj.dv_dz
                row1[m + 6] = e1
                for a in range(w):
                    ra0 = row0[a]
                    ra1 = row1[a]
                    for b in range(a, w):
                        G[a][b] += ra0 * row0[b] + ra1 * row1[b]
            if not want_jac:
                continue
            for a in range(w):
                for b in range(a):
                    G[a][b] = G[b][a]
            for a in range(m):
                for b in range(m):
                    A[v, a, b] = G[a][b]
                g_i[v, a] = G[a][w - 1]
                for b in range(6):
                    B[v, a, b] = G[a][m + b]
            for a in range(6):
                for b in range(6):
                    C[v, a, b] = G[m + a][m + b]
                g_e[v, a] = G[m + a][w - 1]
    return z_min


def view_sums(const double[:, :, :] Av, const double[:, :] gv, double[:, :] A, double[:] g_i):
    """A = Σ_v Av[v], g_i = Σ_v gv[v], added in view order from zero."""
    cdef Py_ssize_t m = A.shape[0], v, a, b
    with nogil:
        for a in range(m):
            g_i[a] = 0.0
            for b in range(m):
                A[a, b] = 0.0
        for v in range(Av.shape[0]):
            for a in range(m):
                for b in range(m):
                    A[a, b] += Av[v, a, b]
                g_i[a] += gv[v, a]


def schur_step(const double[:, :] A, const double[:, :, :] B, const double[:, :, :] C, const double[:] g_i,
               const double[:, :] g_e, double lam, const double[:] d_i, const double[:, :] d_e, double[:, :] S,
               double[:] rhs, double[:, :, :] CinvBt, double[:, :] Cinv_g):
    """The damped Gauss–Newton step through the Schur complement on the intrinsics, the
    per-view part: with C_v' = C_v + λ·diag(d_e[v]) (Cholesky, in place of an inverse),
    S = A + λ·diag(d_i) − Σ_v B_v·C_v'⁻¹·B_vᵀ and rhs = −g_i + Σ_v B_v·C_v'⁻¹·g_e[v], summed
    in view order, and C_v'⁻¹·B_vᵀ, C_v'⁻¹·g_e[v] kept for the back substitution
    (:func:`schur_back`). Returns False when a C_v' is not positive definite."""
    cdef bint ok
    with nogil:
        ok = _schur_step(A, B, C, g_i, g_e, lam, d_i, d_e, S, rhs, CinvBt, Cinv_g)
    return ok


cdef bint _schur_step(const double[:, :] A, const double[:, :, :] B, const double[:, :, :] C, const double[:] g_i,
                      const double[:, :] g_e, double lam, const double[:] d_i, const double[:, :] d_e,
                      double[:, :] S, double[:] rhs, double[:, :, :] CinvBt, double[:, :] Cinv_g) noexcept nogil:
    cdef Py_ssize_t m = A.shape[0], V = C.shape[0], a, b, v, i, j, k, c
    cdef double L[6][6]
    cdef double y[6]
    cdef double s
    for a in range(m):
        for b in range(m):
            S[a, b] = A[a, b]
        S[a, a] += lam * d_i[a]
        rhs[a] = -g_i[a]
    for v in range(V):
        # Cholesky of C_v'
        for i in range(6):
            for j in range(i + 1):
                s = C[v, i, j] + (lam * d_e[v, i] if i == j else 0.0)
                for k in range(j):
                    s -= L[i][k] * L[j][k]
                if i == j:
                    if not s > 0.0:
                        return False
                    L[i][i] = sqrt(s)
                else:
                    L[i][j] = s / L[j][j]
        # solve C_v' x = y for y = the columns of B_vᵀ and g_e[v]
        for c in range(m + 1):
            for i in range(6):
                s = B[v, c, i] if c < m else g_e[v, i]
                for k in range(i):
                    s -= L[i][k] * y[k]
                y[i] = s / L[i][i]
            for i in range(5, -1, -1):
                s = y[i]
                for k in range(i + 1, 6):
                    s -= L[k][i] * y[k]
                y[i] = s / L[i][i]
            for i in range(6):
                if c < m:
                    CinvBt[v, i, c] = y[i]
                else:
                    Cinv_g[v, i] = y[i]
        for a in range(m):
            for b in range(m):
                s = 0.0
                for i in range(6):
                    s += B[v, a, i] * CinvBt[v, i, b]
                S[a, b] -= s
            s = 0.0
            for i in range(6):
                s += B[v, a, i] * Cinv_g[v, i]
            rhs[a] += s
    return True


def schur_back(const double[:, :, :] CinvBt, const double[:, :] Cinv_g, const double[:] di, double[:, :] de):
    """δ_e[v] = −C_v'⁻¹·g_e[v] − C_v'⁻¹·B_vᵀ·δ_i (after :func:`schur_step`)."""
    cdef Py_ssize_t m = di.shape[0], v, i, c
    cdef double s
    with nogil:
        for v in range(Cinv_g.shape[0]):
            for i in range(6):
                s = -Cinv_g[v, i]
                for c in range(m):
                    s -= CinvBt[v, i, c] * di[c]
                de[v, i] = s

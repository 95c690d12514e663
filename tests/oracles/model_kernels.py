"""Reference for heikkila_cli/model/_kernels.pyx: the numba kernels of model/kernels.py
(commit 13e4b07) run as plain Python, without the decorator (the original algorithm, slow:
small cases only).  The operands are numpy scalars, so a float division by zero gives
±inf/NaN (with a warning) as in the compiled code, where numba raised ZeroDivisionError;
normal_blocks' np.dot is numpy's BLAS, not the dgemm of scipy.linalg.cython_blas that numba
and the compiled code call (the same sums, possibly in another order).
"""

from __future__ import annotations

import math

import numpy as np

CHORD_RATE = 0.01  # keep J while ‖J⁻¹‖·M·(distance from where it was taken) stays below this


# ---------------------------------------------------------------------------- step 4


def inverse_model(a, ud, vd, ut, vt):
    """Eqs 21–22 over flat arrays: distorted (ud, vd) → corrected (ut, vt), mm, in place."""
    at = (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7])
    for i in range(ud.size):
        ut[i], vt[i] = _inverse_point(at, ud[i], vd[i])


def bound_coeffs(k1, k2, k3, p1, p2):
    """(b0, b1, b2, b3) with M(r) = r·(b0 + r²·(b1 + r²·b2)) + b3, the bound of
    :func:`heikkila_cli.model.inverse.second_derivative_bound`: 6|h'|·r + 4|h''|·r³ + 8(|p1| +
    |p2|) with |h'| ≤ |k1| + 2|k2|r² + 3|k3|r⁴ and |h''| ≤ 2|k2| + 6|k3|r²."""
    return np.array([6.0 * abs(k1), 20.0 * abs(k2), 42.0 * abs(k3), 8.0 * (abs(p1) + abs(p2))])


def _inverse_point(a, x, y):
    """Eqs 21–22 at one point, ``a`` the tuple a1…a8 (a division by G = 0 gives ±inf/NaN,
    as numpy's, not an exception: the loops calling this compile to SIMD code)."""
    r2 = x * x + y * y
    ig = np.divide(1.0, (a[4] * r2 + a[5] * x + a[6] * y + a[7]) * r2 + 1.0)
    rad = (a[1] * r2 + a[0]) * r2 + 1.0
    return ((x * rad + a[3] * (r2 + 2.0 * x * x) + 2.0 * a[2] * x * y) * ig,
            (y * rad + a[2] * (r2 + 2.0 * y * y) + 2.0 * a[3] * x * y) * ig)


def _newton(bu, bv, xu, xv, c, mb, s_max, tol_px, max_iter, r_fold2):
    """Newton from (xu, xv) to F(x) = (bu, bv) until certified: (x, converged, iterations)."""
    k1, k2, k3, p1, p2 = c[0], c[1], c[2], c[3], c[4]
    m00 = m01 = m11 = jn = d = 0.0
    have_j = False
    it = 0
    ok = False
    while it < max_iter and not ok:
        it += 1
        x2, y2, xy = xu * xu, xv * xv, xu * xv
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
            m00, m11, m01 = j11 * idet, j00 * idet, -j01 * idet
            jn = max(abs(m00), abs(m11)) + abs(m01)
            d = 0.0
        du = m00 * ru + m01 * rv
        dv = m01 * ru + m11 * rv
        nu, nv = xu - du, xv - dv
        short = nu * nu + nv * nv > r_fold2
        if short:  # halve the step until it stays inside the fold (the old iterate is)
            for _ in range(60):
                du *= 0.5
                dv *= 0.5
                nu, nv = xu - du, xv - dv
                if nu * nu + nv * nv <= r_fold2:
                    break
        step = math.sqrt(du * du + dv * dv)
        if not math.isfinite(step):
            break
        rb = math.sqrt(r2) + d + 1.05 * step
        s = rb * rb
        q = jn * (rb * (mb[0] + s * (mb[1] + s * mb[2])) + mb[3])
        ok = not short and q * (d + 0.525 * step) <= 0.045 and (
            s_max * 1.05 * q * (d + 0.525 * step) * step <= tol_px)
        xu, xv = nu, nv
        d += step
        have_j = q * (d + step) <= CHORD_RATE
    ok = ok and math.isfinite(xu) and math.isfinite(xv) and xu * xu + xv * xv <= r_fold2
    return xu, xv, ok, it


def undistort(pu, pv, affine, method, a, c, mb, s_max, tol_px, max_iter, r_fold2, ou, ov, conv, iters):
    """Distorted → corrected points, each on its own (its answer does not depend on the
    others); ``method`` 0 inverse model (eqs 21–22), 1 Newton from the distorted point, 2
    Newton from the inverse model's answer.

    ``affine`` (s_u, o_u, s_v, o_v): the inputs are (pu, pv) = (s_u·ũ' + o_u, s_v·ṽ' + o_v)
    and the outputs (ou, ov) = (s_u·ũ + o_u, s_v·ṽ + o_v), (ũ, ṽ) in mm: pixels with eqs 22
    and 3, or mm with (1, 0, 1, 0).  ``c``: k1, k2, k3, p1, p2; ``mb``: :func:`bound_coeffs`.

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

    Methods 0 and 2 run branch-free loops first (:func:`_inverse_only`, :func:`_two_steps`),
    which compile to SIMD code; method 2 then runs this Newton, from the start, for the
    points that :func:`_two_steps` did not certify (none on Table 1's camera, 0.4 % with k1 at
    3×, benchmarks/undistort.py).
    """
    su, cu, sv, cv = affine[0], affine[1], affine[2], affine[3]
    at = (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7])
    if method == 0:
        _inverse_only(pu, pv, affine, at, ou, ov, conv, iters)
        return
    if method == 2 and max_iter >= 2:
        _two_steps(pu, pv, affine, at, c, mb, s_max, tol_px, r_fold2, ou, ov, conv, iters)
    else:
        conv[:] = False
    isu, isv = 1.0 / su, 1.0 / sv
    for i in range(pu.size):
        if conv[i]:
            continue
        bu, bv = (pu[i] - cu) * isu, (pv[i] - cv) * isv
        xu, xv = bu, bv
        if method == 2:
            xu, xv = _inverse_point(at, bu, bv)
            if not (math.isfinite(xu) and math.isfinite(xv)) or xu * xu + xv * xv > r_fold2:
                xu, xv = bu, bv  # start from the distorted point instead
        xu, xv, ok, it = _newton(bu, bv, xu, xv, c, mb, s_max, tol_px, max_iter, r_fold2)
        ou[i], ov[i], conv[i], iters[i] = (su * xu + cu, sv * xv + cv, True, it) if ok else (np.nan, np.nan, False, it)


def _inverse_only(pu, pv, affine, at, ou, ov, conv, iters):
    """:func:`undistort`'s method 0: eqs 21–22, NaN where not finite."""
    su, cu, sv, cv = affine[0], affine[1], affine[2], affine[3]
    isu, isv = 1.0 / su, 1.0 / sv
    for i in range(pu.size):
        xu, xv = _inverse_point(at, (pu[i] - cu) * isu, (pv[i] - cv) * isv)
        finite = (abs(xu) < np.inf) & (abs(xv) < np.inf)
        ou[i] = su * xu + cu if finite else np.nan
        ov[i] = sv * xv + cv if finite else np.nan
        conv[i] = finite
        iters[i] = 0


def _two_steps(pu, pv, affine, at, c, mb, s_max, tol_px, r_fold2, ou, ov, conv, iters):
    """The hybrid method's common case, without branches (it compiles to SIMD code): from
    the inverse model's answer (the distorted point where it is not finite or beyond the
    fold) a Newton step, then a chord step (the same J⁻¹), each certified as in
    :func:`_newton`.  (ou, ov) ← the second iterate where it is certified (iters 2), else the
    first (iters 1); conv is False where neither is, and (ou, ov) meaningless there."""
    su, cu, sv, cv = affine[0], affine[1], affine[2], affine[3]
    isu, isv = 1.0 / su, 1.0 / sv
    k1, k2, k3, p1, p2 = c[0], c[1], c[2], c[3], c[4]
    mb0, mb1, mb2, mb3 = mb[0], mb[1], mb[2], mb[3]
    for i in range(pu.size):
        bu = (pu[i] - cu) * isu
        bv = (pv[i] - cv) * isv
        iu, iv = _inverse_point(at, bu, bv)
        good = (abs(iu) < np.inf) & (abs(iv) < np.inf) & (iu * iu + iv * iv <= r_fold2)
        xu = iu if good else bu
        xv = iv if good else bv
        # Newton step: F and J at x0 = (xu, xv)
        x2, y2, xy = xu * xu, xv * xv, xu * xv
        r2 = x2 + y2
        rad = r2 * (k1 + r2 * (k2 + r2 * k3))
        ru = xu * (1.0 + rad) + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - bu
        rv = xv * (1.0 + rad) + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - bv
        g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)
        j00 = 1.0 + rad + g * x2 + 2.0 * p1 * xv + 6.0 * p2 * xu
        j11 = 1.0 + rad + g * y2 + 6.0 * p1 * xv + 2.0 * p2 * xu
        j01 = g * xy + 2.0 * p1 * xu + 2.0 * p2 * xv
        det = j00 * j11 - j01 * j01
        idet = np.divide(1.0, det)
        m00, m11, m01 = j11 * idet, j00 * idet, -j01 * idet
        am00, am11 = abs(m00), abs(m11)
        jn = (am00 if am00 > am11 else am11) + abs(m01)
        du = m00 * ru + m01 * rv
        dv = m01 * ru + m11 * rv
        xu1, xv1 = xu - du, xv - dv
        s1 = math.sqrt(du * du + dv * dv)
        rb = math.sqrt(r2) + 1.05 * s1
        s = rb * rb
        q = jn * (rb * (mb0 + s * (mb1 + s * mb2)) + mb3)
        h = 0.525 * s1
        inside1 = (abs(xu1) < np.inf) & (abs(xv1) < np.inf) & (xu1 * xu1 + xv1 * xv1 <= r_fold2)
        ok1 = (det > 0.0) & inside1 & (s1 < np.inf) & (q * h <= 0.045) & (s_max * 1.05 * q * h * s1 <= tol_px)
        # chord step: F at x1, the same J⁻¹ (taken at distance d = s1)
        x2, y2, xy = xu1 * xu1, xv1 * xv1, xu1 * xv1
        r2 = x2 + y2
        rad = r2 * (k1 + r2 * (k2 + r2 * k3))
        ru = xu1 * (1.0 + rad) + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - bu
        rv = xv1 * (1.0 + rad) + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - bv
        du = m00 * ru + m01 * rv
        dv = m01 * ru + m11 * rv
        xu2, xv2 = xu1 - du, xv1 - dv
        s2 = math.sqrt(du * du + dv * dv)
        rb = math.sqrt(r2) + s1 + 1.05 * s2
        s = rb * rb
        q = jn * (rb * (mb0 + s * (mb1 + s * mb2)) + mb3)
        h = s1 + 0.525 * s2
        ok2 = (det > 0.0) & inside1 & (s1 < np.inf) & (abs(xu2) < np.inf) & (abs(xv2) < np.inf) & (
            xu2 * xu2 + xv2 * xv2 <= r_fold2) & (s2 < np.inf) & (
            q * h <= 0.045) & (s_max * 1.05 * q * h * s2 <= tol_px)
        ou[i] = su * (xu2 if ok2 else xu1) + cu
        ov[i] = sv * (xv2 if ok2 else xv1) + cv
        conv[i] = ok1 | ok2
        iters[i] = 2 if ok2 else 1


# ---------------------------------------------------------------------------- step 2


def _distort_point(ut, vt, k1, k2, k3, p1, p2):
    """Eqs 4–5 at one point: (r², the radial factor, distorted ũ, ṽ)."""
    r2 = ut * ut + vt * vt
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))
    ud = ut * (1.0 + radial) + 2.0 * p1 * ut * vt + p2 * (r2 + 2.0 * ut * ut)
    vd = vt * (1.0 + radial) + p1 * (r2 + 2.0 * vt * vt) + 2.0 * p2 * ut * vt
    return r2, radial, ud, vd


def remap_table(c_u, a_u, c_v, a_v, k1, k2, k3, p1, p2, scale_u, u0, scale_v, v0, map_x, map_y):
    """Image correction tables (``model.remap``): each output pixel (column j, row i) → its
    corrected metric point ((j − c_u)/a_u, (i − c_v)/a_v) → eqs 4–5 → eq 6's affine part,
    into the float32 tables ``map_x``, ``map_y`` (height, width)."""
    h, w = map_x.shape
    for i in range(h):
        vt = (i - c_v) / a_v
        for j in range(w):
            ut = (j - c_u) / a_u
            _, _, ud, vd = _distort_point(ut, vt, k1, k2, k3, p1, p2)
            map_x[i, j] = scale_u * ud + u0
            map_y[i, j] = scale_v * vd + v0


def _point_jacobian(full, ut, vt, xz, yz, iz, r2, radial, ud, f, k1, k2, k3, p1, p2, su, sv, Du):
    """At one point: ``full`` (2, 9) ← d(u, v)/d(all intrinsics) (its u0, v0 entries set
    once by the caller); returns d(u, v)/d(x, y, z) of the camera point as (c00, c01, c02,
    c10, c11, c12) = diag(su, sv)·J_d·d(ũ, ṽ)/d(x, y, z)."""
    g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)
    d00 = 1.0 + radial + g * ut * ut + 2.0 * p1 * vt + 6.0 * p2 * ut
    d01 = g * ut * vt + 2.0 * p1 * ut + 2.0 * p2 * vt
    d11 = 1.0 + radial + g * vt * vt + 6.0 * p1 * vt + 2.0 * p2 * ut
    full[0, 0] = Du * ud
    full[0, 1] = su * (d00 * xz + d01 * yz)
    full[1, 1] = sv * (d01 * xz + d11 * yz)
    r4 = r2 * r2
    uv2 = 2.0 * ut * vt
    full[0, 4], full[1, 4] = su * ut * r2, sv * vt * r2
    full[0, 5], full[1, 5] = su * ut * r4, sv * vt * r4
    full[0, 6], full[1, 6] = su * ut * (r4 * r2), sv * vt * (r4 * r2)
    full[0, 7], full[1, 7] = su * uv2, sv * (r2 + 2.0 * vt * vt)
    full[0, 8], full[1, 8] = su * (r2 + 2.0 * ut * ut), sv * uv2
    fz = f * iz
    return (su * d00 * fz, su * d01 * fz, -su * (d00 * ut + d01 * vt) * iz,
            sv * d01 * fz, sv * d11 * fz, -sv * (d01 * ut + d11 * vt) * iz)


def projection(X, view_of, R, Jl, T, params, Du, Dv, free_idx, want_jac, pred, j_i, j_e, z):
    """Eqs 1–6 at every point, and the Jacobian wrt the free intrinsics and the point's pose.

    ``R``, ``Jl`` (V, 9): each view's rotation matrix and left Jacobian of SO(3), row-major;
    ``T`` (V, 3); ``free_idx``: the intrinsic columns of ``j_i`` (M, 2, m). Fills ``pred``
    (M, 2), ``z`` (M,) and, with ``want_jac``, ``j_i`` and ``j_e`` (M, 2, 6), as
    :func:`heikkila_cli.model.camera.batched_projection` documents.
    """
    s_u, f, u0, v0, k1, k2, k3, p1, p2 = (params[0], params[1], params[2], params[3], params[4], params[5],
                                          params[6], params[7], params[8])
    su, sv = Du * s_u, Dv
    full = np.zeros((2, 9))
    full[0, 2] = 1.0
    full[1, 3] = 1.0
    for n in range(X.shape[0]):
        k = view_of[n]
        X0, X1, X2 = X[n, 0], X[n, 1], X[n, 2]
        rx0 = R[k, 0] * X0 + R[k, 1] * X1 + R[k, 2] * X2
        rx1 = R[k, 3] * X0 + R[k, 4] * X1 + R[k, 5] * X2
        rx2 = R[k, 6] * X0 + R[k, 7] * X1 + R[k, 8] * X2
        zz = rx2 + T[k, 2]
        iz = 1.0 / zz
        xz, yz = (rx0 + T[k, 0]) * iz, (rx1 + T[k, 1]) * iz
        ut, vt = f * xz, f * yz
        r2, radial, ud, vd = _distort_point(ut, vt, k1, k2, k3, p1, p2)
        pred[n, 0] = su * ud + u0
        pred[n, 1] = sv * vd + v0
        z[n] = zz
        if not want_jac:
            continue
        c00, c01, c02, c10, c11, c12 = _point_jacobian(full, ut, vt, xz, yz, iz, r2, radial, ud, f, k1, k2, k3,
                                                       p1, p2, su, sv, Du)
        for c in range(free_idx.size):
            j_i[n, 0, c] = full[0, free_idx[c]]
            j_i[n, 1, c] = full[1, free_idx[c]]
        # ∂(R·X)/∂w_i = (J_l·e_i) × (R·X)
        for i in range(3):
            a0, a1, a2 = Jl[k, i], Jl[k, 3 + i], Jl[k, 6 + i]
            e0 = a1 * rx2 - a2 * rx1
            e1 = a2 * rx0 - a0 * rx2
            e2 = a0 * rx1 - a1 * rx0
            j_e[n, 0, i] = c00 * e0 + c01 * e1 + c02 * e2
            j_e[n, 1, i] = c10 * e0 + c11 * e1 + c12 * e2
        j_e[n, 0, 3], j_e[n, 0, 4], j_e[n, 0, 5] = c00, c01, c02
        j_e[n, 1, 3], j_e[n, 1, 4], j_e[n, 1, 5] = c10, c11, c12


def normal_blocks(e, j_i, j_e, starts, A, B, C, g_i, g_e):
    """Blocks of JᵀJ and Jᵀe, view by view (points ``starts[v]`` … ``starts[v + 1]``): the
    Gram matrix of [J_i J_e e] of each view (one BLAS product), A (m, m) and g_i (m,)
    summed over the views in order, B (V, m, 6), C (V, 6, 6), g_e (V, 6).  A and g_i
    start at zero."""
    m = j_i.shape[2]
    n_max = 0
    for v in range(starts.size - 1):
        n_max = max(n_max, starts[v + 1] - starts[v])
    blk = np.empty((2 * n_max, m + 7))
    for v in range(starts.size - 1):
        rows = 2 * (starts[v + 1] - starts[v])
        for n in range(starts[v], starts[v + 1]):
            q = 2 * (n - starts[v])
            for r in range(2):
                blk[q + r, :m] = j_i[n, r]
                blk[q + r, m:m + 6] = j_e[n, r]
                blk[q + r, m + 6] = e[n, r]
        G = np.dot(blk[:rows].T, blk[:rows])
        A += G[:m, :m]
        g_i += G[:m, m + 6]
        B[v] = G[:m, m:m + 6]
        C[v] = G[m:m + 6, m:m + 6]
        g_e[v] = G[m:m + 6, m + 6]


def _rotation(w0, w1, w2, R, Jl):
    """Rodrigues' rotation matrix R and the left Jacobian Jl of SO(3) of w, row-major (9,),
    with the series of :func:`heikkila_cli.model.rotation.matrices_from_rvecs` and
    :func:`~heikkila_cli.model.rotation.left_jacobians` at small angles."""
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    t = math.sqrt(t2)
    if t < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    if t < 1e-5:
        c, d = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        c, d = (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)
    # [w]× and [w]×² (symmetric: w wᵀ − |w|² I)
    k = (0.0, -w2, w1, w2, 0.0, -w0, -w1, w0, 0.0)
    ww = (w0 * w0 - t2, w0 * w1, w0 * w2, w1 * w0, w1 * w1 - t2, w1 * w2, w2 * w0, w2 * w1, w2 * w2 - t2)
    for i in range(9):
        eye = 1.0 if i % 4 == 0 else 0.0
        R[i] = eye + a * k[i] + b * ww[i]
        Jl[i] = eye + c * k[i] + d * ww[i]


def lm_blocks(X, obs, starts, P, params, Du, Dv, free_idx, want_jac, e, A, B, C, g_i, g_e):
    """Residuals e = model − observed (M, 2) of eqs 1–6 at the poses P (V, 6: rvec, t) and,
    with ``want_jac``, the blocks of JᵀJ and Jᵀe for Levenberg–Marquardt without storing J:
    per view (points ``starts[v]`` … ``starts[v + 1]``) the Gram matrix of the rows
    [J_i J_e e] is summed point by point, and A (V, m, m), B (V, m, 6), C (V, 6, 6),
    g_i (V, m), g_e (V, 6) are each view's parts (:func:`view_sums` adds A and g_i over the
    views). ``starts`` index X, obs and e; P and the blocks are the views' own rows, so a
    range of views is a slice of each (one thread a range). Returns the smallest depth z
    (a point behind the camera makes it ≤ 0)."""
    s_u, f, u0, v0, k1, k2, k3, p1, p2 = (params[0], params[1], params[2], params[3], params[4], params[5],
                                          params[6], params[7], params[8])
    su, sv = Du * s_u, Dv
    m = free_idx.size
    w = m + 7
    full = np.zeros((2, 9))
    full[0, 2] = 1.0
    full[1, 3] = 1.0
    row = np.empty((2, w))
    G = np.empty((w, w))
    R = np.empty(9)
    Jl = np.empty(9)
    z_min = np.inf
    for v in range(starts.size - 1):
        _rotation(P[v, 0], P[v, 1], P[v, 2], R, Jl)
        t0, t1, t2 = P[v, 3], P[v, 4], P[v, 5]
        if want_jac:
            G[:, :] = 0.0
        for n in range(starts[v], starts[v + 1]):
            X0, X1, X2 = X[n, 0], X[n, 1], X[n, 2]
            rx0 = R[0] * X0 + R[1] * X1 + R[2] * X2
            rx1 = R[3] * X0 + R[4] * X1 + R[5] * X2
            rx2 = R[6] * X0 + R[7] * X1 + R[8] * X2
            zz = rx2 + t2
            z_min = min(z_min, zz)
            iz = 1.0 / zz
            xz, yz = (rx0 + t0) * iz, (rx1 + t1) * iz
            ut, vt = f * xz, f * yz
            r2, radial, ud, vd = _distort_point(ut, vt, k1, k2, k3, p1, p2)
            e0 = su * ud + u0 - obs[n, 0]
            e1 = sv * vd + v0 - obs[n, 1]
            e[n, 0] = e0
            e[n, 1] = e1
            if not want_jac:
                continue
            c00, c01, c02, c10, c11, c12 = _point_jacobian(full, ut, vt, xz, yz, iz, r2, radial, ud, f, k1, k2,
                                                           k3, p1, p2, su, sv, Du)
            for c in range(m):
                row[0, c] = full[0, free_idx[c]]
                row[1, c] = full[1, free_idx[c]]
            for i in range(3):
                a0, a1, a2 = Jl[i], Jl[3 + i], Jl[6 + i]
                q0 = a1 * rx2 - a2 * rx1
                q1 = a2 * rx0 - a0 * rx2
                q2 = a0 * rx1 - a1 * rx0
                row[0, m + i] = c00 * q0 + c01 * q1 + c02 * q2
                row[1, m + i] = c10 * q0 + c11 * q1 + c12 * q2
            row[0, m + 3], row[0, m + 4], row[0, m + 5], row[0, m + 6] = c00, c01, c02, e0
            row[1, m + 3], row[1, m + 4], row[1, m + 5], row[1, m + 6] = c10, c11, c12, e1
            for a in range(w):
                ra0, ra1 = row[0, a], row[1, a]
                for b in range(a, w):
                    G[a, b] += ra0 * row[0, b] + ra1 * row[1, b]
        if not want_jac:
            continue
        for a in range(w):
            for b in range(a):
                G[a, b] = G[b, a]
        for a in range(m):
            for b in range(m):
                A[v, a, b] = G[a, b]
            g_i[v, a] = G[a, w - 1]
            for b in range(6):
                B[v, a, b] = G[a, m + b]
        for a in range(6):
            for b in range(6):
                C[v, a, b] = G[m + a, m + b]
            g_e[v, a] = G[m + a, w - 1]
    return z_min


def view_sums(Av, gv, A, g_i):
    """A = Σ_v Av[v], g_i = Σ_v gv[v], added in view order from zero."""
    m = A.shape[0]
    for a in range(m):
        g_i[a] = 0.0
        for b in range(m):
            A[a, b] = 0.0
    for v in range(Av.shape[0]):
        for a in range(m):
            for b in range(m):
                A[a, b] += Av[v, a, b]
            g_i[a] += gv[v, a]


def schur_step(A, B, C, g_i, g_e, lam, d_i, d_e, S, rhs, CinvBt, Cinv_g):
    """The damped Gauss–Newton step through the Schur complement on the intrinsics, the
    per-view part: with C_v' = C_v + λ·diag(d_e[v]) (Cholesky, in place of an inverse),
    S = A + λ·diag(d_i) − Σ_v B_v·C_v'⁻¹·B_vᵀ and rhs = −g_i + Σ_v B_v·C_v'⁻¹·g_e[v], summed
    in view order, and C_v'⁻¹·B_vᵀ, C_v'⁻¹·g_e[v] kept for the back substitution
    (:func:`schur_back`). Returns False when a C_v' is not positive definite."""
    m = A.shape[0]
    V = C.shape[0]
    L = np.empty((6, 6))
    y = np.empty(6)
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
                    s -= L[i, k] * L[j, k]
                if i == j:
                    if not s > 0.0:
                        return False
                    L[i, i] = math.sqrt(s)
                else:
                    L[i, j] = s / L[j, j]
        # solve C_v' x = y for y = the columns of B_vᵀ and g_e[v]
        for c in range(m + 1):
            for i in range(6):
                s = B[v, c, i] if c < m else g_e[v, i]
                for k in range(i):
                    s -= L[i, k] * y[k]
                y[i] = s / L[i, i]
            for i in range(5, -1, -1):
                s = y[i]
                for k in range(i + 1, 6):
                    s -= L[k, i] * y[k]
                y[i] = s / L[i, i]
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


def schur_back(CinvBt, Cinv_g, di, de):
    """δ_e[v] = −C_v'⁻¹·g_e[v] − C_v'⁻¹·B_vᵀ·δ_i (after :func:`schur_step`)."""
    m = di.size
    for v in range(Cinv_g.shape[0]):
        for i in range(6):
            s = -Cinv_g[v, i]
            for c in range(m):
                s -= CinvBt[v, i, c] * di[c]
            de[v, i] = s

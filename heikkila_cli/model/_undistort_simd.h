/* The branch-free, element-wise loops of heikkila_cli.model._kernels (included by _kernels.pyx):
 * inverse_model (eqs 21-22 over arrays) and undistort's two SIMD passes, hk_inverse_only (method
 * 0: the inverse model only) and hk_two_steps (method 2's common case: from the inverse model's
 * answer a Newton step and a chord step, each certified).  _kernels.pyx's undistort documents
 * the method and the certificate; here is the arithmetic, in the order of the numba kernels
 * they replace (numba compiled them to SIMD code for the host CPU).
 *
 * Run-time dispatch.  On x86-64 with GCC or Clang each loop is compiled twice: for the x86-64
 * baseline (SSE2, 2 doubles a vector) and with __attribute__((target("avx2"))) (4 doubles a
 * vector); hk_simd_init() picks the AVX2 variant where the CPU and the OS support it
 * (__builtin_cpu_supports), so the module loads and runs on any x86-64.  Elsewhere one plain C
 * variant (vectorized for the target's baseline where the compiler does, e.g. NEON on aarch64).
 *
 * Same bits in every variant.  AVX2 does not imply FMA (and setup.py passes -ffp-contract=off):
 * every lane does the scalar code's IEEE operations, each correctly rounded (+, -, *, /, sqrt),
 * and its comparisons and selects, so every variant gives the bits of scalar code.  sqrt is
 * inlined and vectorized because it need not set errno (setup.py's -fno-math-errno, and the
 * pragma below; its arguments here are sums of squares, never negative, so errno would never be
 * set anyway); the selects are if-converted because FP operations are assumed not to trap
 * (-fno-trapping-math: FP exception flags only, no value depends on it).  GCC at -O2 vectorizes
 * only loops that need no run-time alias check (GCC < 12: none): the pragma below asks for the
 * vectorizer with its "dynamic" cost model, for this header's functions only.
 */
#ifndef HEIKKILA_UNDISTORT_SIMD_H
#define HEIKKILA_UNDISTORT_SIMD_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC push_options
#pragma GCC optimize("tree-vectorize", "vect-cost-model=dynamic", "no-math-errno", "no-trapping-math")
#endif

#ifndef HK_DISPATCH /* 1: an SSE2 and an AVX2 variant of each loop, chosen at run time */
#if (defined(__GNUC__) || defined(__clang__)) && (defined(__x86_64__) || defined(_M_X64))
#define HK_DISPATCH 1
#else
#define HK_DISPATCH 0
#endif
#endif

/* A point's outcome in the branch-free passes (stored in undistort's ``iters`` until split). */
enum FastStatus {
    FAST_FAILED = -1,      /* not certified (inverse model: not finite; two steps: neither step) */
    FAST_INVERSE = 0,      /* the inverse model's answer, finite */
    FAST_FIRST_STEP = 1,   /* certified after the Newton step */
    FAST_SECOND_STEP = 2   /* certified after the chord step */
};

/* The pixel <-> mm affine map of undistort: pixel = scale * mm + offset, per axis. */
struct hk_affine {
    double su, cu, sv, cv;
};

/* The certificate's inputs (see undistort's docstring): k1, k2, k3, p1, p2; the bound
 * coefficients b0..b3 of M(r); the largest pixel scale; the tolerance in pixels; |x|^2 at the
 * radial fold. */
struct hk_certificate {
    double k1, k2, k3, p1, p2;
    double mb0, mb1, mb2, mb3;
    double s_max, tol_px, r_fold2;
};

struct hk_point {
    double u, v;
};

/* a1..a8 of eqs 21-22, by value (in registers in the loops). */
struct hk_inverse {
    double a1, a2, a3, a4, a5, a6, a7, a8;
};

static inline struct hk_inverse hk_inverse_coeffs(const double *a)
{
    struct hk_inverse c = {a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]};
    return c;
}

/* The loops' bodies are inlined into each variant (and compiled for its target there). */
#if defined(__GNUC__) || defined(__clang__)
#define HK_ALWAYS_INLINE static inline __attribute__((always_inline))
#else
#define HK_ALWAYS_INLINE static __inline
#endif

/* Eqs 21-22 at one point (a division by G = 0 gives +-inf/NaN). */
HK_ALWAYS_INLINE struct hk_point hk_inverse_point(struct hk_inverse c, double x, double y)
{
    double r2 = x * x + y * y;
    double ig = 1.0 / ((c.a5 * r2 + c.a6 * x + c.a7 * y + c.a8) * r2 + 1.0);
    double rad = (c.a2 * r2 + c.a1) * r2 + 1.0;
    struct hk_point p;
    p.u = (x * rad + c.a4 * (r2 + 2.0 * x * x) + 2.0 * c.a3 * x * y) * ig;
    p.v = (y * rad + c.a3 * (r2 + 2.0 * y * y) + 2.0 * c.a4 * x * y) * ig;
    return p;
}

/* inverse_model: (ud, vd) -> (ut, vt), mm. */
HK_ALWAYS_INLINE void hk_inverse_model_body(ptrdiff_t n, const double *a_in, const double *ud, const double *vd,
                                            double *ut, double *vt)
{
    const struct hk_inverse a = hk_inverse_coeffs(a_in);
    ptrdiff_t i;
    for (i = 0; i < n; i++) {
        struct hk_point p = hk_inverse_point(a, ud[i], vd[i]);
        ut[i] = p.u;
        vt[i] = p.v;
    }
}

/* The passes run in blocks of HK_BLOCK points: the loop over a block stores doubles only (each
 * point's FastStatus code too, in a buffer on the stack), which GCC vectorizes for SSE2 as well
 * (not a loop storing doubles, bytes and int32 together); a second loop turns the block's codes
 * into conv and iterations, as numba's kernels had them: conv where not FAST_FAILED; iterations
 * 1 or 2 after a step, 0 for the inverse model's answer, ``failed_iters`` where FAST_FAILED. */
#define HK_BLOCK 256

HK_ALWAYS_INLINE void hk_store_status(const double *code, ptrdiff_t m, int32_t failed_iters, unsigned char *conv,
                                      int32_t *iters)
{
    ptrdiff_t j;
    for (j = 0; j < m; j++)  /* two loops, each vectorized for SSE2 too (one would not be) */
        iters[j] = (int32_t)code[j];
    for (j = 0; j < m; j++) {
        int32_t c = iters[j];
        conv[j] = c != FAST_FAILED;
        iters[j] = c >= FAST_FIRST_STEP ? c : (c == FAST_INVERSE ? 0 : failed_iters);
    }
}

/* undistort's method 0: eqs 21-22, NaN where not finite (FAST_FAILED, else FAST_INVERSE). */
HK_ALWAYS_INLINE void hk_inverse_only_body(ptrdiff_t n, const double *pu, const double *pv, struct hk_affine af,
                                           const double *a_in, double *ou, double *ov, unsigned char *conv,
                                           int32_t *iters)
{
    const double isu = 1.0 / af.su, isv = 1.0 / af.sv;
    const struct hk_inverse a = hk_inverse_coeffs(a_in);
    double code[HK_BLOCK];
    ptrdiff_t i, start, end;
    for (start = 0; start < n; start = end) {
        end = start + HK_BLOCK < n ? start + HK_BLOCK : n;
        for (i = start; i < end; i++) {
            struct hk_point x = hk_inverse_point(a, (pu[i] - af.cu) * isu, (pv[i] - af.cv) * isv);
            int finite = (fabs(x.u) < INFINITY) & (fabs(x.v) < INFINITY);
            ou[i] = finite ? af.su * x.u + af.cu : NAN;
            ov[i] = finite ? af.sv * x.v + af.cv : NAN;
            code[i - start] = finite ? (double)FAST_INVERSE : (double)FAST_FAILED;
        }
        hk_store_status(code, end - start, 0, conv + start, iters + start);
    }
}

/* undistort's method 2, common case, at one distorted point (bu, bv), mm: from the inverse model's
 * answer (the distorted point where it is not finite or beyond the fold) a Newton step, then a
 * chord step (the same J^-1), each certified as in _kernels.pyx's _newton.  Returns the second
 * iterate where it is certified (FAST_SECOND_STEP: 2 iterations), else the first (FAST_FIRST_STEP:
 * 1; FAST_FAILED where neither is: not conv, 1 iteration, the point meaningless). */
struct hk_two_steps_result {
    double u, v;  /* mm */
    double code;  /* FastStatus, as a double (see HK_BLOCK) */
};

HK_ALWAYS_INLINE struct hk_two_steps_result hk_two_steps_point(struct hk_inverse a, struct hk_certificate cc,
                                                               double bu, double bv)
{
    const double k1 = cc.k1, k2 = cc.k2, k3 = cc.k3, p1 = cc.p1, p2 = cc.p2;
    const double mb0 = cc.mb0, mb1 = cc.mb1, mb2 = cc.mb2, mb3 = cc.mb3;
    const double s_max = cc.s_max, tol_px = cc.tol_px, r_fold2 = cc.r_fold2;
    struct hk_two_steps_result res;
    struct hk_point inv = hk_inverse_point(a, bu, bv);
    int good = (fabs(inv.u) < INFINITY) & (fabs(inv.v) < INFINITY) & (inv.u * inv.u + inv.v * inv.v <= r_fold2);
    double xu = good ? inv.u : bu;
    double xv = good ? inv.v : bv;
    /* Newton step: F and J at x0 = (xu, xv) */
    double x2 = xu * xu;
    double y2 = xv * xv;
    double xy = xu * xv;
    double r2 = x2 + y2;
    double rad = r2 * (k1 + r2 * (k2 + r2 * k3));
    double ru = xu * (1.0 + rad) + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - bu;
    double rv = xv * (1.0 + rad) + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - bv;
    double g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2);
    double j00 = 1.0 + rad + g * x2 + 2.0 * p1 * xv + 6.0 * p2 * xu;
    double j11 = 1.0 + rad + g * y2 + 6.0 * p1 * xv + 2.0 * p2 * xu;
    double j01 = g * xy + 2.0 * p1 * xu + 2.0 * p2 * xv;
    double det = j00 * j11 - j01 * j01;
    double idet = 1.0 / det;
    double m00 = j11 * idet;
    double m11 = j00 * idet;
    double m01 = -j01 * idet;
    double am00 = fabs(m00);
    double am11 = fabs(m11);
    double jn = (am00 > am11 ? am00 : am11) + fabs(m01);
    double du = m00 * ru + m01 * rv;
    double dv = m01 * ru + m11 * rv;
    double xu1 = xu - du;
    double xv1 = xv - dv;
    double s1 = sqrt(du * du + dv * dv);
    double rb = sqrt(r2) + 1.05 * s1;
    double s = rb * rb;
    double q = jn * (rb * (mb0 + s * (mb1 + s * mb2)) + mb3);
    double h = 0.525 * s1;
    int inside1 = (fabs(xu1) < INFINITY) & (fabs(xv1) < INFINITY) & (xu1 * xu1 + xv1 * xv1 <= r_fold2);
    int ok1 = (det > 0.0) & inside1 & (s1 < INFINITY) & (q * h <= 0.045) & (s_max * 1.05 * q * h * s1 <= tol_px);
    double xu2, xv2, s2;
    int ok2;
    /* chord step: F at x1, the same J^-1 (taken at distance d = s1) */
    x2 = xu1 * xu1;
    y2 = xv1 * xv1;
    xy = xu1 * xv1;
    r2 = x2 + y2;
    rad = r2 * (k1 + r2 * (k2 + r2 * k3));
    ru = xu1 * (1.0 + rad) + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - bu;
    rv = xv1 * (1.0 + rad) + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - bv;
    du = m00 * ru + m01 * rv;
    dv = m01 * ru + m11 * rv;
    xu2 = xu1 - du;
    xv2 = xv1 - dv;
    s2 = sqrt(du * du + dv * dv);
    rb = sqrt(r2) + s1 + 1.05 * s2;
    s = rb * rb;
    q = jn * (rb * (mb0 + s * (mb1 + s * mb2)) + mb3);
    h = s1 + 0.525 * s2;
    ok2 = (det > 0.0) & inside1 & (s1 < INFINITY) & (fabs(xu2) < INFINITY) & (fabs(xv2) < INFINITY)
          & (xu2 * xu2 + xv2 * xv2 <= r_fold2) & (s2 < INFINITY) & (q * h <= 0.045)
          & (s_max * 1.05 * q * h * s2 <= tol_px);
    res.u = ok2 ? xu2 : xu1;
    res.v = ok2 ? xv2 : xv1;
    res.code = ok2 ? (double)FAST_SECOND_STEP : (ok1 ? (double)FAST_FIRST_STEP : (double)FAST_FAILED);
    return res;
}

HK_ALWAYS_INLINE void hk_two_steps_body(ptrdiff_t n, const double *pu, const double *pv, struct hk_affine af,
                                        const double *a_in, struct hk_certificate cc, double *ou, double *ov,
                                        unsigned char *conv, int32_t *iters)
{
    const double isu = 1.0 / af.su, isv = 1.0 / af.sv;
    const struct hk_inverse a = hk_inverse_coeffs(a_in);
    double code[HK_BLOCK];
    ptrdiff_t i, start, end;
    for (start = 0; start < n; start = end) {
        end = start + HK_BLOCK < n ? start + HK_BLOCK : n;
        for (i = start; i < end; i++) {
            struct hk_two_steps_result r = hk_two_steps_point(a, cc, (pu[i] - af.cu) * isu, (pv[i] - af.cv) * isv);
            ou[i] = af.su * r.u + af.cu;
            ov[i] = af.sv * r.v + af.cv;
            code[i - start] = r.code;
        }
        hk_store_status(code, end - start, 1, conv + start, iters + start);
    }
}

/* The variants of each loop and the dispatching function of the same name (without _body). */
#if HK_DISPATCH
static int hk_avx2;  /* set once by hk_simd_init (at module import, before any thread runs a loop) */

/* Use the AVX2 variants if ``want`` and the CPU and the OS support them; returns whether they are used. */
static int hk_simd_init(int want)
{
    __builtin_cpu_init();
    hk_avx2 = want && __builtin_cpu_supports("avx2");
    return hk_avx2;
}

#define HK_VARIANTS(name, params, args)                                          \
    __attribute__((target("avx2"))) static void name##_avx2 params { name##_body args; } \
    static void name##_baseline params { name##_body args; }                     \
    static void name params                                                      \
    {                                                                            \
        if (hk_avx2)                                                             \
            name##_avx2 args;                                                    \
        else                                                                     \
            name##_baseline args;                                                \
    }
#else
static int hk_simd_init(int want)
{
    (void)want;
    return 0;
}

#define HK_VARIANTS(name, params, args) \
    static void name params { name##_body args; }
#endif

HK_VARIANTS(hk_inverse_model,
            (ptrdiff_t n, const double *a, const double *ud, const double *vd, double *ut, double *vt),
            (n, a, ud, vd, ut, vt))
HK_VARIANTS(hk_inverse_only,
            (ptrdiff_t n, const double *pu, const double *pv, struct hk_affine af, const double *a, double *ou,
             double *ov, unsigned char *conv, int32_t *iters),
            (n, pu, pv, af, a, ou, ov, conv, iters))
HK_VARIANTS(hk_two_steps,
            (ptrdiff_t n, const double *pu, const double *pv, struct hk_affine af, const double *a,
             struct hk_certificate cc, double *ou, double *ov, unsigned char *conv, int32_t *iters),
            (n, pu, pv, af, a, cc, ou, ov, conv, iters))

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC pop_options
#endif

#endif

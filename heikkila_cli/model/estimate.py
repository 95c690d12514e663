"""Step 2 (§2.2): Levenberg–Marquardt over all intrinsics and all views' poses (eq 10).

The Jacobian has a block structure: every residual depends on the intrinsics and on the
pose of its own view only. The normal equations are therefore solved through the Schur
complement on the (at most 9) intrinsics, so one iteration costs O(number of points) and
the whole estimate grows linearly with the number of views.  (scipy's ``least_squares``
takes sparse Jacobians only with an iterative inner solver; this exact block solver is the
reason for a hand-written loop. ``tests/test_estimate.py`` checks that both reach the same
optimum.)

The covariance of the estimates is σ̂²·(JᵀJ)⁻¹ with σ̂² = Σ residual² / (2N − P), where P
counts the free parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from heikkila_cli.model.camera import IDX, N_INTRINSICS, PARAM_NAMES, Sensor, batched_projection

OffsetFn = Callable[[int, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class ViewData:
    """One view's observations: ids (N,), object (N, 3) mm, image (N, 2) px, normals (N, 3)."""

    name: str
    ids: np.ndarray
    object: np.ndarray
    image: np.ndarray
    normal: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.ids)


@dataclass
class LMResult:
    params: np.ndarray  # (9,)
    poses: list[tuple[np.ndarray, np.ndarray]]
    std: np.ndarray  # (9,), NaN for fixed parameters
    cov: np.ndarray  # (9, 9), zero rows/columns for fixed parameters
    pose_std: list[np.ndarray]  # per view (6,): rvec, t
    residuals: list[np.ndarray]  # per view (N, 2): observed − model, px
    rms_px: float
    sigma0_px: float
    iterations: int
    converged: bool
    message: str
    free: list[str] = field(default_factory=list)
    correlations: list[tuple[str, str, float]] = field(default_factory=list)
    condition: float = float("nan")
    # per free intrinsic: its largest |correlation| with one view's pose parameter, and which
    pose_correlation: dict[str, tuple[float, str]] = field(default_factory=dict)
    # unit eigenvector (over the free intrinsics, σ-normalised) of the least determined combination
    weakest_direction: dict[str, float] = field(default_factory=dict)
    # largest 1-σ uncertainty of the distortion field over the whole image, px
    distortion_sigma_px: float = float("nan")
    dof: int = 0


def _offsets(views, params, poses, offset_fn, free_idx, want_jac):
    """Offsets added to the model (joint bias estimation) and forward-difference Jacobians."""
    offs, j_i, j_e = [], [], []
    for k, v in enumerate(views):
        rvec, t = np.asarray(poses[k][0], float), np.asarray(poses[k][1], float)
        o = np.asarray(offset_fn(k, params, rvec, t), float).reshape(v.n, 2)
        offs.append(o)
        if not want_jac:
            continue
        ji = np.zeros((v.n, 2, len(free_idx)))
        for c, i in enumerate(free_idx):
            h = 1e-6 * max(abs(params[i]), 1e-3 if i not in (IDX["k1"], IDX["k2"], IDX["k3"]) else 1e-6)
            p2 = params.copy()
            p2[i] += h
            ji[:, :, c] = (np.asarray(offset_fn(k, p2, rvec, t), float).reshape(v.n, 2) - o) / h
        je = np.zeros((v.n, 2, 6))
        pose = np.concatenate([rvec, t])
        for c in range(6):
            h = 1e-7 if c < 3 else 1e-6 * max(abs(pose[c]), 1.0)
            q = pose.copy()
            q[c] += h
            je[:, :, c] = (np.asarray(offset_fn(k, params, q[:3], q[3:]), float).reshape(v.n, 2) - o) / h
        j_i.append(ji)
        j_e.append(je)
    o = np.concatenate(offs)
    if not want_jac:
        return o, None, None
    return o, np.concatenate(j_i), np.concatenate(j_e)


def _normal_equations(e, j_i, j_e, starts):
    """Blocks of JᵀJ and Jᵀe: A (m, m), B (V, m, 6), C (V, 6, 6), g_i (m,), g_e (V, 6).

    One Gram matrix [J_i J_e e]ᵀ[J_i J_e e] per view, summed point by point in a fixed
    order (:func:`heikkila_cli.model.kernels.normal_blocks`).
    """
    from heikkila_cli.model import kernels

    m, V = j_i.shape[2], len(starts)
    A, g_i = np.zeros((m, m)), np.zeros(m)
    B, C, g_e = np.zeros((V, m, 6)), np.zeros((V, 6, 6)), np.zeros((V, 6))
    bounds = np.append(np.asarray(starts, dtype=np.int64), len(e))
    kernels.normal_blocks(np.ascontiguousarray(e), j_i, j_e, bounds, A, B, C, g_i, g_e)
    return A, B, C, g_i, g_e


def _solve(A, B, C, g_i, g_e, lam):
    """Damped step (Marquardt: λ·diag) via the Schur complement on the intrinsics."""
    m = A.shape[0]
    Ad = A + lam * np.diag(np.diag(A))
    idx = np.arange(6)
    Cd = C.copy()
    Cd[:, idx, idx] *= 1.0 + lam
    Cinv = np.linalg.inv(Cd)
    CinvBt = np.einsum("vij,vkj->vik", Cinv, B)  # C⁻¹ Bᵀ  (V, 6, m)
    Cinv_g = np.einsum("vij,vj->vi", Cinv, g_e)
    if m:
        S = Ad - np.einsum("vik,vkj->ij", B, CinvBt)
        rhs = -g_i + np.einsum("vik,vk->i", B, Cinv_g)
        d = np.sqrt(np.maximum(np.diag(S), 1e-300))
        di = np.linalg.solve(S / np.outer(d, d), rhs / d) / d
    else:
        di = np.zeros(0)
    de = -Cinv_g - np.einsum("vij,j->vi", CinvBt, di)
    return di, de


def refine(
    views: Sequence[ViewData],
    sensor: Sensor,
    params0: np.ndarray,
    poses0: Sequence[tuple[np.ndarray, np.ndarray]],
    fixed: set[str] | frozenset[str] = frozenset(),
    offset_fn: OffsetFn | None = None,
    max_iter: int = 200,
    ftol: float = 1e-13,
    xtol: float = 1e-12,
) -> LMResult:
    """Levenberg–Marquardt on eq 10 over the free intrinsics and every view's pose.

    Parameters
    ----------
    views : observations per view
    sensor : D_u, D_v
    params0 : (9,) initial intrinsics (``PARAM_NAMES`` order); fixed ones keep these values
    poses0 : per view (rvec (3,), t (3,))
    fixed : names of intrinsics held constant
    offset_fn : optional ``f(view_index, params, rvec, t) -> (N, 2)`` pixel offsets added to
        the projection (step 3's joint mode); differentiated numerically
    """
    unknown = set(fixed) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}")
    free_idx = [i for i, n in enumerate(PARAM_NAMES) if n not in fixed]
    params = np.asarray(params0, dtype=float).copy()
    poses = [(np.asarray(r, float).copy(), np.asarray(t, float).copy()) for r, t in poses0]
    obs = np.concatenate([v.image for v in views])
    counts = np.array([v.n for v in views])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_pts = int(counts.sum())
    n_par = len(free_idx) + 6 * len(views)
    dof = 2 * n_pts - n_par
    if dof <= 0:
        raise ValueError(f"{2 * n_pts} observations cannot determine {n_par} parameters")

    X_all = np.concatenate([v.object for v in views])
    view_of = np.repeat(np.arange(len(views)), counts)

    def evaluate(p, ps, want_jac):
        pred, j_i, j_e, z = batched_projection(X_all, view_of, p, ps, sensor, free_idx, want_jac)
        if offset_fn is not None:
            o, oi, oe = _offsets(views, p, ps, offset_fn, free_idx, want_jac)
            pred = pred + o
            if want_jac:
                j_i = j_i + oi
                j_e = j_e + oe
        return pred - obs, j_i, j_e, z

    e, j_i, j_e, z = evaluate(params, poses, True)
    if np.any(z <= 0):
        raise ValueError("initial estimate puts target points behind the camera")
    cost = float(np.sum(e * e))
    lam = 1e-3
    converged = False
    message = "maximum number of iterations reached"
    it = 0
    for it in range(1, max_iter + 1):
        A, B, C, g_i, g_e = _normal_equations(e.reshape(-1, 2), j_i, j_e, starts)
        improved = False
        for _ in range(30):
            try:
                di, de = _solve(A, B, C, g_i, g_e, lam)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            p_new = params.copy()
            p_new[free_idx] += di
            ps_new = [(r + de[k, :3], t + de[k, 3:]) for k, (r, t) in enumerate(poses)]
            e_new, _, _, z_new = evaluate(p_new, ps_new, False)
            if np.all(z_new > 0) and np.all(np.isfinite(e_new)):
                cost_new = float(np.sum(e_new * e_new))
                if cost_new <= cost:
                    improved = True
                    break
                if cost_new - cost <= 1e-13 * cost:
                    break  # the cost changes only by rounding: this is the minimum
            lam *= 10.0
        if not improved:
            converged = True
            message = "no further decrease of the cost (converged to rounding)"
            break
        step = np.concatenate([di, de.ravel()])
        ref = np.concatenate([params[free_idx], np.concatenate([np.concatenate(p) for p in poses])])
        rel_step = np.linalg.norm(step) / (np.linalg.norm(ref) + 1e-12)
        decrease = (cost - cost_new) / max(cost, 1e-300)
        params, poses = p_new, ps_new
        cost = cost_new
        e, j_i, j_e, z = evaluate(params, poses, True)
        lam = max(lam / 10.0, 1e-12)
        if decrease < ftol or rel_step < xtol or cost == 0.0:
            converged = True
            message = "converged: relative decrease of the cost below tolerance" if decrease < ftol else (
                "converged: relative step below tolerance")
            break

    # covariance from the undamped normal equations
    A, B, C, g_i, g_e = _normal_equations(e.reshape(-1, 2), j_i, j_e, starts)
    sigma2 = cost / dof
    m = len(free_idx)
    std = np.full(N_INTRINSICS, np.nan)
    cov = np.zeros((N_INTRINSICS, N_INTRINSICS))
    pose_std: list[np.ndarray] = []
    correlations: list[tuple[str, str, float]] = []
    pose_corr: dict[str, tuple[float, str]] = {}
    weakest: dict[str, float] = {}
    condition = float("nan")
    try:
        Cinv = np.linalg.inv(C)
        CinvBt = np.einsum("vij,vkj->vik", Cinv, B)
        if m:
            S = A - np.einsum("vik,vkj->ij", B, CinvBt)
            d = np.sqrt(np.maximum(np.diag(S), 1e-300))
            Sn = S / np.outer(d, d)
            condition = float(np.linalg.cond(Sn))
            w_eig, v_eig = np.linalg.eigh(Sn)
            weakest = {PARAM_NAMES[free_idx[a]]: float(v_eig[a, 0]) for a in range(m)}
            Sinv = np.linalg.inv(Sn) / np.outer(d, d)
            cov_free = sigma2 * Sinv
            cov[np.ix_(free_idx, free_idx)] = cov_free
            std[free_idx] = np.sqrt(np.maximum(np.diag(cov_free), 0.0))
            sd = np.sqrt(np.maximum(np.diag(cov_free), 1e-300))
            corr = cov_free / np.outer(sd, sd)
            for a in range(m):
                for b in range(a + 1, m):
                    if abs(corr[a, b]) > 0.99:
                        correlations.append((PARAM_NAMES[free_idx[a]], PARAM_NAMES[free_idx[b]], float(corr[a, b])))
        else:
            Sinv = np.zeros((0, 0))
        pose_names = ("rvec_x", "rvec_y", "rvec_z", "t_x", "t_y", "t_z")
        best = {PARAM_NAMES[i]: (0.0, "") for i in free_idx}
        for k in range(len(views)):
            Ck = Cinv[k] + (CinvBt[k] @ Sinv @ CinvBt[k].T if m else 0.0)
            sd_k = np.sqrt(np.maximum(np.diag(Ck), 1e-300))
            pose_std.append(np.sqrt(np.maximum(np.diag(sigma2 * Ck), 0.0)))
            if m:
                # cov(intrinsics, pose_k) / σ² = −S⁻¹·B_k·C_k⁻¹
                cross = -(Sinv @ CinvBt[k].T)
                sd_i = np.sqrt(np.maximum(np.diag(Sinv), 1e-300))
                r = np.abs(cross / np.outer(sd_i, sd_k))
                for a in range(m):
                    j = int(np.argmax(r[a]))
                    if r[a, j] > best[PARAM_NAMES[free_idx[a]]][0]:
                        best[PARAM_NAMES[free_idx[a]]] = (float(r[a, j]), f"{views[k].name}.{pose_names[j]}")
        pose_corr = best
    except np.linalg.LinAlgError:
        pose_std = [np.full(6, np.nan) for _ in views]
        condition = float("inf")
    res = -e.reshape(-1, 2)
    residuals = [res[s : s + c] for s, c in zip(starts, counts)]
    rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    return LMResult(
        params=params,
        poses=poses,
        std=std,
        cov=cov,
        pose_std=pose_std,
        residuals=residuals,
        rms_px=rms,
        sigma0_px=float(np.sqrt(sigma2)),
        iterations=it,
        converged=converged,
        message=message,
        free=[PARAM_NAMES[i] for i in free_idx],
        correlations=correlations,
        condition=condition,
        dof=dof,
        pose_correlation=pose_corr,
        weakest_direction=weakest,
        distortion_sigma_px=distortion_field_sigma(params, cov, sensor),
    )


def distortion_field_sigma(params: np.ndarray, cov: np.ndarray, sensor: Sensor, nx: int = 9, ny: int = 7) -> float:
    """Largest one-σ uncertainty (px) of the distortion over the image, from the covariance of
    k1, k2, k3, p1, p2, on an nx × ny grid spanning the image to its corners. Where the
    control points do not reach, the distortion is extrapolated and this grows."""
    from heikkila_cli.model.camera import pixels_to_metric, projection_jacobian

    us, vs = np.meshgrid(np.linspace(0, sensor.width - 1, nx), np.linspace(0, sensor.height - 1, ny))
    ut, vt = pixels_to_metric(us.ravel(), vs.ravel(), params, sensor)
    f = params[IDX["f"]]
    X = np.c_[ut / f, vt / f, np.ones(ut.size)]
    _, j_intr, _ = projection_jacobian(X, np.zeros(3), np.zeros(3), params, sensor)
    idx = [IDX[n] for n in ("k1", "k2", "k3", "p1", "p2")]
    J = j_intr[:, :, idx]
    var = np.einsum("nki,ij,nkj->nk", J, cov[np.ix_(idx, idx)], J)
    return float(np.sqrt(np.maximum(var.sum(axis=1), 0.0)).max())


DISTORTION_SIGMA_WARN = 1.0  # px: the distortion field is extrapolated beyond the data
CONDITION_WARN = 1e3  # condition number of the normalised intrinsic normal matrix
FOCAL_DISTANCE_WARN = 0.9999  # |corr(f, a view's distance)| above this: f and distance inseparable


def undetermined(result: LMResult) -> list[dict]:
    """What the data cannot determine, with advice; empty when the geometry is sound.

    * pairs of intrinsics correlated above 0.99: fix one of them;
    * f inseparable from a view's distance (views nearly parallel to the image plane);
    * an ill-conditioned intrinsic block: the parameters that dominate its weakest direction.
    """
    out = []
    for a, b, r in result.correlations:
        out.append({"parameters": [a, b], "why": f"correlated (r = {r:+.4f})", "advice": f"fix {b} (or {a})"})
    r_f, which = result.pose_correlation.get("f", (0.0, ""))
    if r_f > FOCAL_DISTANCE_WARN:
        out.append({
            "parameters": ["f"],
            "why": f"focal length and distance are inseparable (r = {r_f:.6f} with {which}): views nearly parallel to the image plane",
            "advice": "add views tilted by 20–60°, or fix f (--fix f=VALUE)",
        })
    if result.distortion_sigma_px > DISTORTION_SIGMA_WARN:
        named = [n for n in ("k1", "k2", "k3", "p1", "p2") if n in result.free]
        out.append({
            "parameters": named,
            "why": f"the distortion is uncertain by up to {result.distortion_sigma_px:.3g} px (1σ) in parts of the "
                   "image the control points do not reach",
            "advice": "add views whose points cover the image corners, or fix the higher terms (--fix k2,p1,p2)",
        })
    if result.condition > CONDITION_WARN and result.weakest_direction:
        comps = sorted(result.weakest_direction.items(), key=lambda kv: -abs(kv[1]))
        main = [k for k, v in comps if abs(v) > 0.3] or [comps[0][0]]
        out.append({
            "parameters": main,
            "why": f"ill-conditioned (condition number {result.condition:.3g}); the least determined combination involves {', '.join(main)}",
            "advice": f"add views that vary tilt and cover the image corners, or fix {main[-1]}",
        })
    return out


def fixed_set(radial_terms: int = 2, fix: Sequence[str] = ()) -> set[str]:
    """Parameters held fixed: those in ``fix`` and the radial terms beyond ``radial_terms`` (1–3)."""
    if radial_terms not in (1, 2, 3):
        raise ValueError("radial_terms must be 1, 2 or 3")
    return set(fix) | {f"k{k}" for k in range(radial_terms + 1, 4)}


@dataclass
class Calibration:
    """Steps 1 and 2 together: the linear start and the converged estimate."""

    initial_params: np.ndarray
    initial_poses: list[tuple[np.ndarray, np.ndarray]]
    init_report: dict
    result: LMResult


def calibrate(
    views: Sequence[ViewData],
    sensor: Sensor,
    fixed: set[str] | frozenset[str] = frozenset(),
    fixed_values: dict[str, float] | None = None,
    max_iter: int = 200,
) -> Calibration:
    """Step 1 (DLT / homographies) then step 2 (LM). Distortion starts at zero.

    ``fixed_values`` gives values for fixed parameters (others keep their step-1 value, or 0
    for distortion terms). Raises :class:`heikkila_cli.model.dlt.DegenerateError` when the
    data cannot support a calibration.
    """
    from heikkila_cli.model.dlt import initialise

    fixed_values = dict(fixed_values or {})
    params0, poses0, report = initialise(
        [v.object for v in views], [v.image for v in views], sensor,
        {k: v for k, v in fixed_values.items() if k in ("s_u", "f", "u0", "v0")},
    )
    for name, value in fixed_values.items():
        params0[IDX[name]] = value
    result = refine(views, sensor, params0, poses0, fixed=fixed, max_iter=max_iter)
    return Calibration(params0, poses0, report, result)


@dataclass
class Rejection:
    view: str
    id: int
    residual_px: float
    round: int


def robust_sigma(residuals: Sequence[np.ndarray]) -> float:
    """σ of one residual coordinate from the median absolute deviation (1.4826·MAD)."""
    r = np.concatenate([np.asarray(x).reshape(-1) for x in residuals])
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def calibrate_rejecting_outliers(
    views: Sequence[ViewData],
    sensor: Sensor,
    fixed: set[str] | frozenset[str] = frozenset(),
    fixed_values: dict[str, float] | None = None,
    k: float = 4.0,
    max_rounds: int = 10,
    max_iter: int = 200,
) -> tuple[Calibration, list[ViewData], list[Rejection]]:
    """Calibrate, then reject points whose residual norm exceeds k·σ̂ and re-estimate, until
    the set of accepted points no longer changes.

    σ̂ is the robust σ (1.4826·MAD) of the residual coordinates of the accepted points, so a
    few blunders do not inflate it. Each round tests *every* point against the current
    estimate, so a good point rejected while blunders still pulled the fit comes back. For
    Gaussian noise a point exceeds 4σ̂ with probability exp(−8) ≈ 3·10⁻⁴. Returns the final
    calibration, the views it used and the rejected points.
    """
    from heikkila_cli.model.camera import project

    keep = [np.ones(v.n, dtype=bool) for v in views]
    cal = calibrate(views, sensor, fixed, fixed_values, max_iter=max_iter)
    current = list(views)
    rejected: list[Rejection] = []
    for rnd in range(1, max_rounds + 1):
        sigma = robust_sigma(cal.result.residuals)
        if sigma <= 0:
            break
        new_keep = []
        norms_all = []
        for v, (rvec, t) in zip(views, cal.result.poses):
            r = v.image - project(v.object, rvec, t, cal.result.params, sensor)
            norms = np.linalg.norm(r, axis=1)
            norms_all.append(norms)
            new_keep.append(norms <= k * sigma)
        if all(np.array_equal(a, b) for a, b in zip(keep, new_keep)):
            break
        keep = new_keep
        current = [
            ViewData(v.name, v.ids[m], v.object[m], v.image[m], None if v.normal is None else v.normal[m])
            for v, m in zip(views, keep)
        ]
        rejected = [
            Rejection(v.name, int(v.ids[i]), float(n[i]), rnd)
            for v, m, n in zip(views, keep, norms_all)
            for i in np.flatnonzero(~m)
        ]
        cal = calibrate(current, sensor, fixed, fixed_values, max_iter=max_iter)
    return cal, current, rejected

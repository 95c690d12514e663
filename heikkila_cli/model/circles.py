"""Step 3 (§2.3): the bias of circular control points, vectorised over all points.

A circular dot of radius ρ, centre C and unit normal n (target coordinates, mm) is seen
through the camera as a blob whose measured centre (ellipse fit, centre of gravity) is not
the projection of C. Two models of the offset Δ = (measured centre) − (projection of C),
in pixels, are implemented; eq 17's correction is then U' = U − Δ.

``ellipse`` — the paper, faithfully (eqs 11–17, with ``docs/ERRATA.md``): the centre of
    the ellipse that the circle projects to in the *undistorted* metric image plane (eq 15)
    minus the projected circle centre (eq 16), converted to pixels by eq 17's
    (D_u·s_u, D_v) factors. It ignores lens distortion.

``centroid`` — exact for a centroid detector: the area centroid, in pixels, of the image
    of the circle through the full camera model *including distortion* (eqs 1–6), minus
    the projection of C. Computed by Green's theorem on the projected rim, θ ↦ u(θ), with
    the trapezoid rule in θ; the integrand is smooth and periodic, so the error decays
    exponentially with the number of samples, which is doubled until two successive
    results agree to ``tol`` pixels.

Other models can be registered (:func:`register_bias_model`); step 3 resolves the model's
name once to its :class:`BiasModel`. Independent reference implementations (the image conic,
a polygon centroid) that the tests check these against live in ``tests/reference_circles.py``.

Conventions: rotation R maps target to camera coordinates, x_c = R·X + t (eq 1). Pose
arguments ``R`` may be one (3, 3) matrix or one per point (N, 3, 3), ``t`` (3,) or (N, 3);
``radius`` a scalar or (N,). Metric image coordinates (ũ, ṽ) in mm, offsets in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from heikkila_cli.model.camera import IDX, Sensor, distort, distort_jacobian, metric_to_pixels, pixel_scale
from heikkila_cli.model.rotation import matrix_from_rvec



# ---------------------------------------------------------------------------- helpers


def _broadcast_pose(R, t, n: int) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    R = np.broadcast_to(R, (n, 3, 3)) if R.ndim == 2 else R.reshape(n, 3, 3)
    t = np.broadcast_to(t, (n, 3)) if t.ndim == 1 else t.reshape(n, 3)
    return R, t


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def plane_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (e1, e2), each (N, 3), spanning the plane perpendicular to each normal.

    e1 × e2 = n. Deterministic: e1 is the component of the coordinate axis least aligned
    with n that is perpendicular to n.
    """
    n = _unit(np.asarray(normals, dtype=float).reshape(-1, 3))
    axis = np.zeros_like(n)
    axis[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0
    e1 = _unit(axis - np.sum(axis * n, axis=1, keepdims=True) * n)
    e2 = np.cross(n, e1)
    return e1, e2


def _inputs(centres, normals, radius, R, t):
    C = np.asarray(centres, dtype=float).reshape(-1, 3)
    n_pts = len(C)
    nrm = np.asarray(normals, dtype=float)
    nrm = _unit(np.broadcast_to(nrm, (n_pts, 3)) if nrm.ndim == 1 else nrm.reshape(n_pts, 3))
    rho = np.broadcast_to(np.asarray(radius, dtype=float), (n_pts,))
    R, t = _broadcast_pose(R, t, n_pts)
    return C, nrm, rho, R, t


# ---------------------------------------------------------------------------- the paper: eqs 11–17


def cone_frame(centres, normals, radius, R, t):
    """Eq 12's rotation and eq 11's cone parameters for each dot.

    Ω₁ is centred at the camera focus with its Z axis along the dot plane's normal (signed
    so that the plane lies at Z = d > 0). Returns ``a`` (N, 3, 3), the matrix of eq 12
    (X = a·x, x in camera coordinates), and α, β, γ (N,) of eq 11: in Ω₁ the circle is
    centred at (α·d, β·d, d) with radius γ·d.
    """
    C, nrm, rho, R, t = _inputs(centres, normals, radius, R, t)
    c_cam = np.einsum("nij,nj->ni", R, C) + t  # the dot centre in camera coordinates
    n_cam = np.einsum("nij,nj->ni", R, nrm)
    d = np.sum(n_cam * c_cam, axis=1)
    sign = np.where(d < 0, -1.0, 1.0)
    n_cam = n_cam * sign[:, None]
    d = d * sign
    e1, e2 = plane_basis(n_cam)
    a = np.stack([e1, e2, n_cam], axis=1)  # rows: the Ω₁ axes in camera coordinates
    alpha = np.sum(e1 * c_cam, axis=1) / d
    beta = np.sum(e2 * c_cam, axis=1) / d
    gamma = rho / d
    return a, alpha, beta, gamma


def conic_coefficients(a, alpha, beta, gamma, f):
    """The coefficients k, l, m, n, p, q, r, s, t under eq 14 (ERRATA.md), each (N,).

    The image of the cone (eq 13) in the plane z = f is
    (k·ũ + l·ṽ + m)² + (n·ũ + p·ṽ + q)² − (r·ũ + s·ṽ + t)² = 0, which is eq 14 expanded.
    """
    a11, a12, a13 = a[:, 0, 0], a[:, 0, 1], a[:, 0, 2]
    a21, a22, a23 = a[:, 1, 0], a[:, 1, 1], a[:, 1, 2]
    a31, a32, a33 = a[:, 2, 0], a[:, 2, 1], a[:, 2, 2]
    k = a11 - alpha * a31
    l = a12 - alpha * a32  # noqa: E741 - the paper's name
    m = (a13 - alpha * a33) * f
    n = a21 - beta * a31
    p = a22 - beta * a32
    q = (a23 - beta * a33) * f
    r = gamma * a31
    s = gamma * a32
    t = gamma * a33 * f
    return k, l, m, n, p, q, r, s, t


def ellipse_centre_eq15(k, l, m, n, p, q, r, s, t):  # noqa: E741
    """Eq 15 (with ERRATA's tp − qs): the ellipse centre (ũ_c, ṽ_c) in mm, (N, 2)."""
    kp_nl = k * p - n * l
    ks_lr = k * s - l * r
    ns_pr = n * s - p * r
    den = kp_nl**2 - ks_lr**2 - ns_pr**2
    uc = (kp_nl * (l * q - p * m) - ks_lr * (t * l - m * s) - ns_pr * (t * p - q * s)) / den
    vc = (kp_nl * (m * n - k * q) - ks_lr * (m * r - k * t) - ns_pr * (q * r - n * t)) / den
    return np.stack([uc, vc], axis=-1)


def circle_centre_eq16(k, l, m, n, p, q):  # noqa: E741
    """Eq 16: the projected circle centre (ũ₀, ṽ₀) in mm, (N, 2) — eq 15 with γ = 0."""
    kp_nl = k * p - n * l
    return np.stack([(l * q - p * m) / kp_nl, (m * n - k * q) / kp_nl], axis=-1)


def ellipse_centres(centres, normals, radius, R, t, f):
    """Eqs 11–16 for each dot: (ellipse centre, projected circle centre), each (N, 2) mm
    in the undistorted metric image plane."""
    a, alpha, beta, gamma = cone_frame(centres, normals, radius, R, t)
    k, l, m, n, p, q, r, s, tt = conic_coefficients(a, alpha, beta, gamma, f)  # noqa: E741
    return ellipse_centre_eq15(k, l, m, n, p, q, r, s, tt), circle_centre_eq16(k, l, m, n, p, q)


def ellipse_bias(centres, normals, radius, R, t, params, sensor: Sensor) -> np.ndarray:
    """The paper's step-3 offset in pixels, (N, 2): eq 17's (D_u·s_u·Δũ, D_v·Δṽ) with
    Δ = (eq 15) − (eq 16). Subtract it from the observations (U' = U − Δ)."""
    params = np.asarray(params, dtype=float)
    uc, u0 = ellipse_centres(centres, normals, radius, R, t, params[IDX["f"]])
    d = uc - u0
    su, sv = pixel_scale(params, sensor)
    return np.stack([su * d[:, 0], sv * d[:, 1]], axis=-1)


# ---------------------------------------------------------------------------- exact: area centroid


def _rim_pixels(C, e1, e2, rho, R, t, params, sensor, theta):
    """Pixels (N, M, 2) of the rim points C + ρ(cos θ e1 + sin θ e2) through eqs 1–6 and
    their derivatives d(u, v)/dθ (N, M, 2)."""
    f = params[IDX["f"]]
    c_cam = np.einsum("nij,nj->ni", R, C) + t
    a1 = np.einsum("nij,nj->ni", R, e1) * rho[:, None]
    a2 = np.einsum("nij,nj->ni", R, e2) * rho[:, None]
    cos, sin = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
    xc = c_cam[:, None, :] + cos * a1[:, None, :] + sin * a2[:, None, :]  # (N, M, 3)
    dxc = -sin * a1[:, None, :] + cos * a2[:, None, :]
    x, y, z = xc[..., 0], xc[..., 1], xc[..., 2]
    ut, vt = f * x / z, f * y / z
    dut = f * (dxc[..., 0] * z - x * dxc[..., 2]) / (z * z)
    dvt = f * (dxc[..., 1] * z - y * dxc[..., 2]) / (z * z)
    ud, vd = distort(ut, vt, params)
    jd = distort_jacobian(ut, vt, params)
    dud = jd[..., 0, 0] * dut + jd[..., 0, 1] * dvt
    dvd = jd[..., 1, 0] * dut + jd[..., 1, 1] * dvt
    u, v = metric_to_pixels(ud, vd, params, sensor)
    scale_u, scale_v = pixel_scale(params, sensor)
    return np.stack([u, v], axis=-1), np.stack([scale_u * dud, scale_v * dvd], axis=-1)


def _centroid_offsets(C, e1, e2, rho, R, t, params, sensor, n_samples: int, origin):
    """Area centroid of the projected rim minus ``origin`` (N, 2), trapezoid rule with
    ``n_samples`` points: A = ½∮(x dy − y dx), ∬x dA = ⅓∮x(x dy − y dx), same for y."""
    theta = 2.0 * np.pi * np.arange(n_samples) / n_samples
    uv, duv = _rim_pixels(C, e1, e2, rho, R, t, params, sensor, theta)
    rel = uv - origin[:, None, :]  # relative coordinates: no cancellation in the moments
    x, y = rel[..., 0], rel[..., 1]
    w = x * duv[..., 1] - y * duv[..., 0]
    area2 = np.sum(w, axis=1)  # 2A·(M / 2π)
    return (2.0 / 3.0) * np.stack([np.sum(x * w, axis=1), np.sum(y * w, axis=1)], axis=-1) / area2[:, None]


def _project_centres(C, R, t, params, sensor):
    f = params[IDX["f"]]
    xc = np.einsum("nij,nj->ni", R, C) + t
    ud, vd = distort(f * xc[:, 0] / xc[:, 2], f * xc[:, 1] / xc[:, 2], params)
    u, v = metric_to_pixels(ud, vd, params, sensor)
    return np.stack([u, v], axis=-1)


def centroid_bias(
    centres,
    normals,
    radius,
    R,
    t,
    params,
    sensor: Sensor,
    *,
    tol: float = 1e-7,
    n_start: int = 16,
    n_max: int = 4096,
    n_samples: int | None = None,
    return_samples: bool = False,
):
    """The exact step-3 offset in pixels, (N, 2): area centroid of the distorted image of
    each circle minus the projection of its centre (both through eqs 1–6).

    The number of rim samples starts at ``n_start`` and is doubled until the results for
    N and 2N agree to ``tol`` pixels for every dot (the 2N result is returned; with
    exponential convergence its own error is far below ``tol``). Raises ``ValueError`` if
    ``n_max`` is reached first (a dot behind or across the camera's focal plane).
    A given ``n_samples`` is used as it is, without the doubling: a function that is
    differentiated numerically must not switch N between nearby arguments.
    With ``return_samples`` returns (offsets, N used).
    """
    params = np.asarray(params, dtype=float)
    C, nrm, rho, R, t = _inputs(centres, normals, radius, R, t)
    e1, e2 = plane_basis(nrm)
    origin = _project_centres(C, R, t, params, sensor)
    if n_samples is not None:
        cur = _centroid_offsets(C, e1, e2, rho, R, t, params, sensor, int(n_samples), origin)
        return (cur, int(n_samples)) if return_samples else cur
    n = int(n_start)
    prev = _centroid_offsets(C, e1, e2, rho, R, t, params, sensor, n, origin)
    while True:
        n *= 2
        cur = _centroid_offsets(C, e1, e2, rho, R, t, params, sensor, n, origin)
        err = np.max(np.abs(cur - prev)) if len(C) else 0.0
        if err <= tol:
            break
        if n >= n_max or not np.isfinite(err):
            raise ValueError(f"centroid of the projected dots did not converge (change {err:.3g} px at N = {n})")
        prev = cur
    return (cur, n) if return_samples else cur


# ---------------------------------------------------------------------------- the models


@dataclass(frozen=True)
class BiasModel:
    """A model of the offset Δ of a dot's measured centre.

    ``offsets(centres, normals, radius, R, t, params, sensor, n_samples)`` → (N, 2) px, the
    arguments as in the module's conventions; ``n_samples`` None lets a model that
    integrates numerically choose its own accuracy. ``samples(...)`` (same arguments,
    without ``n_samples``) → the sample count such a model converged at: joint mode, which
    differentiates Δ numerically, fixes it at twice that. None for closed-form models."""

    name: str
    offsets: Callable
    samples: Callable | None = None


def _centroid(C, N, radius, R, t, params, sensor, n_samples=None):
    return centroid_bias(C, N, radius, R, t, params, sensor, n_samples=n_samples)


def _centroid_samples(C, N, radius, R, t, params, sensor):
    return centroid_bias(C, N, radius, R, t, params, sensor, return_samples=True)[1]


def _ellipse(C, N, radius, R, t, params, sensor, n_samples=None):
    return ellipse_bias(C, N, radius, R, t, params, sensor)


BIAS_MODELS: dict[str, BiasModel] = {}


def register_bias_model(model: BiasModel) -> BiasModel:
    """Make a model available by its name to step 3 (``correct-bias --model``, configs)."""
    from heikkila_cli import names

    BIAS_MODELS[model.name] = model
    if model.name not in names.BIAS_MODELS:
        names.BIAS_MODELS.append(model.name)
    return model


register_bias_model(BiasModel("centroid", _centroid, _centroid_samples))
register_bias_model(BiasModel("ellipse", _ellipse))


def bias_model(model: "str | BiasModel") -> BiasModel:
    """The model of a name (or the model itself); ValueError for an unknown name."""
    if isinstance(model, BiasModel):
        return model
    if model not in BIAS_MODELS:
        raise ValueError(f"unknown bias model {model!r} (expected one of {', '.join(BIAS_MODELS)})")
    return BIAS_MODELS[model]


def bias(model: "str | BiasModel", centres, normals, radius, R, t, params, sensor: Sensor, n_samples=None) -> np.ndarray:
    """Offsets (N, 2) in pixels of a bias model."""
    return bias_model(model).offsets(centres, normals, radius, R, t, params, sensor, n_samples)


def bias_views(model, views, poses, radius, params, sensor: Sensor, n_samples=None) -> list[np.ndarray]:
    """Offsets for several views at once, evaluated in one vectorised call.

    ``views``: objects with ``object`` (N_i, 3) and ``normal`` (N_i, 3); ``poses``: list of
    (R (3, 3), t (3,)). Returns one (N_i, 2) array per view.
    """
    counts = [len(v.object) for v in views]
    if sum(counts) == 0:
        return [np.zeros((0, 2)) for _ in views]
    C = np.concatenate([np.asarray(v.object, float).reshape(-1, 3) for v in views])
    nrm = np.concatenate([np.asarray(v.normal, float).reshape(-1, 3) for v in views])
    R = np.concatenate([np.broadcast_to(np.asarray(p[0], float), (c, 3, 3)) for p, c in zip(poses, counts)])
    t = np.concatenate([np.broadcast_to(np.asarray(p[1], float), (c, 3)) for p, c in zip(poses, counts)])
    out = bias(model, C, nrm, radius, R, t, params, sensor, n_samples)
    return np.split(out, np.cumsum(counts)[:-1])


# ---------------------------------------------------------------------------- step 3 as a procedure


@dataclass
class BiasIteration:
    """One cycle: the offsets evaluated with the parameters going in, and the estimate after."""

    offsets: list[np.ndarray]  # per view (N, 2) px
    result: object  # estimate.LMResult


@dataclass
class BiasCorrection:
    """Outcome of :func:`correct_bias`.

    ``offsets``: per view (N, 2) px, the Δ subtracted from the observations (recursive
    mode: evaluated with the parameters of the last cycle's start; joint mode: at the
    optimum). ``corrected``: the observations U' = U − Δ (eq 17 form). ``result``: the
    final estimate. ``iterations``: the cycles (recursive mode), first to last.
    """

    model: str
    mode: str
    offsets: list[np.ndarray]
    corrected: list
    result: object
    iterations: list[BiasIteration] = field(default_factory=list)
    n_samples: int | None = None


def _with_image(view, image):
    from dataclasses import replace

    return replace(view, image=np.asarray(image, float))


def _correct_bias_warped(views, sensor, params0, poses0, radii, model: BiasModel, iterations, fixed, max_iter,
                         board_warp):
    """Recursive step 3 on a bowed target: Δ at the dots of the bowed surface."""
    from heikkila_cli.model import warp
    from heikkila_cli.model.estimate import refine

    b = np.asarray(board_warp[0], float)
    extent = np.asarray(board_warp[1], float)
    params = np.asarray(params0, dtype=float).copy()
    poses = [(np.asarray(r, float).copy(), np.asarray(t, float).copy()) for r, t in poses0]
    cycles: list[BiasIteration] = []
    for _ in range(iterations):
        offs = []
        for v, rad, (rvec, t) in zip(views, radii, poses):
            X = warp.warped_points(v.object, b, extent)
            N = warp.warped_normals(v.object, v.normal, b, extent)
            offs.append(model.offsets(X, N, rad, matrix_from_rvec(rvec), t, params, sensor, None))
        corrected = [_with_image(v, v.image - o) for v, o in zip(views, offs)]
        result = refine(corrected, sensor, params, poses, fixed=fixed, max_iter=max_iter, board_warp=True,
                        warp0=b, warp_extent=extent)
        cycles.append(BiasIteration(offs, result))
        params, poses, b = result.params, result.poses, result.warp
    return BiasCorrection(model.name, "recursive", cycles[-1].offsets, corrected, cycles[-1].result, cycles)


def correct_bias(
    views,
    sensor: Sensor,
    params0,
    poses0,
    radius,
    *,
    model: "str | BiasModel" = "centroid",
    mode: str = "recursive",
    iterations: int = 1,
    fixed=frozenset(),
    max_iter: int = 200,
    board_warp=None,
) -> BiasCorrection:
    """Step 3: remove the bias of circular dots and re-estimate (step 2) from the current
    parameters.

    ``views``: ``estimate.ViewData`` with normals; ``params0``/``poses0``: the step-2
    estimate ((rvec, t) per view); ``radius``: dot radius in mm (scalar, or per view a
    scalar or (N,) array).

    ``mode="recursive"`` (the paper): evaluate Δ with the current parameters, correct the
    original observations U' = U − Δ, re-estimate; ``iterations`` repeats that cycle, each
    time evaluating Δ with the previous cycle's estimate.
    ``mode="joint"``: one estimation whose observation model is projection + Δ(params, pose)
    (the paper's "optimal in a least squares sense" option).

    ``board_warp``: (b (2,), extent (4,)) of a bowed planar target (``model.warp``): Δ is
    evaluated for each dot on the bowed surface (its centre moved, its normal the surface's),
    and the re-estimation keeps estimating the bow (recursive mode only).
    """
    from heikkila_cli.model.estimate import refine

    model = bias_model(model)
    if mode not in ("recursive", "joint"):
        raise ValueError(f"unknown mode {mode!r}")
    if iterations < 1:
        raise ValueError("iterations must be at least 1")
    for v in views:
        if v.normal is None:
            raise ValueError(f"view {v.name!r} has no point normals")
    radii = list(radius) if isinstance(radius, (list, tuple)) else [radius] * len(views)
    if board_warp is not None:
        if mode != "recursive":
            raise ValueError("a bowed target (board warp) needs the recursive mode")
        return _correct_bias_warped(views, sensor, params0, poses0, radii, model, iterations, fixed, max_iter,
                                    board_warp)
    params = np.asarray(params0, dtype=float).copy()
    poses = [(np.asarray(r, float).copy(), np.asarray(t, float).copy()) for r, t in poses0]

    def offsets_for(p, ps, n_samples=None):
        out = []
        for v, rad, (rvec, t) in zip(views, radii, ps):
            out.append(model.offsets(v.object, v.normal, rad, matrix_from_rvec(rvec), t, p, sensor, n_samples or None))
        return out

    if mode == "joint":
        n_samples = None
        if model.samples is not None:
            # fix N once (twice the converged count) so the numerical derivatives are smooth
            n_samples = 0
            for v, rad, (rvec, t) in zip(views, radii, poses):
                n = model.samples(v.object, v.normal, rad, matrix_from_rvec(rvec), t, params, sensor)
                n_samples = max(n_samples, 2 * n)

        def offset_fn(k, p, rvec, t):
            return model.offsets(views[k].object, views[k].normal, radii[k], matrix_from_rvec(rvec), t, p, sensor,
                                 n_samples)

        result = refine(views, sensor, params, poses, fixed=fixed, offset_fn=offset_fn, max_iter=max_iter)
        offs = offsets_for(result.params, result.poses, n_samples)
        corrected = [_with_image(v, v.image - o) for v, o in zip(views, offs)]
        return BiasCorrection(model.name, mode, offs, corrected, result, [BiasIteration(offs, result)], n_samples)

    cycles: list[BiasIteration] = []
    for _ in range(iterations):
        offs = offsets_for(params, poses)
        corrected = [_with_image(v, v.image - o) for v, o in zip(views, offs)]
        result = refine(corrected, sensor, params, poses, fixed=fixed, max_iter=max_iter)
        cycles.append(BiasIteration(offs, result))
        params, poses = result.params, result.poses
    return BiasCorrection(model.name, mode, cycles[-1].offsets, corrected, cycles[-1].result, cycles)

"""Step 1 (§2.1): linear initial estimates.

* 3-D targets: the DLT of eqs 7–8 with Faugeras and Toscani's singularity-free constraint
  a31² + a32² + a33² = 1, decomposed (eq 9, RQ form without the linear-distortion terms
  b1, b2) into f, s_u, u0, v0 and the pose.
* Coplanar targets: a homography per view; with the principal point at the image centre the
  orthogonality of the rotation's first two columns gives f·D_u·s_u and f·D_v (two equations
  per view, least squares over all views), then each view's pose from its homography.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heikkila_cli.model.camera import IDX, N_INTRINSICS, Sensor
from heikkila_cli.model.rotation import rvec_from_matrix

PLANARITY_TOL = 1e-6  # smallest / largest singular value of centred points below this: coplanar


class DegenerateError(ValueError):
    """The data cannot support the estimate (too few points, collinear, coplanar where a 3-D
    target is needed …). The message says what is wrong."""


@dataclass
class PointSetShape:
    rank: int  # 1: collinear (or a single point), 2: coplanar, 3: 3-D
    origin: np.ndarray  # centroid
    basis: np.ndarray  # (3, 3) orthonormal columns, e3 the plane normal when rank 2


def point_set_shape(points: np.ndarray) -> PointSetShape:
    """Rank of a set of 3-D points (1 collinear, 2 coplanar, 3 spatial) and its principal axes."""
    X = np.asarray(points, dtype=float)
    origin = X.mean(axis=0)
    centred = X - origin
    _, s, vt = np.linalg.svd(centred, full_matrices=len(X) < 3)
    s = np.concatenate([s, np.zeros(3 - len(s))])
    if s[0] <= 0:
        return PointSetShape(0, origin, np.eye(3))
    rel = s / s[0]
    rank = 1 + int(rel[1] > PLANARITY_TOL) + int(rel[2] > PLANARITY_TOL)
    basis = vt.T.copy()
    if np.linalg.det(basis) < 0:
        basis[:, 2] *= -1
    return PointSetShape(rank, origin, basis)


def _normalisation(points: np.ndarray) -> np.ndarray:
    """Similarity that moves points (N, d) to their centroid and scales to mean distance √d."""
    d = points.shape[1]
    c = points.mean(axis=0)
    scale = np.sqrt(d) / max(np.mean(np.linalg.norm(points - c, axis=1)), 1e-300)
    T = np.eye(d + 1)
    T[:d, :d] *= scale
    T[:d, d] = -scale * c
    return T


def dlt(object_points: np.ndarray, image_points: np.ndarray) -> np.ndarray:
    """The 3×4 DLT matrix A of eq 7 from ≥ 6 non-coplanar points, with ‖(a31, a32, a33)‖ = 1.

    The constrained least-squares problem min ‖L·a‖ subject to the constraint is solved by
    eliminating the nine unconstrained entries and taking the eigenvector of the smallest
    eigenvalue for (a31, a32, a33). Coordinates are normalised first (Hartley); the constraint
    is invariant to the image normalisation and becomes a rescaling under the object one.
    """
    X = np.asarray(object_points, dtype=float)
    uv = np.asarray(image_points, dtype=float)
    n = X.shape[0]
    if n < 6:
        raise DegenerateError(f"the DLT needs at least 6 points, got {n}")
    shape = point_set_shape(X)
    if shape.rank < 3:
        raise DegenerateError("the DLT needs non-coplanar points (this view's points are coplanar)")
    Tx = _normalisation(X)
    Tu = _normalisation(uv)
    Xh = np.hstack([X, np.ones((n, 1))]) @ Tx.T
    uvn = (np.hstack([uv, np.ones((n, 1))]) @ Tu.T)[:, :2]
    # rows of L for a = [a1 (4), a2 (4), a3 (4)]: a1·X − u·a3·X = 0, a2·X − v·a3·X = 0
    L = np.zeros((2 * n, 12))
    L[0::2, 0:4] = Xh
    L[0::2, 8:12] = -uvn[:, :1] * Xh
    L[1::2, 4:8] = Xh
    L[1::2, 8:12] = -uvn[:, 1:2] * Xh
    # constrained part after normalisation: a3n[:3] relates to a31..a33 through Tx's scale,
    # a uniform factor, so the unit-norm constraint still fixes only the overall scale.
    cons = [8, 9, 10]
    free = [i for i in range(12) if i not in cons]
    L1, L2 = L[:, free], L[:, cons]
    # a_free = −L1⁺ L2 a_cons;  minimise a_consᵀ L2ᵀ (I − L1 L1⁺) L2 a_cons
    q, _ = np.linalg.qr(L1)
    L2r = L2 - q @ (q.T @ L2)
    w, v = np.linalg.eigh(L2r.T @ L2r)
    a_cons = v[:, 0]
    a_free = -np.linalg.lstsq(L1, L2 @ a_cons, rcond=None)[0]
    a = np.zeros(12)
    a[cons] = a_cons
    a[free] = a_free
    An = a.reshape(3, 4)
    A = np.linalg.solve(Tu, An @ Tx)
    A /= np.linalg.norm(A[2, :3])
    w_depth = np.hstack([X, np.ones((n, 1))]) @ A[2]
    if np.mean(w_depth) < 0:
        A = -A
    return A


def rq3(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = K·Q with K upper triangular and Q orthogonal (3 × 3), from numpy's QR of the
    row-reversed transpose: with P the exchange matrix, (P·M)ᵀ = Q'·R' gives
    M = (P·R'ᵀ·P)·(P·Q'ᵀ). The signs of K's diagonal are left to the caller (numpy's QR,
    like LAPACK's RQ, fixes none), so scipy.linalg (≈ 0.1 s to import) is not needed here."""
    Qp, Rp = np.linalg.qr(M[::-1].T)
    return Rp.T[::-1, ::-1].copy(), Qp.T[::-1].copy()


def decompose_dlt(A: np.ndarray, sensor: Sensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq 9 without linear distortion: A = λ·K·[R | t] → (s_u, f, u0, v0), R, t.

    K = [[f·D_u·s_u, skew, u0], [0, f·D_v, v0], [0, 0, 1]]; the skew the data imply is
    dropped (the paper's b1, b2 are left out as negligible). Returns (params (9,) with the
    distortion terms 0, R (3, 3), t (3,)).
    """
    M = A[:, :3]
    K, Q = rq3(M)
    signs = np.sign(np.diag(K))
    signs[signs == 0] = 1.0
    D = np.diag(signs)
    K = K @ D
    R = D @ Q
    lam = K[2, 2]
    K = K / lam
    t = np.linalg.solve(K, A[:, 3]) / lam
    if np.linalg.det(R) < 0:
        raise DegenerateError("the image points are mirrored relative to the target (left-handed projection)")
    fx, fy = K[0, 0], K[1, 1]
    params = np.zeros(N_INTRINSICS)
    params[IDX["f"]] = fy / sensor.Dv
    params[IDX["s_u"]] = (fx / fy) * (sensor.Dv / sensor.Du)
    params[IDX["u0"]] = K[0, 2]
    params[IDX["v0"]] = K[1, 2]
    return params, R, t


def homography(plane_xy: np.ndarray, image_points: np.ndarray) -> np.ndarray:
    """Least-squares homography mapping plane (x, y) to pixels, (3, 3) with H[2, 2] = 1
    (:func:`homographies` of one view)."""
    return homographies([plane_xy], [image_points])[0]


SVD_BLOCK_VALUES = 2_000_000  # entries of the (2n, 9) systems in one batched SVD (≈ 16 MB, 3× with U)


def homographies(planes_xy: list[np.ndarray], images: list[np.ndarray]) -> np.ndarray:
    """Homographies (V, 3, 3), H[2, 2] = 1, mapping each view's plane (x, y) to its pixels:
    Hartley's normalised DLT (both point sets moved to their centroid and scaled to a mean
    distance of √2, H the right singular vector of the smallest singular value), batched
    SVDs of blocks of views of at most :data:`SVD_BLOCK_VALUES` matrix entries (views with
    fewer points are padded with zero rows, which leave the singular vectors unchanged; a
    batched SVD decomposes each matrix on its own, so any blocking gives the same bits, in a
    block's memory instead of all views'). The algebraic least squares: on exact data it is
    exact, with noise it is the start that step 2 refines."""
    counts = np.array([len(p) for p in planes_xy], dtype=np.intp)
    if len(counts) == 0:
        return np.zeros((0, 3, 3))
    if counts.min() < 4:
        raise DegenerateError(f"a homography needs at least 4 points, got {int(counts.min())}")
    V, n = len(counts), int(counts.max())
    valid = np.arange(n)[None, :] < counts[:, None]
    P, Q = np.zeros((V, n, 2)), np.zeros((V, n, 2))
    P[valid] = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in planes_xy])
    Q[valid] = np.concatenate([np.asarray(q, dtype=np.float64).reshape(-1, 2) for q in images])

    def normalise(X):
        c = X.sum(axis=1) / counts[:, None]
        d = np.where(valid, np.linalg.norm(X - c[:, None, :], axis=2), 0.0).sum(axis=1) / counts
        s = np.sqrt(2.0) / np.maximum(d, 1e-300)
        T = np.zeros((V, 3, 3))
        T[:, 0, 0] = T[:, 1, 1] = s
        T[:, :2, 2] = -s[:, None] * c
        T[:, 2, 2] = 1.0
        return np.where(valid[:, :, None], (X - c[:, None, :]) * s[:, None, None], 0.0), T

    (x, Tp), (u, Tq) = normalise(P), normalise(Q)
    del P, Q
    sv, vt = np.empty((V, 9)), np.empty((V, 9, 9))
    block = max(1, SVD_BLOCK_VALUES // (18 * n))  # views per batched SVD: bounded memory, few calls
    for a in range(0, V, block):
        b = min(V, a + block)
        one = valid[a:b].astype(np.float64)
        zero = np.zeros_like(one)
        xs, ys, us, vs = x[a:b, :, 0], x[a:b, :, 1], u[a:b, :, 0], u[a:b, :, 1]
        A = np.concatenate([np.stack([xs, ys, one, zero, zero, zero, -us * xs, -us * ys, -us], axis=2),
                            np.stack([zero, zero, zero, xs, ys, one, -vs * xs, -vs * ys, -vs], axis=2)], axis=1)
        _, sv[a:b], vt[a:b] = np.linalg.svd(A, full_matrices=False)
        del A
    if np.any(sv[:, -2] <= 1e-10 * sv[:, 0]):
        raise DegenerateError("the points do not determine a homography (collinear?)")
    Hn = vt[:, -1, :].reshape(V, 3, 3)
    H = np.linalg.solve(Tq, Hn @ Tp)
    if not np.all(np.isfinite(H)) or np.any(np.abs(H[:, 2, 2]) < 1e-300):
        raise DegenerateError("the points do not determine a homography (collinear?)")
    return H / H[:, 2:3, 2:3]


def planar_focal_lengths(homographies: list[np.ndarray], u0: float, v0: float) -> tuple[float, float]:
    """fx, fy (pixels) from homographies with the principal point known and zero skew.

    With K⁻¹·H = [r1 r2 t]·λ, r1·r2 = 0 and |r1| = |r2| give two equations per view that are
    linear in (1/fx², 1/fy²).
    """
    C = np.array([[1.0, 0.0, -u0], [0.0, 1.0, -v0], [0.0, 0.0, 1.0]])
    G = C @ np.asarray(homographies, dtype=np.float64).reshape(-1, 3, 3)  # principal point at the origin
    h1, h2 = G[:, :, 0], G[:, :, 1]
    # h1ᵀ ω h2 = 0 and h1ᵀ ω h1 = h2ᵀ ω h2 with ω = diag(a, b, 1), a = 1/fx², b = 1/fy²
    rows = np.stack([h1[:, :2] * h2[:, :2], h1[:, :2] ** 2 - h2[:, :2] ** 2], axis=1)
    rhs = np.stack([-h1[:, 2] * h2[:, 2], -(h1[:, 2] ** 2 - h2[:, 2] ** 2)], axis=1)
    A = rows.reshape(-1, 2)
    b = rhs.reshape(-1)
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    sol, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    sol /= scale
    if not np.all(np.isfinite(sol)) or np.any(sol <= 0):
        raise DegenerateError("the views' homographies do not determine the focal length")
    return float(1.0 / np.sqrt(sol[0])), float(1.0 / np.sqrt(sol[1]))


def zhang_intrinsics(homographies: list[np.ndarray]) -> tuple[float, float, float, float]:
    """fx, fy, u0, v0 (pixels) from ≥ 2 homographies, Zhang's closed form with zero skew.

    With ω = K⁻ᵀK⁻¹ = [[a, 0, d], [0, b, e], [d, e, c]] (zero skew), h1ᵀωh2 = 0 and
    h1ᵀωh1 = h2ᵀωh2 are linear in (a, b, c, d, e); ω is the null vector of the stacked rows.
    Then u0 = −d/a, v0 = −e/b, λ = c − d²/a − e²/b, fx = √(λ/a), fy = √(λ/b). Independent of
    :func:`planar_focal_lengths`, which fixes the principal point at the image centre.
    """
    rows = []

    def v(h, k):
        return np.array([h[0] * k[0], h[1] * k[1], h[2] * k[2], h[0] * k[2] + h[2] * k[0], h[1] * k[2] + h[2] * k[1]])

    # condition: scale pixels so that entries are of order 1
    s = max(max(abs(H[0, 2]), abs(H[1, 2])) for H in homographies) or 1.0
    N = np.diag([1.0 / s, 1.0 / s, 1.0])
    for H in homographies:
        G = N @ H
        h1, h2 = G[:, 0], G[:, 1]
        rows.append(v(h1, h2))
        rows.append(v(h1, h1) - v(h2, h2))
    M = np.asarray(rows)
    if len(M) < 4:
        raise DegenerateError("Zhang's closed form needs at least two views")
    _, sv, vt = np.linalg.svd(M)
    a, b, c, d, e = vt[-1]
    if a < 0:
        a, b, c, d, e = -a, -b, -c, -d, -e
    if not (a > 0 and b > 0):
        raise DegenerateError("the views' homographies do not determine the intrinsics (closed form)")
    u0, v0 = -d / a, -e / b
    lam = c - d * d / a - e * e / b
    if not lam > 0:
        raise DegenerateError("the views' homographies do not determine the intrinsics (closed form)")
    fx, fy = np.sqrt(lam / a), np.sqrt(lam / b)
    return float(fx * s), float(fy * s), float(u0 * s), float(v0 * s)


def pose_from_homography(H: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (3, 3), t (3,) of a plane z = 0 from its homography and the camera matrix K."""
    R, t = poses_from_homographies(np.asarray(H, float)[None], K)
    return R[0], t[0]


def poses_from_homographies(Hs: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (V, 3, 3), t (V, 3) of planes z = 0 from their homographies (V, 3, 3) and K:
    K⁻¹·H = λ·[r1 r2 t] with λ the mean of 1/|column 1| and 1/|column 2|, the sign that puts
    the plane's origin in front, and R the nearest rotation to [r1 r2 r1 × r2] (SVD)."""
    G = np.linalg.solve(K[None], Hs)
    lam = 0.5 * (1.0 / np.linalg.norm(G[:, :, 0], axis=1) + 1.0 / np.linalg.norm(G[:, :, 1], axis=1))
    lam = np.where(G[:, 2, 2] * lam < 0, -lam, lam)  # the plane origin must be in front of the camera
    r1, r2, t = G[:, :, 0] * lam[:, None], G[:, :, 1] * lam[:, None], G[:, :, 2] * lam[:, None]
    r3 = np.stack([r1[:, 1] * r2[:, 2] - r1[:, 2] * r2[:, 1], r1[:, 2] * r2[:, 0] - r1[:, 0] * r2[:, 2],
                   r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]], axis=1)
    u, _, vt = np.linalg.svd(np.stack([r1, r2, r3], axis=2))
    R = u @ vt
    if np.any(np.linalg.det(R) < 0):
        raise DegenerateError("the image points are mirrored relative to the target (left-handed projection)")
    return R, t


def _plane_homographies(views_object, views_image, shapes, which) -> np.ndarray:
    """Homographies of the coplanar views ``which``, with the target points expressed in
    their plane's frame."""
    return homographies([(views_object[i] - shapes[i].origin) @ shapes[i].basis[:, :2] for i in which],
                        [views_image[i] for i in which])


def camera_matrix(params: np.ndarray, sensor: Sensor) -> np.ndarray:
    """Pinhole K in pixels (fx = f·D_u·s_u, fy = f·D_v) from an intrinsic vector."""
    f, s_u = params[IDX["f"]], params[IDX["s_u"]]
    return np.array(
        [[f * sensor.Du * s_u, 0.0, params[IDX["u0"]]], [0.0, f * sensor.Dv, params[IDX["v0"]]], [0.0, 0.0, 1.0]]
    )


def initialise(
    views_object: list[np.ndarray],
    views_image: list[np.ndarray],
    sensor: Sensor,
    fixed_values: dict[str, float] | None = None,
    method: str = "homographies",
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]], dict]:
    """Step 1 for a set of views: intrinsics (distortion 0) and one pose per view.

    Views with 3-D point sets use the DLT; coplanar ones homographies: with ``method``
    "homographies" the principal point at the image centre and f from the rotations'
    orthogonality (:func:`planar_focal_lengths`; Zhang's closed form when that fails, then
    the nominal focal length), with "zhang" Zhang's closed form with zero skew
    (:func:`zhang_intrinsics`), an independent second start. ``fixed_values``
    (e.g. ``{"s_u": 1.0}``) override the linear estimates. Returns (params, [(rvec, t)],
    report) and raises :class:`DegenerateError` with the reason when the data cannot
    support an estimate.
    """
    fixed_values = dict(fixed_values or {})
    shapes = _shapes(views_object)
    for i, (s, X) in enumerate(zip(shapes, views_object)):
        if len(X) < 4:
            raise DegenerateError(f"view {i}: {len(X)} points, at least 4 are needed")
        if s.rank < 2:
            raise DegenerateError(f"view {i}: all points are collinear")
    spatial = [i for i, s in enumerate(shapes) if s.rank == 3]
    planar = [i for i, s in enumerate(shapes) if s.rank == 2]
    report: dict = {"spatial_views": len(spatial), "planar_views": len(planar)}
    params = np.zeros(N_INTRINSICS)
    dlt_results, dlt_matrices = {}, {}
    Hs = _plane_homographies(views_object, views_image, shapes, planar) if planar else None
    for i in spatial:
        if len(views_object[i]) < 6:
            raise DegenerateError(f"view {i}: a 3-D view needs at least 6 points, got {len(views_object[i])}")
        A = dlt_matrices[i] = dlt(views_object[i], views_image[i])
        dlt_results[i] = decompose_dlt(A, sensor)
    if spatial:
        est = np.median(np.stack([dlt_results[i][0] for i in spatial]), axis=0)
        params[:] = est
        report["method"] = "dlt"
    else:
        if len(planar) < 2:
            raise DegenerateError(
                "a single view of a coplanar target cannot determine the intrinsics: "
                "give several views at different tilts, or a 3-D target"
            )
        u0 = fixed_values.get("u0", (sensor.width - 1) / 2.0)
        v0 = fixed_values.get("v0", (sensor.height - 1) / 2.0)
        if method == "zhang":
            fx, fy, zu, zv = zhang_intrinsics(Hs)
            u0 = fixed_values.get("u0", zu)
            v0 = fixed_values.get("v0", zv)
            report["method"] = "zhang"
        elif method != "homographies":
            raise ValueError(f"unknown initialisation method {method!r}")
        else:
            try:
                fx, fy = planar_focal_lengths(Hs, u0, v0)
                report["method"] = "homographies"
            except DegenerateError:
                try:
                    fx, fy, zu, zv = zhang_intrinsics(Hs)
                    u0 = fixed_values.get("u0", zu)
                    v0 = fixed_values.get("v0", zv)
                    report["method"] = "zhang"
                except DegenerateError:
                    if sensor.nominal_focal_mm is None and "f" not in fixed_values:
                        raise DegenerateError(
                            "the views are too close to parallel to determine the focal length, and the "
                            "camera config gives no nominal_focal_mm"
                        ) from None
                    f_nom = fixed_values.get("f", sensor.nominal_focal_mm)
                    fx, fy = f_nom * sensor.Du, f_nom * sensor.Dv
                    report["method"] = "homographies+nominal-focal"
        params[IDX["f"]] = fy / sensor.Dv
        params[IDX["s_u"]] = (fx / fy) * (sensor.Dv / sensor.Du)
        params[IDX["u0"]], params[IDX["v0"]] = u0, v0
    for name, value in fixed_values.items():
        params[IDX[name]] = value
    K = camera_matrix(params, sensor)
    poses: list = [None] * len(views_object)
    for i in spatial:
        # pose with the common K: A·diag… ≈ K[R|t] ⇒ [R|t] ∝ K⁻¹A
        G = np.linalg.solve(K, dlt_matrices[i])
        scale = np.cbrt(np.linalg.det(G[:, :3]))
        G = G / scale
        u, _, vt = np.linalg.svd(G[:, :3])
        poses[i] = (rvec_from_matrix(u @ vt), G[:, 3])
    if planar:
        Rp, tp = poses_from_homographies(Hs, K)
        E = np.stack([shapes[i].basis for i in planar])
        o = np.stack([shapes[i].origin for i in planar])
        R = Rp @ E.transpose(0, 2, 1)  # the target frame's pose: X = o + E·[x, y, 0] ⇒ R = Rp·Eᵀ, t = tp − R·o
        t = tp - np.einsum("vij,vj->vi", R, o)
        for k, i in enumerate(planar):
            poses[i] = (rvec_from_matrix(R[k]), t[k])
    return params, poses, report


def _shapes(views_object: list[np.ndarray]) -> list[PointSetShape]:
    """:func:`point_set_shape` of each view, computed once for views with the same points."""
    seen: dict[tuple, PointSetShape] = {}
    out = []
    for X in views_object:
        X = np.ascontiguousarray(X, dtype=float)
        key = (X.shape, X.tobytes())
        if key not in seen:
            seen[key] = point_set_shape(X)
        out.append(seen[key])
    return out

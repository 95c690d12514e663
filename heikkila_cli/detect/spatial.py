"""Identification of 3-D targets (points-3d, multi-grid): which dot is which control point.

Seeded (:func:`identify_seeded`): the user names ≥ 6 dots (id → rough pixel position).

1. Each seed snaps to the nearest dot candidate within half the local dot spacing.
2. Growth: the projection is estimated from the assigned points (the DLT of
   :func:`heikkila_cli.model.dlt.dlt`; with fewer than 6 points, a pose with the camera's
   nominal intrinsics), every control point next to an assigned one (in object space) is
   predicted — the DLT's projection plus the mean residual of its assigned neighbours, which
   follows lens distortion locally — and takes the nearest dot within ``GROW_TOL`` of the
   local spacing; assigned points that disagree with their neighbours are released. This
   repeats until the assignment is stable.
3. The full camera model (steps 1–2 of the calibration: DLT, then Levenberg–Marquardt with
   distortion) is fitted to the assignment, every control point facing the camera is
   predicted through it and takes the nearest dot within ``MODEL_TOL`` of the spacing; this
   repeats until stable.
4. Verification: most of the control points predicted inside the image must have a dot,
   the fit's residuals must be small against the dot spacing, and every seed must sit on
   the dot finally assigned to its id. When that fails, the identification is repeated
   without each seed in turn; a seed whose removal leaves a verified assignment that puts
   its id elsewhere is named in the failure reason. A wrong seed therefore fails the view
   with a reason; it never yields a silently wrong assignment.

Unseeded (:func:`identify_multigrid`, multi-grid targets only): the planar lattices of dots
are found one by one (:func:`heikkila_cli.detect.grid.find_lattices`); every assignment of
lattices to faces, with each of the placements of a face's grid in its lattice (the grid's
symmetries), is scored by the residual of one DLT over all faces; the best few are refined
and verified as in steps 3–4. A unique verified assignment is taken; two that verify
equally (a target with a rotational symmetry) are rejected as ambiguous.

Pure numpy / scipy / OpenCV; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import permutations, product

import numpy as np
from scipy.spatial import cKDTree

from heikkila_cli.model.camera import Sensor

SNAP = 0.5  # a seed takes the nearest dot within this fraction of the local dot spacing
GROW_TOL = 0.3  # growth: nearest dot within this fraction of the local spacing
MODEL_TOL = 0.25  # with the fitted camera model
NEIGHBOUR = 1.6  # object-space neighbourhood, in target nearest-neighbour distances
MIN_COVERAGE = 0.8  # verified: at least this fraction of the points predicted in frame have a dot
MAX_RMS = 0.04  # verified: fit RMS (of the candidates' rough centres) below this fraction of the
MAX_RMS_PX = 0.8  # median dot spacing, or below this many pixels
MAX_HYPOTHESES = 20000  # unseeded: assignments of lattices to faces scored by the DLT
REFINE_TOP = 6  # unseeded: best-scored assignments refined and verified
MAX_ROUNDS = 200


@dataclass
class SpatialMatch:
    """Result of a 3-D identification.

    ``index`` (N,): candidate index per target point (id order of ``target.ids()``), −1 where
    no dot was assigned; None when the identification failed (``reason``). ``rms_px``: RMS
    residual of the camera model fitted to the candidate centres; ``params``/``pose``: that
    model. ``seed_error`` maps a seed id to the distance (px) from its given position to the
    dot finally assigned to it. ``retry``: a finer candidate search might help.
    """

    index: np.ndarray | None
    reason: str | None = None
    rms_px: float = float("nan")
    params: np.ndarray | None = None
    pose: tuple | None = None
    n_predicted: int = 0
    seed_error: dict = field(default_factory=dict)
    retry: bool = False
    method: str = ""


class _Fail(Exception):
    def __init__(self, reason: str, retry: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.retry = retry


# ---------------------------------------------------------------------------- context


class _Context:
    """Target geometry and dot candidates, with the neighbourhoods both sides need."""

    def __init__(self, centre, target, sensor: Sensor):
        self.C = np.asarray(centre, float).reshape(-1, 2)
        self.X = np.asarray(target.object_points(), float)
        self.normals = np.asarray(target.normals(), float)
        self.ids = np.asarray(target.ids())
        self.row_of = {int(i): r for r, i in enumerate(self.ids)}
        self.one_sided = bool(getattr(target, "one_sided", False))
        self.sensor = sensor
        self.n = len(self.X)
        self.tree = cKDTree(self.C) if len(self.C) else None
        if len(self.C) >= 2:
            d, _ = self.tree.query(self.C, k=2)
            self.spacing = d[:, 1]
        else:
            self.spacing = np.full(len(self.C), np.inf)
        xt = cKDTree(self.X)
        d, _ = xt.query(self.X, k=2)
        self.obj_step = float(np.median(d[:, 1]))
        nb = xt.query_ball_point(self.X, NEIGHBOUR * self.obj_step)
        width = max(len(v) for v in nb)
        self.nb = -np.ones((self.n, width), dtype=int)
        self.nb_d = np.full((self.n, width), np.inf)
        for i, v in enumerate(nb):
            v = [j for j in v if j != i]
            self.nb[i, : len(v)] = v
            self.nb_d[i, : len(v)] = np.linalg.norm(self.X[v] - self.X[i], axis=1)

    def nearest(self, pred):
        """Nearest candidate (index, distance, local spacing) to each predicted point (K, 2)."""
        ok = np.all(np.isfinite(pred), axis=1)
        idx = np.full(len(pred), -1)
        dist = np.full(len(pred), np.inf)
        if self.tree is not None and np.any(ok):
            d, i = self.tree.query(pred[ok])
            idx[ok] = i
            dist[ok] = d
        sp = np.where(idx >= 0, self.spacing[np.maximum(idx, 0)], np.inf)
        return idx, dist, sp


def _project_A(A, X):
    h = np.hstack([X, np.ones((len(X), 1))]) @ A.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[:, :2] / h[:, 2:3]
    uv[h[:, 2] <= 0] = np.nan
    return uv


def _linear_model(X, uv, sensor: Sensor):
    """3×4 projection from correspondences: the DLT (≥ 6 non-coplanar points), else a pose
    with the camera's nominal intrinsics (≥ 4 points), else None."""
    from heikkila_cli.model.dlt import DegenerateError, dlt, point_set_shape

    if len(X) >= 6 and point_set_shape(X).rank == 3:
        try:
            return dlt(X, uv)
        except (DegenerateError, np.linalg.LinAlgError):
            pass
    if len(X) >= 4 and sensor.nominal_focal_mm:
        import cv2

        f = float(sensor.nominal_focal_mm)
        K = np.array([[f * sensor.Du, 0.0, (sensor.width - 1) / 2.0],
                      [0.0, f * sensor.Dv, (sensor.height - 1) / 2.0], [0.0, 0.0, 1.0]])
        try:
            ok, rvec, tvec = cv2.solvePnP(X.astype(np.float64), uv.astype(np.float64), K, None,
                                          flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            return None
        if not ok:
            return None
        R, _ = cv2.Rodrigues(rvec)
        return K @ np.hstack([R, tvec.reshape(3, 1)])
    return None


def _mutual(rows, cand, dist):
    """Keep, for each candidate claimed by several rows, only the closest claim (ties drop all)."""
    keep = np.ones(len(rows), bool)
    order = np.lexsort((dist, cand))
    c_sorted = cand[order]
    starts = np.flatnonzero(np.r_[True, c_sorted[1:] != c_sorted[:-1]])
    ends = np.r_[starts[1:], len(order)]
    for s, e in zip(starts, ends):
        if e - s > 1:
            keep[order[s + 1 : e]] = False
            if dist[order[s]] == dist[order[s + 1]]:
                keep[order[s]] = False
    return keep


# ---------------------------------------------------------------------------- growth


def _grow(ctx: _Context, assign: dict) -> dict:
    """Step 2: local growth from the given assignment (row → candidate) until stable."""
    assign = dict(assign)
    seen = set()
    for _ in range(MAX_ROUNDS):
        key = frozenset(assign.items())
        if key in seen:
            break
        seen.add(key)
        rows = np.array(sorted(assign), dtype=int)
        cands = np.array([assign[r] for r in rows], dtype=int)
        A = _linear_model(ctx.X[rows], ctx.C[cands], ctx.sensor)
        if A is None:
            raise _Fail("the assigned dots do not determine a projection (fewer than 6 or coplanar)")
        pa = _project_A(A, ctx.X)
        res = np.full((ctx.n, 2), np.nan)
        res[rows] = ctx.C[cands] - pa[rows]
        assigned = np.zeros(ctx.n, bool)
        assigned[rows] = True
        # local prediction: the projection plus the inverse-distance mean residual of the
        # assigned neighbours (never the point itself)
        nbv = ctx.nb >= 0
        nb_ok = nbv & assigned[np.maximum(ctx.nb, 0)] & np.all(np.isfinite(res[np.maximum(ctx.nb, 0)]), axis=2)
        w = np.where(nb_ok, 1.0 / (ctx.nb_d + 1e-9 * ctx.obj_step), 0.0)
        wsum = w.sum(axis=1)
        corr = np.einsum("ij,ijk->ik", w, np.nan_to_num(res[np.maximum(ctx.nb, 0)])) / np.maximum(wsum, 1e-300)[:, None]
        pred = pa + corr
        has = wsum > 0
        idx, dist, sp = ctx.nearest(np.where(has[:, None], pred, np.nan))
        new = {}
        # assigned points: keep unless two or more assigned neighbours disagree with them
        n_nb = nb_ok.sum(axis=1)
        for r, c in zip(rows, cands):
            if n_nb[r] >= 2:
                err = np.linalg.norm(ctx.C[c] - pred[r])
                if not err <= GROW_TOL * ctx.spacing[c]:
                    continue
            new[int(r)] = int(c)
        used = set(new.values())
        # growth: unassigned points next to assigned ones
        grow_rows = np.flatnonzero(has & ~assigned & (idx >= 0) & (dist <= GROW_TOL * sp))
        grow_rows = np.array([r for r in grow_rows if int(idx[r]) not in used], dtype=int)
        if len(grow_rows):
            keep = _mutual(grow_rows, idx[grow_rows], dist[grow_rows])
            for r in grow_rows[keep]:
                new[int(r)] = int(idx[r])
        if new == assign:
            break
        assign = new
    return assign


# ---------------------------------------------------------------------------- camera model


def _fit(ctx: _Context, assign: dict, start=None):
    """Steps 1–2 of the calibration on the assignment: (params, (rvec, t), residual rms)."""
    from heikkila_cli.model.dlt import DegenerateError
    from heikkila_cli.model.estimate import ViewData, calibrate, refine

    rows = np.array(sorted(assign), dtype=int)
    cands = np.array([assign[r] for r in rows], dtype=int)
    view = ViewData("view", ctx.ids[rows], ctx.X[rows], ctx.C[cands], ctx.normals[rows])
    try:
        with np.errstate(all="ignore"):  # a fit to a wrong assignment may overflow; it is rejected below
            if start is not None:
                res = refine([view], ctx.sensor, start[0], [start[1]], fixed={"k3"}, max_iter=50)
            else:
                res = calibrate([view], ctx.sensor, fixed={"k3"}, max_iter=50).result
    except (DegenerateError, ValueError, np.linalg.LinAlgError) as exc:
        raise _Fail(f"the camera model cannot be fitted to the assigned dots ({exc})") from None
    if not np.all(np.isfinite(res.params)):
        raise _Fail("the camera model fit diverged")
    return res.params, res.poses[0], res.rms_px


def _predict(ctx: _Context, params, pose):
    """Full-model predictions (N, 2) of the control points that face the camera (NaN else)."""
    from heikkila_cli.model.camera import project
    from heikkila_cli.model.rotation import matrix_from_rvec

    rvec, t = pose
    R = matrix_from_rvec(rvec)
    xc = ctx.X @ R.T + t
    front = xc[:, 2] > 0
    if ctx.one_sided:
        cam = -R.T @ t
        front &= np.sum(ctx.normals * (cam - ctx.X), axis=1) > 0
    pred = np.full((ctx.n, 2), np.nan)
    if np.any(front):
        with np.errstate(all="ignore"):
            pred[front] = project(ctx.X[front], rvec, t, params, ctx.sensor)
    return pred


def _model_assign(ctx: _Context, assign: dict):
    """Step 3: fit the camera model, re-assign every point from its prediction, until stable.
    Returns (assignment, params, pose, rms, number of points predicted inside the image)."""
    params = pose = None
    seen = set()
    for _ in range(12):
        params, pose, _ = _fit(ctx, assign, None if params is None else (params, pose))
        pred = _predict(ctx, params, pose)
        idx, dist, sp = ctx.nearest(pred)
        ok = (idx >= 0) & (dist <= MODEL_TOL * sp)
        rows = np.flatnonzero(ok)
        keep = _mutual(rows, idx[rows], dist[rows])
        new = {int(r): int(idx[r]) for r in rows[keep]}
        key = frozenset(new.items())
        if new == assign or key in seen:
            assign = new
            break
        seen.add(key)
        assign = new
        if len(assign) < 6:
            raise _Fail(f"only {len(assign)} dots agree with the camera model")
    params, pose, rms = _fit(ctx, assign, (params, pose))
    pred = _predict(ctx, params, pose)
    W, H = ctx.sensor.width, ctx.sensor.height
    inside = np.all(np.isfinite(pred), axis=1) & (pred[:, 0] >= 0) & (pred[:, 1] >= 0) & (
        pred[:, 0] <= W - 1) & (pred[:, 1] <= H - 1)
    return assign, params, pose, rms, int(inside.sum())


def _verify(ctx: _Context, assign, rms, n_inside, seeds: dict, snapped: dict) -> tuple[str | None, dict]:
    """None when the assignment passes the checks, else the reason; and the seed errors."""
    errors = {}
    for sid, uv in seeds.items():
        r = ctx.row_of[sid]
        c = assign.get(r)
        errors[sid] = float(np.hypot(*(ctx.C[c] - uv))) if c is not None else float("inf")
    if len(assign) < 6:
        return f"only {len(assign)} dots were identified", errors
    if n_inside and len(assign) < MIN_COVERAGE * n_inside:
        return (f"only {len(assign)} of the {n_inside} control points that the camera model puts "
                f"inside the image have a dot there"), errors
    cands = np.array(list(assign.values()))
    spacing = float(np.median(ctx.spacing[cands]))
    if not rms <= max(MAX_RMS * spacing, MAX_RMS_PX):
        return f"the camera model fits the identified dots with an RMS of {rms:.2f} px", errors
    for sid in seeds:
        r = ctx.row_of[sid]
        if assign.get(r) != snapped.get(sid):
            where = (f"dot {sid} was found at ({ctx.C[assign[r]][0]:.1f}, {ctx.C[assign[r]][1]:.1f})"
                     if r in assign else f"no dot was found for id {sid}")
            return f"seed {sid} disagrees with the identification: {where}", errors
    return None, errors


# ---------------------------------------------------------------------------- seeded


def _snap(ctx: _Context, seeds: dict) -> dict:
    """Seed id → candidate index; raises _Fail naming a seed with no dot, or two on one dot."""
    out = {}
    if ctx.tree is None:
        raise _Fail("no dots found", retry=True)
    for sid, uv in seeds.items():
        d, c = ctx.tree.query(uv)
        if not d <= SNAP * ctx.spacing[c]:
            raise _Fail(f"seed {sid} at ({uv[0]:.1f}, {uv[1]:.1f}): no dot within {SNAP * ctx.spacing[c]:.1f} px "
                        f"(nearest {d:.1f} px away)", retry=True)
        out[sid] = int(c)
    by_cand: dict[int, list] = {}
    for sid, c in out.items():
        by_cand.setdefault(c, []).append(sid)
    for c, sids in by_cand.items():
        if len(sids) > 1:
            raise _Fail(f"seeds {sids[0]} and {sids[1]} are on the same dot at ({ctx.C[c][0]:.1f}, {ctx.C[c][1]:.1f})")
    return out


def _run_seeded(ctx: _Context, seeds: dict, snapped: dict):
    """Growth, model assignment and verification from the given seeds. Returns
    (reason or None, assignment, params, pose, rms, n_inside, seed errors)."""
    start = {ctx.row_of[sid]: c for sid, c in snapped.items()}
    try:
        assign = _grow(ctx, start)
        assign, params, pose, rms, n_inside = _model_assign(ctx, assign)
    except _Fail as exc:
        return exc.reason, None, None, None, float("nan"), 0, {}
    reason, errors = _verify(ctx, assign, rms, n_inside, seeds, snapped)
    return reason, assign, params, pose, rms, n_inside, errors


def _check_seed_geometry(ctx: _Context, seeds: dict) -> None:
    from heikkila_cli.model.dlt import point_set_shape

    unknown = [s for s in seeds if s not in ctx.row_of]
    if unknown:
        raise _Fail(f"seed id {unknown[0]} is not a point of the target")
    if len(seeds) < 6:
        raise _Fail(f"{len(seeds)} seeds; the DLT needs at least 6")
    X = ctx.X[[ctx.row_of[s] for s in seeds]]
    if point_set_shape(X).rank < 3:
        raise _Fail("the seeds' control points are coplanar; the DLT needs seeds off one plane "
                    "(on at least two faces)")


def identify_seeded(centre: np.ndarray, target, seeds: dict, sensor: Sensor) -> SpatialMatch:
    """Identify a 3-D target's dots from ≥ 6 seeds ``{id: (u, v)}`` (pixels).

    ``centre`` (M, 2): dot candidates; ``sensor``: the camera (image size, D_u, D_v and, for
    the diagnosis of a wrong seed among exactly six, the nominal focal length).
    """
    ctx = _Context(centre, target, sensor)
    seeds = {int(k): np.asarray(v, float).reshape(2) for k, v in seeds.items()}
    try:
        _check_seed_geometry(ctx, seeds)
        snapped = _snap(ctx, seeds)
    except _Fail as exc:
        return SpatialMatch(None, exc.reason, retry=exc.retry, method="seeds")
    reason, assign, params, pose, rms, n_inside, errors = _run_seeded(ctx, seeds, snapped)
    if reason is None:
        return _match(ctx, assign, params, pose, rms, n_inside, errors, "seeds")
    # diagnosis: which seed, left out, lets the others explain the image?
    culprits = []
    for sid in sorted(seeds):
        rest = {k: v for k, v in seeds.items() if k != sid}
        rsnap = {k: v for k, v in snapped.items() if k != sid}
        r2, a2, _, _, rms2, _, _ = _run_seeded(ctx, rest, rsnap)
        if r2 is None:
            row = ctx.row_of[sid]
            c = a2.get(row)
            if c != snapped[sid]:
                culprits.append((sid, None if c is None else ctx.C[c], len(a2), rms2))
    if len(culprits) > 1:
        # several candidates: keep the one whose removal explains clearly more of the image
        culprits.sort(key=lambda x: (-x[2], x[3]))
        a, b = culprits[0], culprits[1]
        if b[2] < 0.9 * a[2] or b[3] > 2.0 * a[3]:
            culprits = [a]
    if len(culprits) == 1:
        sid, where = culprits[0][:2]
        uv = seeds[sid]
        found = (f"the other seeds put dot {sid} at ({where[0]:.1f}, {where[1]:.1f}), "
                 f"{np.hypot(*(where - uv)):.1f} px away" if where is not None
                 else f"the other seeds find no dot for id {sid}")
        return SpatialMatch(None, f"wrong seed {sid}: given at ({uv[0]:.1f}, {uv[1]:.1f}), but {found}; "
                                  f"correct or drop it", method="seeds")
    if len(culprits) > 1:
        ids = ", ".join(str(s[0]) for s in culprits)
        return SpatialMatch(None, f"the seeds disagree: leaving out any one of {ids} makes the others "
                                  f"consistent ({reason})", method="seeds")
    return SpatialMatch(None, f"the seeds do not lead to a consistent identification: {reason}", retry=True,
                        method="seeds")


def _match(ctx, assign, params, pose, rms, n_inside, errors, method) -> SpatialMatch:
    index = -np.ones(ctx.n, dtype=int)
    for r, c in assign.items():
        index[r] = c
    return SpatialMatch(index, None, float(rms), params, pose, n_inside, errors, method=method)


# ---------------------------------------------------------------------------- unseeded


def identify_multigrid(centre: np.ndarray, radius: np.ndarray, cut: np.ndarray, cov: np.ndarray, target,
                       sensor: Sensor) -> SpatialMatch:
    """Identify a multi-grid target without seeds: lattice by lattice (module docstring)."""
    from heikkila_cli.detect.grid import find_lattices
    from heikkila_cli.model.dlt import DegenerateError, dlt

    ctx = _Context(centre, target, sensor)
    faces = target.faces
    lats = find_lattices(ctx.C, np.asarray(radius), np.asarray(cut), np.asarray(cov), [f.grid for f in faces],
                         max_lattices=len(faces) + 2)
    # options per lattice: (face, candidate index per face point)
    options = [[(k, p) for k in range(len(faces)) for p in fits[k]] for _, fits in lats]
    options = [o for o in options if o]
    if len(options) < 2:
        return SpatialMatch(None, f"found {len(options)} whole face grid{'s' if len(options) != 1 else ''} of "
                                  f"dots; without seeds at least two whole faces must be visible", retry=True,
                            method="grids")
    n_use = min(len(options), len(faces))
    hyps = []
    for lat_set in _subsets(len(options), n_use):
        for face_perm in permutations(range(len(faces)), n_use):
            choices = [[p for (k, p) in options[li] if k == fk] for li, fk in zip(lat_set, face_perm)]
            if any(not c for c in choices):
                continue
            for combo in product(*choices):
                hyps.append((face_perm, combo))
                if len(hyps) > MAX_HYPOTHESES:
                    return SpatialMatch(None, "too many ways to assign the lattices to the faces; give seeds",
                                        method="grids")
    scored = []
    for face_perm, combo in hyps:
        rows = np.concatenate([faces[k].first_id + np.arange(faces[k].grid.n_points) for k in face_perm])
        rows = np.array([ctx.row_of[int(i)] for i in rows])
        cands = np.concatenate(combo)
        try:
            A = dlt(ctx.X[rows], ctx.C[cands])
        except (DegenerateError, np.linalg.LinAlgError):
            continue
        r = ctx.C[cands] - _project_A(A, ctx.X[rows])
        rms = float(np.sqrt(np.nanmean(np.sum(r * r, axis=1))))
        if np.isfinite(rms):
            scored.append((rms, tuple(face_perm), rows, cands))
    if not scored:
        return SpatialMatch(None, "no assignment of the lattices to the faces is a valid projection", method="grids")
    scored.sort(key=lambda s: s[0])
    verified = []
    for rms0, face_perm, rows, cands in scored[:REFINE_TOP]:
        try:
            assign, params, pose, rms, n_inside = _model_assign(ctx, dict(zip(rows.tolist(), cands.tolist())))
        except _Fail:
            continue
        reason, _ = _verify(ctx, assign, rms, n_inside, {}, {})
        if reason is None and not any(assign == v[0] for v in verified):
            verified.append((assign, params, pose, rms, n_inside, face_perm))
    if not verified:
        return SpatialMatch(None, "no assignment of the lattices to the faces fits a camera model", retry=True,
                            method="grids")
    verified.sort(key=lambda v: (-len(v[0]), v[3]))
    best = verified[0]
    if len(verified) > 1 and len(verified[1][0]) >= 0.9 * len(best[0]) and verified[1][3] < 3.0 * best[3]:
        names = [faces[k].name for k in best[5]]
        other = [faces[k].name for k in verified[1][5]]
        return SpatialMatch(None, f"ambiguous: the dots fit the target in {len(verified)} ways (faces "
                                  f"{'/'.join(names)} or {'/'.join(other)}, RMS {best[3]:.2f} and "
                                  f"{verified[1][3]:.2f} px); the target looks the same from here — give seeds",
                            method="grids")
    return _match(ctx, best[0], best[1], best[2], best[3], best[4], {}, "grids")


def _subsets(n: int, k: int):
    from itertools import combinations

    return combinations(range(n), k)

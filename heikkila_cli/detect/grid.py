"""Grid identification: which candidate is which target point.

1. Seeds: candidates whose nearest neighbours form a local lattice (two independent step
   vectors, each with its opposite, and the diagonal points).
2. Lattice growth from a seed: every unassigned lattice position next to the assigned ones
   is predicted from its assigned neighbours (linear or quadratic extrapolation along lattice
   lines, parallelogram completion), and the nearest candidate of similar size within a
   fraction of the local spacing is taken. Perspective and lens distortion change the
   spacing slowly, so local predictions follow them.
3. Placement: the target's own lattice coordinates T are mapped into the grown set G by an
   integer unimodular map A and a translation c (A·T + c ⊆ G). Only orientation-preserving
   assignments are allowed (a printed target cannot be seen mirrored); among the target's
   symmetries (180° for rectangular grids) the one whose rows run to the right in the image
   (OpenCV's choice for a target seen upright) is taken.

Both grid types are lattices: a symmetric grid point (col j, row i) has lattice coordinates
(j, i); an asymmetric grid point at object (x, y)/s = (2j + i mod 2, i) has
((x + y)/2, (x − y)/2).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import product

import numpy as np
from scipy.spatial import cKDTree

from heikkila_cli.targets import CircleGrid

MAX_SEEDS = 25
TOL = 0.3  # acceptance radius, fraction of the local spacing
SIZE_RATIO = 1.7  # neighbouring dots differ in size by less than this
SHAPE_TOL = 1.2  # 3-D targets: neighbouring dots' normalised second moments differ by less than this


@dataclass
class GridMatch:
    index: np.ndarray | None  # (N,) candidate index per target id, or None when not found
    reason: str | None = None


def target_lattice(target: CircleGrid) -> tuple[np.ndarray, np.ndarray]:
    """Integer lattice coordinates (N, 2) of the target points (id order) and the 2×2 basis
    matrix B (object xy / spacing = B·t)."""
    i, j = np.divmod(np.arange(target.n_points), target.cols)
    if target.asymmetric:
        x = 2 * j + (i % 2)
        y = i
        t = np.stack([(x + y) // 2, (x - y) // 2], axis=1)
        basis = np.array([[1, 1], [1, -1]])
    else:
        t = np.stack([j, i], axis=1)
        basis = np.eye(2, dtype=int)
    return t.astype(int), basis


def _unimodular(max_entry: int = 2) -> list[np.ndarray]:
    mats = []
    rng = range(-max_entry, max_entry + 1)
    for a, b, c, d in product(rng, rng, rng, rng):
        if abs(a * d - b * c) == 1:
            mats.append(np.array([[a, b], [c, d]]))
    mats.sort(key=lambda m: (int(np.abs(m).sum()), tuple(m.ravel())))
    return mats


_MATS = _unimodular()
_MATS_SMALL = [m for m in _MATS if np.abs(m).max() <= 1]
_MATS_LARGE = [m for m in _MATS if np.abs(m).max() > 1]
_DIRS = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)]


def identify(centre: np.ndarray, radius: np.ndarray, cut: np.ndarray, target: CircleGrid) -> GridMatch:
    """Assign candidates (centres (M, 2), radii (M,), border-cut flags (M,)) to target ids."""
    m = len(centre)
    n = target.n_points
    if m < n:
        return GridMatch(None, f"target not found: {m} dot candidates, the target has {n} dots"
                         if m else "no dots found")
    tree = cKDTree(centre)
    seeds = _seeds(centre, radius, tree)
    t, basis = target_lattice(target)
    best_reason = None
    best_count = 0
    tried = 0
    for seed, v1, v2 in seeds:
        tried += 1
        if tried > MAX_SEEDS:
            break
        lat = _grow(seed, v1, v2, centre, radius, cut, tree)
        if len(lat) < n:
            if len(lat) > best_count:
                best_count = len(lat)
                best_reason = f"target not found: largest lattice of dots has {len(lat)} of {n} dots"
            continue
        result = _place(lat, centre, t, basis, target)
        if isinstance(result, str):
            best_reason = result
            best_count = max(best_count, len(lat))
            if result.startswith("ambiguous"):
                return GridMatch(None, result)
            continue
        return GridMatch(result)
    if tried == 0:
        return GridMatch(None, "target not found: no lattice of dots")
    return GridMatch(None, best_reason or "target not found")


def _seeds(centre, radius, tree):
    """Candidates with a (nearly) full 3×3 local lattice around them, central ones first.

    Yields (index, v1, v2): the two shortest independent steps to neighbours that have an
    opposite neighbour too, i.e. a reduced local basis of the image lattice.
    """
    k = min(len(centre), 9)
    dist, idx = tree.query(centre, k=k)
    mid = np.median(centre, axis=0)
    order = np.lexsort((np.arange(len(centre)), np.hypot(*(centre - mid).T)))
    coef = np.array(_DIRS, float)
    for p in order:
        nb = idx[p, 1:]
        nb = nb[(nb < len(centre))]
        nb = nb[(radius[nb] / radius[p] > 1 / SIZE_RATIO) & (radius[nb] / radius[p] < SIZE_RATIO)]
        if len(nb) < 4:
            continue
        vecs = centre[nb] - centre[p]
        lens = np.hypot(*vecs.T)
        dopp, _ = tree.query(centre[p] - vecs)
        v1 = v2 = None
        for a in np.argsort(lens, kind="stable"):
            if dopp[a] >= 0.25 * lens[a]:
                continue
            v = vecs[a]
            if v1 is None:
                v1 = v
            elif abs(v1[0] * v[1] - v1[1] * v[0]) > 0.3 * np.hypot(*v1) * lens[a]:
                v2 = v
                break
        if v2 is None:
            continue
        q = centre[p] + coef[:, :1] * v1 + coef[:, 1:] * v2
        dq, _ = tree.query(q)
        if np.count_nonzero(dq < 0.25 * min(np.hypot(*v1), np.hypot(*v2))) >= 7:
            yield int(p), v1, v2


def _grow(seed, v1, v2, centre, radius, cut, tree, shape=None, shape_tol: float = SHAPE_TOL) -> dict:
    """Lattice coordinates → candidate index, grown breadth-first from the seed.

    Positions are handled as Python complex numbers (u + i·v): this loop is scalar work.
    ``shape`` (M, 2, 2): optional normalised second moments (Σ/√det Σ) of the candidates; a
    candidate is then taken only when its shape differs from its reference neighbour's by
    less than ``shape_tol`` (Frobenius norm), which keeps a lattice on one face of a 3-D
    target, where the dots of the next face are foreshortened in another direction.
    """
    z = [complex(x, y) for x, y in centre]
    rad = [float(r) for r in radius]
    cut = [bool(c) for c in cut]
    lat = {(0, 0): int(seed)}
    used = {int(seed)}
    queue = deque(_DIRS[:4])
    zs, w1, w2 = z[seed], complex(*v1), complex(*v2)
    first = {(1, 0): zs + w1, (-1, 0): zs - w1, (0, 1): zs + w2, (0, -1): zs - w2}
    while queue:
        q = queue.popleft()
        if q in lat:
            continue
        pred, ref = _predict(q, lat, z)
        if pred is None:
            if q not in first:
                continue
            pred, ref = first[q], seed
        step = abs(pred - z[ref])
        if not step > 0:
            continue
        best, best_d = None, np.inf
        for c in tree.query_ball_point((pred.real, pred.imag), TOL * step):
            if c in used:
                continue
            ratio = rad[c] / rad[ref]
            if not (1 / SIZE_RATIO < ratio < SIZE_RATIO or ((cut[c] or cut[ref]) and ratio < SIZE_RATIO)):
                continue
            if shape is not None and np.linalg.norm(shape[c] - shape[ref]) > shape_tol:
                continue
            d = abs(z[c] - pred)
            if d < best_d:
                best, best_d = c, d
        if best is None:
            continue
        lat[q] = int(best)
        used.add(int(best))
        for d in _DIRS:
            nq = (q[0] + d[0], q[1] + d[1])
            if nq not in lat:
                queue.append(nq)
    return lat


def _predict(q, lat, z):
    """Predicted image position (complex) of lattice point q from its assigned neighbours:
    quadratic (three points) or linear (two) extrapolation along lattice lines, else
    parallelogram completion."""
    preds = []
    ref = None
    qa, qb = q
    for da, db in _DIRS:
        a1 = lat.get((qa - da, qb - db))
        if a1 is None:
            continue
        a2 = lat.get((qa - 2 * da, qb - 2 * db))
        if a2 is None:
            continue
        a3 = lat.get((qa - 3 * da, qb - 3 * db))
        p1, p2 = z[a1], z[a2]
        preds.append(3 * p1 - 3 * p2 + z[a3] if a3 is not None else 2 * p1 - p2)
        if ref is None or (da == 0 or db == 0):
            ref = a1
    if not preds:
        for (d1a, d1b), (d2a, d2b) in (((1, 0), (0, 1)), ((1, 0), (0, -1)), ((-1, 0), (0, 1)), ((-1, 0), (0, -1))):
            a = lat.get((qa - d1a, qb - d1b))
            b = lat.get((qa - d2a, qb - d2b))
            c = lat.get((qa - d1a - d2a, qb - d1b - d2b))
            if a is not None and b is not None and c is not None:
                preds.append(z[a] + z[b] - z[c])
                ref = a
    if not preds:
        return None, None
    return sum(preds) / len(preds), ref


def _occupancy(lat: dict, centre):
    """A grown lattice as arrays: its keys (K, 2) and candidate indices (K,), the smallest key,
    an occupancy grid (candidate index or −1), and E, the image step per lattice unit
    (columns = lattice axes) from an affine fit image ≈ E·g + e0."""
    keys = np.array(list(lat.keys()))
    vals = np.array(list(lat.values()))
    lo = keys.min(axis=0)
    occ = -np.ones(tuple(keys.max(axis=0) - lo + 1), dtype=int)
    occ[tuple((keys - lo).T)] = vals
    g1 = np.column_stack([keys, np.ones(len(keys))])
    coef, *_ = np.linalg.lstsq(g1, np.asarray(centre, float)[vals], rcond=None)
    return keys, vals, lo, occ, coef[:2].T


def _place(lat: dict, centre, t, basis, target: CircleGrid):
    """Candidate index per target id, or a reason string."""
    keys, vals, lo, occ, E = _occupancy(lat, centre)
    sign_img = np.sign(np.linalg.det(E))
    sign_obj = np.sign(np.linalg.det(basis))
    solutions = []
    for A in _MATS_SMALL:
        _fit(A, t, keys, lo, occ, np.array(occ.shape), sign_img, sign_obj, solutions)
    if not solutions:
        for A in _MATS_LARGE:
            _fit(A, t, keys, lo, occ, np.array(occ.shape), sign_img, sign_obj, solutions)
    return _choose(solutions, centre, target)


def _fit(A, t, keys, lo, occ, occ_shape, sign_img, sign_obj, solutions):
    """Append every placement A·T + c ⊆ G (as candidate indices per id) to ``solutions``."""
    if sign_img * np.sign(np.linalg.det(A)) * sign_obj <= 0:
        return  # mirrored
    at = t @ A.T
    ext = at.max(axis=0) - at.min(axis=0)
    if np.any(ext >= occ_shape):
        return
    base = at[0]
    cs = keys - base  # translations that put target point 0 on a grown point
    pts = at[None, :, :] + cs[:, None, :] - lo  # (C, N, 2)
    inside = np.all((pts >= 0) & (pts < occ_shape), axis=(1, 2))
    for ci in np.nonzero(inside)[0]:
        idx = occ[pts[ci, :, 0], pts[ci, :, 1]]
        if np.all(idx >= 0):
            solutions.append(idx.copy())


def _choose(solutions, centre, target):
    if not solutions:
        return "target not found: the lattice of dots does not contain the whole grid"
    sets = {tuple(sorted(s)) for s in solutions}
    if len(sets) > 1:
        return f"ambiguous: the grid fits {len(sets)} places in the lattice of dots"
    uniq = []
    for s in solutions:
        if not any(np.array_equal(s, u) for u in uniq):
            uniq.append(s)
    if len(uniq) == 1:
        return uniq[0]
    return min(uniq, key=lambda s: _opencv_key(s, centre, target))


def _opencv_key(index, centre, target: CircleGrid):
    """Order among symmetric assignments: rows running to the right (then down) first."""
    p = centre[index].reshape(target.rows, target.cols, 2)
    row_vec = (p[:, -1] - p[:, 0]).sum(axis=0)
    return (-np.sign(np.round(row_vec[0], 6)), -row_vec[1], -row_vec[0])


# ---------------------------------------------------------------------------- 3-D targets


def find_lattices(centre: np.ndarray, radius: np.ndarray, cut: np.ndarray, cov: np.ndarray,
                  grids: list[CircleGrid], max_lattices: int = 8) -> list[tuple[dict, list]]:
    """Disjoint lattices of dots that hold a whole grid of ``grids`` each, for the planar
    faces of a 3-D target: a list of (lattice, fits) with lattice a dict (a, b) → candidate
    index and fits[k] the :func:`placements` of grids[k] in it.

    Each lattice is grown (as :func:`identify` does, with the shape test of :func:`_grow`)
    from the candidates that the earlier ones left; only the dots that some placement uses
    are taken out of the pool, so that dots of the next face that a lattice swallowed
    across an edge stay available.
    """
    centre = np.asarray(centre, float)
    shape = np.asarray(cov, float) / np.sqrt(np.maximum(np.linalg.det(cov), 1e-300))[:, None, None]
    min_points = min(g.n_points for g in grids)
    remaining = np.arange(len(centre))
    out: list[tuple[dict, list]] = []
    while len(out) < max_lattices and len(remaining) >= max(min_points, 9):
        sub = centre[remaining]
        tree = cKDTree(sub)
        found = None
        for tried, (seed, v1, v2) in enumerate(_seeds(sub, radius[remaining], tree)):
            if tried >= MAX_SEEDS:
                break
            lat = _grow(seed, v1, v2, sub, radius[remaining], cut[remaining], tree, shape[remaining])
            if len(lat) < min_points:
                continue
            lat = {k: int(remaining[v]) for k, v in lat.items()}
            fits = [placements(lat, centre, g) for g in grids]
            used = np.unique(np.concatenate([s for f in fits for s in f] or [np.zeros(0, int)]))
            if len(used):
                found = (lat, fits, used)
                break
        if found is None:
            break
        lat, fits, used = found
        out.append(({k: v for k, v in lat.items() if v in set(used.tolist())}, fits))
        remaining = np.setdiff1d(remaining, used)
    return out


def placements(lat: dict, centre: np.ndarray, target: CircleGrid) -> list[np.ndarray]:
    """Every way the whole grid ``target`` fits into the lattice ``lat`` without mirroring:
    a list of (N,) candidate index arrays (grid id order), distinct. A square grid seen in
    a lattice of its own size has four (its rotations), a rectangular one two."""
    keys, vals, lo, occ, E = _occupancy(lat, centre)
    sign_img = np.sign(np.linalg.det(E))
    t, basis = target_lattice(target)
    sign_obj = np.sign(np.linalg.det(basis))
    solutions: list[np.ndarray] = []
    for A in _MATS_SMALL:
        _fit(A, t, keys, lo, occ, np.array(occ.shape), sign_img, sign_obj, solutions)
    if not solutions:
        for A in _MATS_LARGE:
            _fit(A, t, keys, lo, occ, np.array(occ.shape), sign_img, sign_obj, solutions)
    uniq: list[np.ndarray] = []
    for s in solutions:
        if not any(np.array_equal(s, u) for u in uniq):
            uniq.append(s)
    return uniq

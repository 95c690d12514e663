"""Reference for heikkila_cli.detect._grid: the numba kernels of detect/grid.py as they were
before the port (commit 13e4b07), run as plain Python (the decorator removed). Their
np.argsort is numba's quicksort, whose order of equal keys is not numpy's:
``oracles.candidates.numba_argsort`` is that algorithm in Python."""

import math

import numpy as np

from oracles.candidates import numba_argsort, sorted_range

TOL = 0.3
SIZE_RATIO = 1.7
_DIRS = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)]
_DIRS_ARR = np.array(_DIRS)


def lat_get(occ, off, a, b):
    """The candidate at lattice point (a, b) of an occupancy array with origin ``off``, or −1."""
    i, j = a + off, b + off
    if i < 0 or j < 0 or i >= occ.shape[0] or j >= occ.shape[1]:
        return -1
    return occ[i, j]


def grow_kernel(seed, v1x, v1y, v2x, v2y, centre, rad, cut, shape, use_shape, shape_tol, ratios):
    """grid._grow as one compiled loop: the lattice's keys and candidates (K, 3), in the order
    taken. The lattice is an occupancy array around the seed, enlarged when a point falls
    outside; the candidates near a prediction are found by x-sorted search with cKDTree's
    ball test (dx² + dy² ≤ r²)."""
    m = len(rad)
    by_x = numba_argsort(centre[:, 0])
    xs = centre[by_x, 0]
    size, off = 64, 32
    occ = np.full((size, size), -1, np.int64)
    occ[off, off] = seed
    out = np.empty((m, 3), np.int64)
    out[0, 0], out[0, 1], out[0, 2] = 0, 0, seed
    n = 1
    used = np.zeros(m, np.bool_)
    used[seed] = True
    steps = np.zeros((m, 4))  # local image steps of the lattice axes at each assigned candidate
    steps[seed, 0], steps[seed, 1], steps[seed, 2], steps[seed, 3] = v1x, v1y, v2x, v2y
    queue = np.empty((4 + 8 * m, 2), np.int64)
    queue[:4] = _DIRS_ARR[:4]
    head, tail = 0, 4
    while head < tail:
        qa, qb = queue[head, 0], queue[head, 1]
        head += 1
        if lat_get(occ, off, qa, qb) >= 0:
            continue
        # prediction: quadratic (three points) or linear (two) extrapolation along lattice
        # lines, else parallelogram completion; the reference neighbour is the last axis
        # neighbour used, else the first diagonal one
        sx = sy = 0.0
        k = 0
        ra = rb = 0
        for d in range(8):
            da, db = _DIRS_ARR[d, 0], _DIRS_ARR[d, 1]
            a1 = lat_get(occ, off, qa - da, qb - db)
            if a1 < 0:
                continue
            a2 = lat_get(occ, off, qa - 2 * da, qb - 2 * db)
            if a2 < 0:
                continue
            a3 = lat_get(occ, off, qa - 3 * da, qb - 3 * db)
            if a3 >= 0:
                sx += 3.0 * centre[a1, 0] - 3.0 * centre[a2, 0] + centre[a3, 0]
                sy += 3.0 * centre[a1, 1] - 3.0 * centre[a2, 1] + centre[a3, 1]
            else:
                sx += 2.0 * centre[a1, 0] - centre[a2, 0]
                sy += 2.0 * centre[a1, 1] - centre[a2, 1]
            axis = da == 0 or db == 0
            if k == 0 or axis:
                ra, rb = qa - da, qb - db
            k += 1
        if k == 0:
            for d1 in range(2):
                for d2 in range(2, 4):
                    d1a, d1b = _DIRS_ARR[d1, 0], _DIRS_ARR[d1, 1]
                    d2a, d2b = _DIRS_ARR[d2, 0], _DIRS_ARR[d2, 1]
                    a = lat_get(occ, off, qa - d1a, qb - d1b)
                    b = lat_get(occ, off, qa - d2a, qb - d2b)
                    c = lat_get(occ, off, qa - d1a - d2a, qb - d1b - d2b)
                    if a >= 0 and b >= 0 and c >= 0:
                        sx += centre[a, 0] + centre[b, 0] - centre[c, 0]
                        sy += centre[a, 1] + centre[b, 1] - centre[c, 1]
                        k += 1
                        ra, rb = qa - d1a, qb - d1b
        if k:
            px, py = sx / k, sy / k
        elif abs(qa) + abs(qb) == 1:  # the seed's own steps
            px = centre[seed, 0] + qa * v1x + qb * v2x
            py = centre[seed, 1] + qa * v1y + qb * v2y
            ra = rb = 0
        else:
            continue
        ref = lat_get(occ, off, ra, rb)
        e1x, e1y, e2x, e2y = steps[ref, 0], steps[ref, 1], steps[ref, 2], steps[ref, 3]
        det = e1x * e2y - e1y * e2x
        if not abs(det) > 0:
            continue
        reach = TOL * (math.hypot(e1x, e1y) + math.hypot(e2x, e2y))  # covers |α|, |β| ≤ TOL
        best, best_d = -1, np.inf
        lo, hi = sorted_range(xs, px, reach)
        for i in range(lo, hi):
            c = by_x[i]
            dx, dy = centre[c, 0] - px, centre[c, 1] - py  # = α·e1 + β·e2
            if used[c] or not dx * dx + dy * dy <= reach * reach:
                continue
            ratio = rad[c] / rad[ref]
            size_ok = False
            for r in ratios:
                if 1.0 / SIZE_RATIO < ratio / r < SIZE_RATIO or ((cut[c] or cut[ref]) and ratio / r < SIZE_RATIO):
                    size_ok = True
                    break
            if not size_ok:
                continue
            if use_shape:
                s2 = 0.0
                for u in range(2):
                    for v in range(2):
                        dsh = shape[c, u, v] - shape[ref, u, v]
                        s2 += dsh * dsh
                if math.sqrt(s2) > shape_tol:
                    continue
            al = (dx * e2y - dy * e2x) / det
            be = (e1x * dy - e1y * dx) / det
            if abs(al) > TOL or abs(be) > TOL:
                continue
            dd = al * al + be * be
            if dd < best_d:
                best, best_d = c, dd
        if best < 0:
            continue
        if not (0 <= qa + off < size and 0 <= qb + off < size):
            grown = np.full((3 * size, 3 * size), -1, np.int64)
            grown[size:2 * size, size:2 * size] = occ
            occ, off, size = grown, off + size, 3 * size
        occ[qa + off, qb + off] = best
        out[n, 0], out[n, 1], out[n, 2] = qa, qb, best
        n += 1
        used[best] = True
        # the local steps at q: from q's neighbours along each axis where there are any, else
        # the reference neighbour's
        for axis in range(2):
            da, db = _DIRS_ARR[2 * axis, 0], _DIRS_ARR[2 * axis, 1]
            fwd = lat_get(occ, off, qa + da, qb + db)
            bwd = lat_get(occ, off, qa - da, qb - db)
            if fwd >= 0:
                ex, ey = centre[fwd, 0] - centre[best, 0], centre[fwd, 1] - centre[best, 1]
            elif bwd >= 0:
                ex, ey = centre[best, 0] - centre[bwd, 0], centre[best, 1] - centre[bwd, 1]
            else:
                ex, ey = steps[ref, 2 * axis], steps[ref, 2 * axis + 1]
            steps[best, 2 * axis], steps[best, 2 * axis + 1] = ex, ey
        for d in range(8):
            na, nb = qa + _DIRS_ARR[d, 0], qb + _DIRS_ARR[d, 1]
            if lat_get(occ, off, na, nb) < 0:
                queue[tail, 0], queue[tail, 1] = na, nb
                tail += 1
    return out[:n]


def fit_kernel(mats, dets, sign, t, keys, lo, occ):
    """grid._fits for one set of matrices: in their order, and per matrix the translations
    that put target point 0 on each grown key in turn (the keys' order)."""
    n = len(t)
    h, w = occ.shape
    out = np.empty((16, n), np.int64)
    m = 0
    at = np.empty((n, 2), np.int64)
    for k in range(len(mats)):
        if sign * dets[k] <= 0:
            continue  # mirrored
        for i in range(n):
            at[i, 0] = mats[k, 0, 0] * t[i, 0] + mats[k, 0, 1] * t[i, 1]
            at[i, 1] = mats[k, 1, 0] * t[i, 0] + mats[k, 1, 1] * t[i, 1]
        if at[:, 0].max() - at[:, 0].min() >= h or at[:, 1].max() - at[:, 1].min() >= w:
            continue
        for ci in range(len(keys)):
            c0, c1 = keys[ci, 0] - at[0, 0] - lo[0], keys[ci, 1] - at[0, 1] - lo[1]
            fits = True
            for i in range(n):
                p0, p1 = at[i, 0] + c0, at[i, 1] + c1
                if p0 < 0 or p0 >= h or p1 < 0 or p1 >= w or occ[p0, p1] < 0:
                    fits = False
                    break
            if not fits:
                continue
            if m == len(out):
                out = np.concatenate((out, np.empty_like(out)))
            for i in range(n):
                out[m, i] = occ[at[i, 0] + c0, at[i, 1] + c1]
            m += 1
    return out[:m]



"""Compiled passes of grid identification (heikkila_cli.detect.grid): the lattice growth from a
seed and the whole-grid placement A·T + c ⊆ G.

Built ahead of time by setup.py (Cython, with the package's ``pip install .``; no JIT at run
time). The arithmetic is that of the numba kernels these replace, in the same order, so the
results are the same bits; the x-sorted search and the argsort are numba's (shared with
heikkila_cli.detect._candidates through ``_candidates.pxd``). The work runs without the GIL;
the arrays that grow (the lattice's occupancy, the list of placements) are C buffers enlarged
as the numba kernels enlarged theirs, copied to numpy at the end.
"""

import numpy as np

from libc.math cimport fabs, hypot, sqrt, INFINITY
from libc.stdint cimport int64_t
from libc.stdlib cimport calloc, free, malloc, realloc
from libc.string cimport memcpy

from heikkila_cli.detect._candidates cimport IndexRange, argsort_c, sorted_range_c


cdef double TOL = 0.3  # grid.TOL: acceptance radius, fraction of the local spacing
cdef double SIZE_RATIO = 1.7  # grid.SIZE_RATIO: neighbouring dots differ in size by less than this

# the eight lattice neighbours, axis ones first (grid._DIRS)
cdef int64_t DIR_A[8]
cdef int64_t DIR_B[8]
DIR_A[:] = [1, -1, 0, 0, 1, -1, 1, -1]
DIR_B[:] = [0, 0, 1, -1, 1, -1, -1, 1]


cdef enum Status:
    OK = 0
    NO_MEMORY = 1  # a buffer could not be allocated or enlarged
    ZERO_DIVISION = 2  # a size ratio to a zero radius (numba raised ZeroDivisionError)


# the status codes (Python mirror of the enum)
STATUS = {"ok": OK, "no_memory": NO_MEMORY, "zero_division": ZERO_DIVISION}

# grow_lattice's result: one row per lattice point, in the order taken
LATTICE_POINT = np.dtype([("a", np.int64), ("b", np.int64), ("cand", np.int64)])


cdef struct LatticePoint:
    int64_t a  # lattice coordinates
    int64_t b
    int64_t cand  # candidate index


cdef struct Steps:
    # the local image steps of the two lattice axes at an assigned candidate
    double e1x
    double e1y
    double e2x
    double e2y


cdef struct Occupancy:
    # candidate per lattice point (a, b) at [(a + off) * size + b + off], −1 where none
    int64_t *cell
    Py_ssize_t size
    Py_ssize_t off


cdef inline int64_t lat_get(const Occupancy *occ, int64_t a, int64_t b) noexcept nogil:
    """The candidate at lattice point (a, b) of the occupancy, or −1."""
    cdef int64_t i = a + occ.off, j = b + occ.off
    if i < 0 or j < 0 or i >= occ.size or j >= occ.size:
        return -1
    return occ.cell[i * occ.size + j]


cdef Status occ_new(Occupancy *occ, Py_ssize_t size, Py_ssize_t off) noexcept nogil:
    cdef Py_ssize_t i
    occ.cell = <int64_t *>malloc(size * size * sizeof(int64_t))
    if occ.cell == NULL:
        return NO_MEMORY
    occ.size = size
    occ.off = off
    for i in range(size * size):
        occ.cell[i] = -1
    return OK


cdef Status occ_enlarge(Occupancy *occ) noexcept nogil:
    """Three times the size, the old block in the middle (origin moved by the old size)."""
    cdef Occupancy grown
    cdef Py_ssize_t s = occ.size, i
    if occ_new(&grown, 3 * s, occ.off + s) != OK:
        return NO_MEMORY
    for i in range(s):
        memcpy(&grown.cell[(s + i) * 3 * s + s], &occ.cell[i * s], s * sizeof(int64_t))
    free(occ.cell)
    occ[0] = grown
    return OK


def grow_lattice(Py_ssize_t seed, double v1x, double v1y, double v2x, double v2y,
                 const double[:, ::1] centre, const double[::1] rad, const unsigned char[::1] cut,
                 const double[:, :, ::1] shape, bint use_shape, double shape_tol, const double[::1] ratios):
    """grid._grow as one compiled loop: the lattice's points (LATTICE_POINT records: keys a, b
    and candidate), in the order taken.

    Breadth-first from the seed (lattice point (0, 0); v1, v2 its image steps along the two
    lattice axes). Each queued lattice point q is predicted from its assigned neighbours
    (quadratic or linear extrapolation along lattice lines, else parallelogram completion, else
    the seed's own steps); the candidate taken is the one nearest the prediction in units of
    the reference neighbour's local steps, within TOL on each axis, of similar size
    (``ratios``: the radius ratios neighbouring dots may have; border-cut dots only bounded
    above) and, with ``use_shape``, of a normalised second moment ``shape`` within
    ``shape_tol`` (Frobenius). The candidates near a prediction are found by x-sorted search
    with cKDTree's ball test (dx² + dy² ≤ r²). The occupancy is a block around the seed,
    enlarged threefold when a point falls outside.

    ``cut``: the border flags as uint8 (a bool array's view)."""
    cdef Py_ssize_t m = rad.shape[0]
    if m == 0 or not 0 <= seed < m:
        raise IndexError("seed out of range")
    out = np.empty(m, LATTICE_POINT)
    cdef LatticePoint[::1] pts = out
    cdef Py_ssize_t n = 0
    cdef Status status = OK
    cdef double *xs = <double *>malloc(m * sizeof(double))
    cdef int64_t *by_x = <int64_t *>malloc(m * sizeof(int64_t))
    cdef unsigned char *used = <unsigned char *>calloc(m, 1)
    cdef Steps *steps = <Steps *>calloc(m, sizeof(Steps))
    cdef int64_t *queue = <int64_t *>malloc(2 * (4 + 8 * m) * sizeof(int64_t))
    cdef Occupancy occ
    occ.cell = NULL
    try:
        if xs == NULL or by_x == NULL or used == NULL or steps == NULL or queue == NULL:
            raise MemoryError()
        with nogil:
            status = _grow(seed, v1x, v1y, v2x, v2y, centre, rad, cut, shape, use_shape, shape_tol, ratios,
                           xs, by_x, used, steps, queue, &occ, &pts[0], &n)
    finally:
        free(xs)
        free(by_x)
        free(used)
        free(steps)
        free(queue)
        free(occ.cell)
    if status == NO_MEMORY:
        raise MemoryError("lattice growth: occupancy block")
    if status == ZERO_DIVISION:
        raise ZeroDivisionError("float division by zero")
    return out[:n]


cdef Status _grow(Py_ssize_t seed, double v1x, double v1y, double v2x, double v2y,
                  const double[:, ::1] centre, const double[::1] rad, const unsigned char[::1] cut,
                  const double[:, :, ::1] shape, bint use_shape, double shape_tol, const double[::1] ratios,
                  double *xs, int64_t *by_x, unsigned char *used, Steps *steps, int64_t *queue,
                  Occupancy *occ, LatticePoint *pts, Py_ssize_t *n_out) noexcept nogil:
    cdef Py_ssize_t m = rad.shape[0], n_ratios = ratios.shape[0]
    cdef Py_ssize_t i, head, tail, n, d, d1, d2, u, v, axis
    cdef int64_t qa, qb, da, db, d1a, d1b, d2a, d2b, ra, rb, na, nb
    cdef int64_t a1, a2, a3, ca, cb, cc, ref, c, best, fwd, bwd
    cdef Py_ssize_t k
    cdef double sx, sy, px, py, e1x, e1y, e2x, e2y, det, reach, best_d, dx, dy, ratio, q, s2, dsh
    cdef double al, be, dd, ex, ey
    cdef bint size_ok
    cdef IndexRange rg

    for i in range(m):
        xs[i] = centre[i, 0]
    argsort_c(xs, m, by_x)
    for i in range(m):
        xs[i] = centre[by_x[i], 0]
    if occ_new(occ, 64, 32) != OK:
        return NO_MEMORY
    occ.cell[occ.off * occ.size + occ.off] = seed
    pts[0].a = 0
    pts[0].b = 0
    pts[0].cand = seed
    n = 1
    used[seed] = 1
    steps[seed].e1x = v1x
    steps[seed].e1y = v1y
    steps[seed].e2x = v2x
    steps[seed].e2y = v2y
    for i in range(4):
        queue[2 * i] = DIR_A[i]
        queue[2 * i + 1] = DIR_B[i]
    head = 0
    tail = 4
    while head < tail:
        qa = queue[2 * head]
        qb = queue[2 * head + 1]
        head += 1
        if lat_get(occ, qa, qb) >= 0:
            continue
        # prediction: quadratic (three points) or linear (two) extrapolation along lattice
        # lines, else parallelogram completion; the reference neighbour is the last axis
        # neighbour used, else the first diagonal one
        sx = 0.0
        sy = 0.0
        k = 0
        ra = 0
        rb = 0
        for d in range(8):
            da = DIR_A[d]
            db = DIR_B[d]
            a1 = lat_get(occ, qa - da, qb - db)
            if a1 < 0:
                continue
            a2 = lat_get(occ, qa - 2 * da, qb - 2 * db)
            if a2 < 0:
                continue
            a3 = lat_get(occ, qa - 3 * da, qb - 3 * db)
            if a3 >= 0:
                sx += 3.0 * centre[a1, 0] - 3.0 * centre[a2, 0] + centre[a3, 0]
                sy += 3.0 * centre[a1, 1] - 3.0 * centre[a2, 1] + centre[a3, 1]
            else:
                sx += 2.0 * centre[a1, 0] - centre[a2, 0]
                sy += 2.0 * centre[a1, 1] - centre[a2, 1]
            if k == 0 or da == 0 or db == 0:
                ra = qa - da
                rb = qb - db
            k += 1
        if k == 0:
            for d1 in range(2):
                for d2 in range(2, 4):
                    d1a = DIR_A[d1]
                    d1b = DIR_B[d1]
                    d2a = DIR_A[d2]
                    d2b = DIR_B[d2]
                    ca = lat_get(occ, qa - d1a, qb - d1b)
                    cb = lat_get(occ, qa - d2a, qb - d2b)
                    cc = lat_get(occ, qa - d1a - d2a, qb - d1b - d2b)
                    if ca >= 0 and cb >= 0 and cc >= 0:
                        sx += centre[ca, 0] + centre[cb, 0] - centre[cc, 0]
                        sy += centre[ca, 1] + centre[cb, 1] - centre[cc, 1]
                        k += 1
                        ra = qa - d1a
                        rb = qb - d1b
        if k:
            px = sx / k
            py = sy / k
        elif (qa if qa >= 0 else -qa) + (qb if qb >= 0 else -qb) == 1:  # the seed's own steps
            px = centre[seed, 0] + qa * v1x + qb * v2x
            py = centre[seed, 1] + qa * v1y + qb * v2y
            ra = 0
            rb = 0
        else:
            continue
        ref = lat_get(occ, ra, rb)
        e1x = steps[ref].e1x
        e1y = steps[ref].e1y
        e2x = steps[ref].e2x
        e2y = steps[ref].e2y
        det = e1x * e2y - e1y * e2x
        if not fabs(det) > 0:
            continue
        reach = TOL * (hypot(e1x, e1y) + hypot(e2x, e2y))  # covers |α|, |β| ≤ TOL
        best = -1
        best_d = INFINITY
        rg = sorted_range_c(xs, m, px, reach)
        for i in range(rg.lo, rg.hi):
            c = by_x[i]
            dx = centre[c, 0] - px  # = α·e1 + β·e2
            dy = centre[c, 1] - py
            if used[c] or not dx * dx + dy * dy <= reach * reach:
                continue
            if rad[ref] == 0:
                n_out[0] = n
                return ZERO_DIVISION
            ratio = rad[c] / rad[ref]
            size_ok = False
            for u in range(n_ratios):
                if ratios[u] == 0:
                    n_out[0] = n
                    return ZERO_DIVISION
                q = ratio / ratios[u]
                if 1.0 / SIZE_RATIO < q < SIZE_RATIO or ((cut[c] or cut[ref]) and q < SIZE_RATIO):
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
                if sqrt(s2) > shape_tol:
                    continue
            al = (dx * e2y - dy * e2x) / det
            be = (e1x * dy - e1y * dx) / det
            if fabs(al) > TOL or fabs(be) > TOL:
                continue
            dd = al * al + be * be
            if dd < best_d:
                best = c
                best_d = dd
        if best < 0:
            continue
        if not (0 <= qa + occ.off < occ.size and 0 <= qb + occ.off < occ.size):
            if occ_enlarge(occ) != OK:
                n_out[0] = n
                return NO_MEMORY
        occ.cell[(qa + occ.off) * occ.size + qb + occ.off] = best
        pts[n].a = qa
        pts[n].b = qb
        pts[n].cand = best
        n += 1
        used[best] = 1
        # the local steps at q: from q's neighbours along each axis where there are any, else
        # the reference neighbour's
        for axis in range(2):
            da = DIR_A[2 * axis]
            db = DIR_B[2 * axis]
            fwd = lat_get(occ, qa + da, qb + db)
            bwd = lat_get(occ, qa - da, qb - db)
            if fwd >= 0:
                ex = centre[fwd, 0] - centre[best, 0]
                ey = centre[fwd, 1] - centre[best, 1]
            elif bwd >= 0:
                ex = centre[best, 0] - centre[bwd, 0]
                ey = centre[best, 1] - centre[bwd, 1]
            elif axis == 0:
                ex = steps[ref].e1x
                ey = steps[ref].e1y
            else:
                ex = steps[ref].e2x
                ey = steps[ref].e2y
            if axis == 0:
                steps[best].e1x = ex
                steps[best].e1y = ey
            else:
                steps[best].e2x = ex
                steps[best].e2y = ey
        for d in range(8):
            na = qa + DIR_A[d]
            nb = qb + DIR_B[d]
            if lat_get(occ, na, nb) < 0:
                queue[2 * tail] = na
                queue[2 * tail + 1] = nb
                tail += 1
    n_out[0] = n
    return OK


def fit_grid(const int64_t[:, :, ::1] mats, const int64_t[::1] dets, double sign, const int64_t[:, ::1] t,
             const int64_t[:, ::1] keys, const int64_t[::1] lo, const int64_t[:, ::1] occ):
    """grid._fits for one set of unimodular matrices ``mats`` (K, 2, 2) with determinants
    ``dets``: every placement A·t + c ⊆ G of the target's lattice points t (N, 2) into a grown
    lattice (its keys (L, 2), smallest key lo and occupancy occ: candidate index or −1), as an
    (S, N) int64 array of candidate indices per id. In the matrices' order, and per matrix the
    translations that put target point 0 on each grown key in turn (the keys' order); A is
    skipped when mirrored (``sign``: the sign of the image lattice's orientation × the
    target's, times det A, not positive)."""
    cdef Py_ssize_t n = t.shape[0]
    if n == 0:
        raise ValueError("zero-size array to reduction operation maximum which has no identity")
    cdef Py_ssize_t cap = 16, m = 0
    cdef int64_t *found = <int64_t *>malloc(cap * n * sizeof(int64_t))
    cdef int64_t *at = <int64_t *>malloc(2 * n * sizeof(int64_t))
    cdef Status status = OK
    cdef int64_t[:, ::1] view
    try:
        if found == NULL or at == NULL:
            raise MemoryError()
        with nogil:
            status = _fit(mats, dets, sign, t, keys, lo, occ, at, &found, &cap, &m)
        if status == NO_MEMORY:
            raise MemoryError("whole-grid placement: solutions")
        out = np.empty((m, n), np.int64)
        if m:
            view = out
            memcpy(&view[0, 0], found, m * n * sizeof(int64_t))
    finally:
        free(found)
        free(at)
    return out


cdef Status _fit(const int64_t[:, :, ::1] mats, const int64_t[::1] dets, double sign, const int64_t[:, ::1] t,
                 const int64_t[:, ::1] keys, const int64_t[::1] lo, const int64_t[:, ::1] occ, int64_t *at,
                 int64_t **found, Py_ssize_t *cap, Py_ssize_t *n_found) noexcept nogil:
    cdef Py_ssize_t n = t.shape[0], h = occ.shape[0], w = occ.shape[1], k, i, ci, m = 0
    cdef int64_t min0, max0, min1, max1, c0, c1, p0, p1
    cdef int64_t *grown
    cdef bint fits
    for k in range(mats.shape[0]):
        if sign * dets[k] <= 0:
            continue  # mirrored
        for i in range(n):
            at[2 * i] = mats[k, 0, 0] * t[i, 0] + mats[k, 0, 1] * t[i, 1]
            at[2 * i + 1] = mats[k, 1, 0] * t[i, 0] + mats[k, 1, 1] * t[i, 1]
        min0 = max0 = at[0]
        min1 = max1 = at[1]
        for i in range(1, n):
            if at[2 * i] < min0:
                min0 = at[2 * i]
            if at[2 * i] > max0:
                max0 = at[2 * i]
            if at[2 * i + 1] < min1:
                min1 = at[2 * i + 1]
            if at[2 * i + 1] > max1:
                max1 = at[2 * i + 1]
        if max0 - min0 >= h or max1 - min1 >= w:
            continue
        for ci in range(keys.shape[0]):
            c0 = keys[ci, 0] - at[0] - lo[0]
            c1 = keys[ci, 1] - at[1] - lo[1]
            fits = True
            for i in range(n):
                p0 = at[2 * i] + c0
                p1 = at[2 * i + 1] + c1
                if p0 < 0 or p0 >= h or p1 < 0 or p1 >= w or occ[p0, p1] < 0:
                    fits = False
                    break
            if not fits:
                continue
            if m == cap[0]:
                grown = <int64_t *>realloc(found[0], 2 * cap[0] * n * sizeof(int64_t))
                if grown == NULL:
                    n_found[0] = m
                    return NO_MEMORY
                found[0] = grown
                cap[0] *= 2
            for i in range(n):
                found[0][m * n + i] = occ[at[2 * i] + c0, at[2 * i + 1] + c1]
            m += 1
    n_found[0] = m
    return OK

"""Compiled passes of the dot candidates (heikkila_cli.detect.candidates): the components'
statistics and moments, the y-sorted range search, the cluster test and the overlap
suppression across pyramid levels.

Built ahead of time by setup.py (Cython, with the package's ``pip install .``; no JIT at run
time). The arithmetic is that of the numba kernels these replace, in the same order, so the
results are the same bits; the sorted searches and the argsort are numba's (``_candidates.pxd``,
which heikkila_cli.detect._grid shares). The work runs without the GIL.
"""

import numpy as np

from libc.math cimport hypot, isnan, INFINITY, NAN
from libc.stdint cimport int32_t, int64_t
from libc.stdlib cimport free, malloc
from libc.string cimport memcpy


cdef struct LabelStats:
    # one connected component; the moments are relative to its box's corner (x0, y0)
    double area
    double x0
    double y0
    double x1
    double y1
    double m10
    double m01
    double m20
    double m11
    double m02


# the columns of label_stats' result, in order (the fields of LabelStats)
LABEL_STATS_FIELDS = ("area", "x0", "y0", "x1", "y1", "m10", "m01", "m20", "m11", "m02")
_LABEL_STATS = np.dtype([(f, np.float64) for f in LABEL_STATS_FIELDS])


def label_stats(const int32_t[:, ::1] labels, Py_ssize_t n):
    """Per label: area, bounding box x0, y0, x1, y1, and the moments m10, m01, m20, m11, m02
    of its pixels relative to the box's corner (float64, exact); row 0 (the background, most
    of the pixels) is left empty. An (n, 10) float64 array, columns ``LABEL_STATS_FIELDS``.

    ``labels``: cv2.connectedComponents' CV_32S labels, 0 … n − 1."""
    arr = np.zeros(n, _LABEL_STATS)
    cdef LabelStats[::1] st = arr
    cdef Py_ssize_t k
    cdef LabelStats *base = &st[0] if n else NULL
    with nogil:
        for k in range(n):
            st[k].x0 = INFINITY
            st[k].y0 = INFINITY
            st[k].x1 = -1.0
            st[k].y1 = -1.0
        _label_pass(labels, base, False)  # areas and boxes first: the moments are relative to the box
        _label_pass(labels, base, True)
    return arr.view(np.float64).reshape(n, len(LABEL_STATS_FIELDS))


cdef void _label_pass(const int32_t[:, ::1] labels, LabelStats *base, bint moments) noexcept nogil:
    """One raster pass over the labels, adding each labelled pixel to its label's box (or, with
    ``moments``, to its moments); the background, most of the image, is skipped eight pixels
    at a time."""
    cdef Py_ssize_t h = labels.shape[0], w = labels.shape[1], x, y, k, end
    cdef const int32_t *row
    for y in range(h):
        row = &labels[y, 0]
        x = 0
        while x < w:
            if x + 8 <= w and not (row[x] | row[x + 1] | row[x + 2] | row[x + 3] | row[x + 4] | row[x + 5]
                                   | row[x + 6] | row[x + 7]):
                x += 8
                continue
            end = x + 8 if x + 8 <= w else w
            while x < end:
                k = row[x]
                if k:
                    if moments:
                        _add_to_moments(base + k, x, y)
                    else:
                        _add_to_box(base + k, x, y)
                x += 1


cdef inline void _add_to_box(LabelStats *s, Py_ssize_t x, Py_ssize_t y) noexcept nogil:
    cdef double fx = x, fy = y
    s.area += 1.0
    # numba's min(a, b) / max(a, b): b when b < a (b > a), else a
    s.x0 = fx if fx < s.x0 else s.x0
    s.y0 = fy if fy < s.y0 else s.y0
    s.x1 = fx if fx > s.x1 else s.x1
    s.y1 = fy if fy > s.y1 else s.y1


cdef inline void _add_to_moments(LabelStats *s, Py_ssize_t x, Py_ssize_t y) noexcept nogil:
    cdef double dx = x - s.x0, dy = y - s.y0
    s.m10 += dx
    s.m01 += dy
    s.m20 += dx * dx
    s.m11 += dx * dy
    s.m02 += dy * dy


def sorted_range(values, double y, double r):
    """The index range (lo, hi) of the sorted ``values`` within r of y, and a little more (the
    distance tests that follow decide): numpy.searchsorted(values, y − r − pad) and
    searchsorted(values, y + r + pad, side="right"), pad = 1e-9·r + 1e-9 (``values`` as
    float64; the compiled passes call the same search, ``sorted_range_c``, directly)."""
    cdef const double[::1] v = np.ascontiguousarray(values, dtype=np.float64)
    cdef IndexRange rg
    cdef const double *p = &v[0] if v.shape[0] else NULL
    with nogil:
        rg = sorted_range_c(p, v.shape[0], y, r)
    return rg.lo, rg.hi


cdef double *_column(const double[:, ::1] a, Py_ssize_t col) except NULL:
    """A malloc'd copy of column ``col`` of a (n, 2) array (the caller frees it)."""
    cdef Py_ssize_t n = a.shape[0], i
    cdef double *out = <double *>malloc((n if n else 1) * sizeof(double))
    if out == NULL:
        raise MemoryError()
    for i in range(n):
        out[i] = a[i, col]
    return out


cdef int64_t *_ints(Py_ssize_t n) except NULL:
    cdef int64_t *out = <int64_t *>malloc((n if n else 1) * sizeof(int64_t))
    if out == NULL:
        raise MemoryError()
    return out


def clusters(const double[:, ::1] centre, const double[::1] radius, const int64_t[::1] scale):
    """Which regions are clusters of dots rather than dots (see candidates._merge): a bool (n,)
    array.

    A coarse-level region that holds (within its radius) two finer regions less than half its
    radius across is a cluster. Of the others, one that holds two separate blobs of one finer
    level, each at least a quarter of the region's radius and reaching at least half its own
    radius into it, is a large dot merged with its neighbour where the pyramid blurs the gap
    between them (a marker dot twice the size of the others, say). Finer levels are tried
    in turn, the finest first. "Within r" is the test of cKDTree.query_ball_point:
    dx² + dy² ≤ r²."""
    cdef Py_ssize_t n = radius.shape[0], i, j, k, a, b, m, count, ja, jb, u, n_levels
    out = np.zeros(n, np.uint8)
    cdef unsigned char[::1] res = out
    cdef double *ys = _column(centre, 1)
    cdef int64_t *order = NULL
    cdef int64_t *near = NULL
    cdef int64_t *levels = NULL
    cdef unsigned char *merged = NULL
    cdef double r, reach, dx, dy, d
    cdef int64_t s
    cdef IndexRange rg
    try:
        order = _ints(n)
        near = _ints(n)
        levels = _ints(n)
        merged = <unsigned char *>malloc(n if n else 1)
        if merged == NULL:
            raise MemoryError()
        with nogil:
            argsort_c(ys, n, order)
            for i in range(n):
                ys[i] = centre[order[i], 1]
            # res: the clusters, first
            for i in range(n):
                merged[i] = 0
                if scale[i] == 1:
                    continue
                r = radius[i]
                rg = sorted_range_c(ys, n, centre[i, 1], r)
                count = 0
                for k in range(rg.lo, rg.hi):
                    j = order[k]
                    dx = centre[j, 0] - centre[i, 0]
                    dy = centre[j, 1] - centre[i, 1]
                    if dx * dx + dy * dy <= r * r and scale[j] < scale[i] and radius[j] < 0.5 * r:
                        count += 1
                res[i] = count >= 2
            # the pyramid levels present (np.unique(scale): ascending)
            n_levels = 0
            for i in range(n):
                levels[i] = scale[i]
            _sort_ints(levels, n)
            for i in range(n):
                if i == 0 or levels[i] != levels[n_levels - 1]:
                    levels[n_levels] = levels[i]
                    n_levels += 1
            for u in range(n_levels):
                s = levels[u]
                count = 0
                for i in range(n):
                    count += scale[i] == s
                if count < 2:
                    continue
                for i in range(n):
                    if res[i] or merged[i] or scale[i] <= s:
                        continue
                    r = radius[i]
                    reach = 1.5 * r
                    rg = sorted_range_c(ys, n, centre[i, 1], reach)
                    m = 0
                    count = 0
                    for k in range(rg.lo, rg.hi):
                        j = order[k]
                        if scale[j] != s:
                            continue
                        dx = centre[j, 0] - centre[i, 0]
                        dy = centre[j, 1] - centre[i, 1]
                        if dx * dx + dy * dy <= reach * reach:
                            count += 1
                            if radius[j] >= 0.25 * r and hypot(dx, dy) < r + 0.5 * radius[j]:
                                near[m] = j
                                m += 1
                    if count < 2:
                        continue
                    for a in range(m):
                        for b in range(a + 1, m):
                            ja = near[a]
                            jb = near[b]
                            d = hypot(centre[jb, 0] - centre[ja, 0], centre[jb, 1] - centre[ja, 1])
                            if d > 0.9 * (radius[jb] + radius[ja]):
                                merged[i] = 1
            for i in range(n):
                res[i] = res[i] | merged[i]
    finally:
        free(ys)
        free(order)
        free(near)
        free(levels)
        free(merged)
    return out.view(np.bool_)


cdef inline void _sort_ints(int64_t *a, Py_ssize_t n) noexcept nogil:
    """Ascending insertion sort (a few pyramid levels repeated: n small runs)."""
    cdef Py_ssize_t i, j
    cdef int64_t v
    for i in range(1, n):
        v = a[i]
        j = i
        while j > 0 and a[j - 1] > v:
            a[j] = a[j - 1]
            j -= 1
        a[j] = v


cdef double _median(const double[::1] x, double *work) noexcept nogil:
    """numpy.median of x (n ≥ 1, no NaN): the middle value, or the mean (a + b) / 2 of the two
    middle ones; ``work`` holds n doubles and n int64s of scratch."""
    cdef Py_ssize_t n = x.shape[0], i
    cdef int64_t *idx = <int64_t *>(work + n)
    for i in range(n):
        work[i] = x[i]
    argsort_c(work, n, idx)
    if n & 1 == 0:
        return (work[idx[(n >> 1) - 1]] + work[idx[n >> 1]]) / 2
    return work[idx[n >> 1]]


def suppress(const int64_t[::1] order, const double[:, ::1] centre, const double[::1] radius):
    """Greedy choice in ``order``: a region is kept unless a kept one lies within 0.8 × the
    larger of their radii (centre distance); the indices kept, in order (int64). A kept
    region's neighbours are looked for within 0.8 × its radius (at least that of the ordinary
    ones, 3 × the median) and among the few larger regions one by one."""
    cdef Py_ssize_t n = radius.shape[0], n_order = order.shape[0], i, j, k, m, n_big, span, t
    if n == 0:
        raise ValueError("zero-size array to reduction operation maximum which has no identity")
    out = np.empty(n_order, np.int64)
    cdef int64_t[::1] kept = out
    cdef double *ys = _column(centre, 1)
    cdef int64_t *by_y = NULL
    cdef int64_t *big = NULL
    cdef unsigned char *taken = NULL
    cdef double *work = NULL
    cdef double reach, r0, rmax, ri, rj, dx, dy
    cdef IndexRange rg
    m = 0
    try:
        by_y = _ints(n)
        big = _ints(n)
        taken = <unsigned char *>malloc(n)
        work = <double *>malloc(n * (sizeof(double) + sizeof(int64_t)))
        if taken == NULL or work == NULL:
            raise MemoryError()
        with nogil:
            argsort_c(ys, n, by_y)
            for i in range(n):
                ys[i] = centre[by_y[i], 1]
            # radius.max() (NaN if any is)
            rmax = radius[0]
            for i in range(n):
                if isnan(radius[i]):
                    rmax = NAN
                    break
                if radius[i] > rmax:
                    rmax = radius[i]
            reach = 0.8 * rmax
            r0 = 3.0 * _median(radius, work)
            n_big = 0
            for i in range(n):
                taken[i] = 0
                if radius[i] > r0:
                    big[n_big] = i
                    n_big += 1
            m = 0
            for t in range(n_order):
                i = order[t]
                if taken[i]:
                    continue
                kept[m] = i
                m += 1
                ri = radius[i]
                rg = sorted_range_c(ys, n, centre[i, 1], 0.8 * (r0 if r0 > ri else ri))  # max(radius[i], r0)
                span = rg.hi - rg.lo
                for k in range(span + n_big):
                    j = by_y[rg.lo + k] if k < span else big[k - span]
                    dx = centre[j, 0] - centre[i, 0]
                    dy = centre[j, 1] - centre[i, 1]
                    rj = radius[j]
                    if dx * dx + dy * dy <= reach * reach and hypot(dx, dy) < 0.8 * (ri if ri > rj else rj):
                        taken[j] = 1
    finally:
        free(ys)
        free(by_y)
        free(big)
        free(taken)
        free(work)
    return out[:m]


def argsort(const double[::1] keys):
    """The order the passes sort by (numba's np.argsort: quicksort, NaNs last; its order of
    equal keys is not numpy's), as int64: the compiled ``argsort_c``, for the tests."""
    cdef Py_ssize_t n = keys.shape[0]
    out = np.empty(n, np.int64)
    cdef int64_t[::1] r = out
    if n:
        with nogil:
            argsort_c(&keys[0], n, &r[0])
    return out

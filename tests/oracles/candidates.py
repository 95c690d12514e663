"""Reference for heikkila_cli.detect._candidates: the numba kernels of detect/candidates.py as
they were before the port (commit 13e4b07), run as plain Python (the decorator removed), and
numba's own np.argsort (numba/misc/quicksort.py, kind="quicksort", NaNs last) that they ran,
in Python: its order of equal keys is not numpy's."""

import math

import numpy as np


def _lt(a, b):
    return a < b or (math.isnan(b) and not math.isnan(a))


def numba_argsort(keys):
    """numba's np.argsort(keys): quicksort, median-of-three pivots, insertion sort below 15."""
    A = [float(v) for v in keys]
    R = list(range(len(A)))

    def insertion_sort(low, high):
        for i in range(low + 1, high + 1):
            k = R[i]
            v = A[k]
            j = i
            while j > low and _lt(v, A[R[j - 1]]):
                R[j] = R[j - 1]
                j -= 1
            R[j] = k

    def partition(low, high):
        mid = (low + high) >> 1
        if _lt(A[R[mid]], A[R[low]]):
            R[low], R[mid] = R[mid], R[low]
        if _lt(A[R[high]], A[R[mid]]):
            R[high], R[mid] = R[mid], R[high]
        if _lt(A[R[mid]], A[R[low]]):
            R[low], R[mid] = R[mid], R[low]
        pivot = A[R[mid]]
        R[high], R[mid] = R[mid], R[high]
        i, j = low, high - 1
        while True:
            while i < high and _lt(A[R[i]], pivot):
                i += 1
            while j >= low and _lt(pivot, A[R[j]]):
                j -= 1
            if i >= j:
                break
            R[i], R[j] = R[j], R[i]
            i += 1
            j -= 1
        R[i], R[high] = R[high], R[i]
        return i

    if len(A) >= 2:
        stack = [(0, len(A) - 1)]
        while stack:
            low, high = stack.pop()
            while high - low >= 15:
                i = partition(low, high)
                if high - i > i - low:
                    if high > i:
                        stack.append((i + 1, high))
                    high = i - 1
                else:
                    if i > low:
                        stack.append((low, i - 1))
                    low = i + 1
            insertion_sort(low, high)
    return np.array(R, dtype=np.int64)

def label_stats(labels, n):
    """Per label: area, bounding box x0, y0, x1, y1, and the moments m10, m01, m20, m11, m02
    of its pixels relative to the box's corner (float64, exact); row 0 (the background, most
    of the pixels) is left empty."""
    st = np.zeros((n, 10))
    st[:, 1:3] = np.inf
    st[:, 3:5] = -1.0
    h, w = labels.shape
    for y in range(h):
        for x in range(w):
            k = labels[y, x]
            if not k:
                continue
            st[k, 0] += 1.0
            st[k, 1], st[k, 2] = min(st[k, 1], x), min(st[k, 2], y)
            st[k, 3], st[k, 4] = max(st[k, 3], x), max(st[k, 4], y)
    for y in range(h):
        for x in range(w):
            k = labels[y, x]
            if k:
                dx, dy = x - st[k, 1], y - st[k, 2]
                st[k, 5] += dx
                st[k, 6] += dy
                st[k, 7] += dx * dx
                st[k, 8] += dx * dy
                st[k, 9] += dy * dy
    return st


def sorted_range(values, y, r):
    """The index range of the sorted ``values`` within r of y, and a little more (the distance
    tests that follow decide)."""
    pad = 1e-9 * r + 1e-9
    return np.searchsorted(values, y - r - pad), np.searchsorted(values, y + r + pad, side="right")


def clusters(centre, radius, scale):
    """Which regions are clusters of dots rather than dots (see candidates._merge).

    A coarse-level region that holds (within its radius) two finer regions less than half its
    radius across is a cluster. Of the others, one that holds two separate blobs of one finer
    level, each at least a quarter of the region's radius and reaching at least half its own
    radius into it, is a large dot merged with its neighbour where the pyramid blurs the gap
    between them (a marker dot twice the size of the others, say). Finer levels are tried
    in turn, the finest first. "Within r" is the test of cKDTree.query_ball_point:
    dx² + dy² ≤ r²."""
    n = len(radius)
    order = numba_argsort(centre[:, 1])
    ys = centre[order, 1]
    cluster = np.zeros(n, np.bool_)
    for i in range(n):
        if scale[i] == 1:
            continue
        r = radius[i]
        lo, hi = sorted_range(ys, centre[i, 1], r)
        count = 0
        for k in range(lo, hi):
            j = order[k]
            dx, dy = centre[j, 0] - centre[i, 0], centre[j, 1] - centre[i, 1]
            if dx * dx + dy * dy <= r * r and scale[j] < scale[i] and radius[j] < 0.5 * r:
                count += 1
        cluster[i] = count >= 2
    merged = np.zeros(n, np.bool_)
    near = np.empty(n, np.int64)
    for s in np.unique(scale):
        if np.count_nonzero(scale == s) < 2:
            continue
        for i in range(n):
            if cluster[i] or merged[i] or scale[i] <= s:
                continue
            r = radius[i]
            reach = 1.5 * r
            lo, hi = sorted_range(ys, centre[i, 1], reach)
            m = 0
            count = 0
            for k in range(lo, hi):
                j = order[k]
                if scale[j] != s:
                    continue
                dx, dy = centre[j, 0] - centre[i, 0], centre[j, 1] - centre[i, 1]
                if dx * dx + dy * dy <= reach * reach:
                    count += 1
                    if radius[j] >= 0.25 * r and math.hypot(dx, dy) < r + 0.5 * radius[j]:
                        near[m] = j
                        m += 1
            if count < 2:
                continue
            for a in range(m):
                for b in range(a + 1, m):
                    ja, jb = near[a], near[b]
                    d = math.hypot(centre[jb, 0] - centre[ja, 0], centre[jb, 1] - centre[ja, 1])
                    if d > 0.9 * (radius[jb] + radius[ja]):
                        merged[i] = True
    return cluster | merged


def suppress(order, centre, radius):
    """Greedy choice in ``order``: a region is kept unless a kept one lies within 0.8 × the
    larger of their radii (centre distance); the indices kept, in order. A kept region's
    neighbours are looked for within 0.8 × its radius (at least that of the ordinary ones,
    3 × the median) and among the few larger regions one by one."""
    n = len(radius)
    by_y = numba_argsort(centre[:, 1])
    ys = centre[by_y, 1]
    reach = 0.8 * radius.max()
    r0 = 3.0 * np.median(radius)
    big = np.flatnonzero(radius > r0)
    taken = np.zeros(n, np.bool_)
    kept = np.empty(len(order), np.int64)
    m = 0
    for i in order:
        if taken[i]:
            continue
        kept[m] = i
        m += 1
        lo, hi = sorted_range(ys, centre[i, 1], 0.8 * max(radius[i], r0))
        for k in range(hi - lo + big.size):
            j = by_y[lo + k] if k < hi - lo else big[k - (hi - lo)]
            dx, dy = centre[j, 0] - centre[i, 0], centre[j, 1] - centre[i, 1]
            if dx * dx + dy * dy <= reach * reach and math.hypot(dx, dy) < 0.8 * max(radius[j], radius[i]):
                taken[j] = True
    return kept[:m]



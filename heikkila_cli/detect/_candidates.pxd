# Shared compiled helpers of the candidate and grid passes (heikkila_cli.detect._candidates and
# heikkila_cli.detect._grid cimport them; inline, so no run-time import between the modules).
#
# Both reproduce numba's own implementations bit for bit, which the kernels ran before they
# were compiled ahead of time (issue 24): numpy.searchsorted's binary search and numba's
# quicksort argsort (numba/misc/quicksort.py: median-of-three partitions, insertion sort below
# 15 elements; NaNs last). The argsort's order of equal keys is that quicksort's, not numpy's.

from libc.math cimport isnan
from libc.stdint cimport int64_t


cdef struct IndexRange:
    Py_ssize_t lo  # first index in range
    Py_ssize_t hi  # one past the last


cdef inline bint _lt_float(double a, double b) noexcept nogil:
    # numba's lt_floats (numpy's order: NaN after everything)
    return a < b or (isnan(b) and not isnan(a))


cdef inline Py_ssize_t _search_left(const double *values, Py_ssize_t n, double key) noexcept nogil:
    """numpy.searchsorted(values, key, side="left") (numba's version)."""
    cdef Py_ssize_t lo = 0, hi = n, mid
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if _lt_float(values[mid], key):
            lo = mid + 1
        else:
            hi = mid
    return lo


cdef inline Py_ssize_t _search_right(const double *values, Py_ssize_t n, double key) noexcept nogil:
    """numpy.searchsorted(values, key, side="right") (numba's version)."""
    cdef Py_ssize_t lo = 0, hi = n, mid
    cdef bint le
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        le = True if isnan(key) else values[mid] <= key
        if le:
            lo = mid + 1
        else:
            hi = mid
    return lo


cdef inline IndexRange sorted_range_c(const double *values, Py_ssize_t n, double y, double r) noexcept nogil:
    """The index range of the sorted ``values`` within r of y, and a little more (the distance
    tests that follow decide)."""
    cdef double pad = 1e-9 * r + 1e-9
    cdef IndexRange out
    out.lo = _search_left(values, n, y - r - pad)
    out.hi = _search_right(values, n, y + r + pad)
    return out


cdef inline void _insertion_sort(const double *A, int64_t *R, Py_ssize_t low, Py_ssize_t high) noexcept nogil:
    cdef Py_ssize_t i, j
    cdef int64_t k
    cdef double v
    if high <= low:
        return
    for i in range(low + 1, high + 1):
        k = R[i]
        v = A[k]
        j = i
        while j > low and _lt_float(v, A[R[j - 1]]):
            R[j] = R[j - 1]
            j -= 1
        R[j] = k


cdef inline Py_ssize_t _partition(const double *A, int64_t *R, Py_ssize_t low, Py_ssize_t high) noexcept nogil:
    cdef Py_ssize_t mid = (low + high) >> 1, i, j
    cdef int64_t tmp
    cdef double pivot
    if _lt_float(A[R[mid]], A[R[low]]):
        tmp = R[low]; R[low] = R[mid]; R[mid] = tmp
    if _lt_float(A[R[high]], A[R[mid]]):
        tmp = R[high]; R[high] = R[mid]; R[mid] = tmp
    if _lt_float(A[R[mid]], A[R[low]]):
        tmp = R[low]; R[low] = R[mid]; R[mid] = tmp
    pivot = A[R[mid]]
    tmp = R[high]; R[high] = R[mid]; R[mid] = tmp
    i = low
    j = high - 1
    while True:
        while i < high and _lt_float(A[R[i]], pivot):
            i += 1
        while j >= low and _lt_float(pivot, A[R[j]]):
            j -= 1
        if i >= j:
            break
        tmp = R[i]; R[i] = R[j]; R[j] = tmp
        i += 1
        j -= 1
    tmp = R[i]; R[i] = R[high]; R[high] = tmp
    return i


cdef inline void argsort_c(const double *A, Py_ssize_t n, int64_t *R) noexcept nogil:
    """R = numba's np.argsort(A) (kind="quicksort") of the n keys A."""
    cdef Py_ssize_t stack_lo[100]
    cdef Py_ssize_t stack_hi[100]
    cdef Py_ssize_t depth, low, high, i
    for i in range(n):
        R[i] = i
    if n < 2:
        return
    stack_lo[0] = 0
    stack_hi[0] = n - 1
    depth = 1
    while depth > 0:
        depth -= 1
        low = stack_lo[depth]
        high = stack_hi[depth]
        while high - low >= 15:
            # the larger part waits on the stack: depth ≤ log2(n) < 100
            i = _partition(A, R, low, high)
            if high - i > i - low:
                if high > i:
                    stack_lo[depth] = i + 1
                    stack_hi[depth] = high
                    depth += 1
                high = i - 1
            else:
                if i > low:
                    stack_lo[depth] = low
                    stack_hi[depth] = i - 1
                    depth += 1
                low = i + 1
        _insertion_sort(A, R, low, high)

"""Compiled byte scans for :mod:`heikkila_cli.numtext` (delimited tables at C speed) and
:mod:`heikkila_cli.artefacts` (long numeric JSON arrays): field boundaries, Clinger's fast
path of decimal → double, ``%.15g`` of doubles, and JSON lists from that text.

Cython, compiled ahead of time by ``setup.py`` (``pip install .``, or ``python setup.py
build_ext --inplace`` in a checkout) with bounds and wrap-around checks off, C division and
no fast-math or fused multiply-add (``-ffp-contract=off``): IEEE arithmetic in source order,
so the bytes written and the values parsed are those of the numba kernels this replaces.
Nothing is compiled on first use.  Every pass runs without the GIL.

Array layouts at the boundary (int64 columns, named by :data:`ROW`, :data:`FIELD`,
:data:`SPAN` and :data:`ARRAY`): a table's ``rows`` (start, end), its two chosen ``fields``
(a start, a end, b start, b end), token ``spans`` (start, end) and found JSON ``arrays``
(start, end, rows, width, first token, tokens).  Status codes (negative returns) are in
:class:`Scan` and :class:`Arrays`.
"""

from enum import IntEnum

from libc.math cimport floor, isfinite, log10
from libc.stdint cimport int64_t, uint8_t


# ------------------------------------------------------------------------- names of things

cdef enum ScanStatus:  # scan's negative return
    WRONG_FIELD_COUNT = -1  # a row has not ``nf`` fields

cdef enum ArraysStatus:  # numeric_arrays' negative return
    TABLES_FULL = -1  # ``arrays`` has no room for another array
    TOKENS_FULL = -2  # numeric_arrays_from: ``tokens`` has no room for the array at ``resume``

cdef enum:
    NOT_FOUND = -1  # the JSON helpers: no number / no row / no numeric array here


class Scan(IntEnum):
    """:func:`scan`'s status (its return when not a row count)."""
    WRONG_FIELD_COUNT = -1


class Arrays(IntEnum):
    """:func:`numeric_arrays`' status (its return when not an array count)."""
    TABLES_FULL = -1
    TOKENS_FULL = -2


cdef enum:  # columns of rows (n, 2)
    ROW_START = 0
    ROW_END = 1

cdef enum:  # columns of fields (n, 4): the two fields a (before) and b of each row
    A_START = 0
    A_END = 1
    B_START = 2
    B_END = 3

cdef enum:  # columns of spans / tokens (n, 2)
    SPAN_START = 0
    SPAN_END = 1

cdef enum:  # columns of arrays (n, 6)
    ARRAY_START = 0
    ARRAY_END = 1
    ARRAY_ROWS = 2   # 0: one level
    ARRAY_WIDTH = 3
    ARRAY_FIRST = 4  # first token
    ARRAY_USED = 5   # tokens

ROW = {"start": ROW_START, "end": ROW_END}
FIELD = {"a_start": A_START, "a_end": A_END, "b_start": B_START, "b_end": B_END}
SPAN = {"start": SPAN_START, "end": SPAN_END}
ARRAY = {"start": ARRAY_START, "end": ARRAY_END, "rows": ARRAY_ROWS, "width": ARRAY_WIDTH,
         "first": ARRAY_FIRST, "used": ARRAY_USED}

cdef enum:  # the bytes looked at
    NL = 10
    CR = 13
    TAB = 9
    SPACE = 32
    QUOTE = 34
    PLUS = 43
    COMMA = 44
    MINUS = 45
    DOT = 46
    ZERO = 48
    NINE = 57
    UPPER_E = 69
    OPEN = 91
    BACKSLASH = 92
    CLOSE = 93
    LOWER_E = 101


cdef struct TwoProduct:
    double p    # a·b rounded
    double err  # a·b − p, exactly

cdef struct JsonNumber:
    int64_t end   # NOT_FOUND when there is none
    bint integer  # an integer literal (no fraction, no exponent)

cdef struct NumberRow:
    int64_t close       # position of the closing bracket, NOT_FOUND when not such a row
    int64_t next_token  # the next free token
    bint full           # NOT_FOUND because the token table had no room

cdef struct NumericArray:
    int64_t end    # one past the closing bracket, NOT_FOUND when not a numeric array
    int64_t rows   # 0: one level
    int64_t width  # row width (two levels)
    int64_t used   # tokens used
    bint full      # NOT_FOUND because the token table had no room


cdef double P10[23]  # 10**k, exact for k ≤ 22 (built by multiplication, as numba did)
P10[0] = 1.0
for _k in range(1, 23):
    P10[_k] = P10[_k - 1] * 10.0
del _k


cdef inline bint is_digit(uint8_t c) noexcept nogil:
    return ZERO <= c <= NINE


# ------------------------------------------------------------------------- delimited tables

def scan(const uint8_t[::1] buf, int64_t delim, int64_t nf, int64_t ia, int64_t ib,
         int64_t[:, ::1] rows, int64_t[:, ::1] fields):
    """Rows (start, end) and fields ia, ib (start, end) of each line of ``buf``; the
    number of rows, or −1 (``Scan.WRONG_FIELD_COUNT``) when a row has not ``nf`` fields."""
    cdef int64_t size = buf.shape[0], nrows = rows.shape[0], n = 0, start = 0, k = 0, i, c
    # raw pointers: a store through an int64 memoryview would make the compiler reload the
    # views' data and strides at every byte
    cdef const uint8_t* b = &buf[0] if size else NULL
    cdef int64_t* row = &rows[0, 0] if nrows else NULL
    cdef int64_t* field = &fields[0, 0] if fields.shape[0] else NULL
    cdef int64_t rw = rows.shape[1], fw = fields.shape[1]
    with nogil:
        for i in range(size + 1):
            c = b[i] if i < size else NL
            if c == delim or c == NL:
                if k == ia:
                    field[fw * n + A_START] = start
                    field[fw * n + A_END] = i
                if k == ib:
                    field[fw * n + B_START] = start
                    field[fw * n + B_END] = i
                k += 1
                start = i + 1
                if c == NL:
                    if k != nf:
                        n = WRONG_FIELD_COUNT
                        break
                    row[rw * n + ROW_END] = i
                    n += 1
                    if n < nrows:
                        row[rw * n + ROW_START] = i + 1
                    k = 0
                    if i + 1 >= size:
                        break
    return n


def assemble(const uint8_t[::1] buf, const int64_t[:, ::1] rows, const int64_t[:, ::1] fields,
             const uint8_t[::1] fa, const int64_t[::1] offa, const uint8_t[::1] fb,
             const int64_t[::1] offb, uint8_t[::1] out):
    """Each row with its fields a, b (spans ``fields``, a before b) replaced by the texts
    ``fa``/``fb`` (row r at offsets off[r] … off[r + 1] − 1); returns the length used."""
    cdef int64_t j = 0, r, i
    with nogil:
        for r in range(rows.shape[0]):
            for i in range(rows[r, ROW_START], fields[r, A_START]):
                out[j] = buf[i]
                j += 1
            for i in range(offa[r], offa[r + 1] - 1):
                out[j] = fa[i]
                j += 1
            for i in range(fields[r, A_END], fields[r, B_START]):
                out[j] = buf[i]
                j += 1
            for i in range(offb[r], offb[r + 1] - 1):
                out[j] = fb[i]
                j += 1
            for i in range(fields[r, B_END], rows[r, ROW_END]):
                out[j] = buf[i]
                j += 1
            out[j] = NL
            j += 1
    return j


# ------------------------------------------------------------------------- decimal → double

def parse_floats(const uint8_t[::1] buf, const int64_t[:, ::1] spans, double[::1] out, uint8_t[::1] exact):
    """The decimal number in each span → ``out``, when it converts exactly in one step: an
    integer mantissa below 2⁵³ and a power of ten of at most 22, one correctly rounded
    product or quotient (Clinger's fast path).  ``exact[r]`` (a bool array) is False where
    that does not hold (more digits, a larger exponent, or not such a number): the caller
    converts those another way, and ``out[r]`` is left as it was."""
    cdef int64_t r, i, e, m, digits, scale, x
    cdef bint neg, seen, ok, eneg, seen_e
    cdef double v
    cdef int64_t nspans = spans.shape[0], sw = spans.shape[1]
    # raw pointers: the bool stores (a char type, which may alias anything) would make the
    # compiler reload the views' data and strides at every byte
    cdef const uint8_t* buf_p = &buf[0] if buf.shape[0] else NULL
    cdef const int64_t* span = &spans[0, 0] if nspans else NULL
    cdef double* out_p = &out[0] if out.shape[0] else NULL
    cdef uint8_t* exact_p = &exact[0] if exact.shape[0] else NULL
    with nogil:
        for r in range(nspans):
            i = span[sw * r + SPAN_START]
            e = span[sw * r + SPAN_END]
            neg = i < e and buf_p[i] == MINUS
            if i < e and (buf_p[i] == MINUS or buf_p[i] == PLUS):
                i += 1
            m = 0
            digits = 0
            scale = 0
            seen = False
            ok = True
            while i < e and is_digit(buf_p[i]):
                if m > 0 or buf_p[i] != ZERO:
                    digits += 1
                if digits <= 18:
                    m = m * 10 + (buf_p[i] - ZERO)
                else:
                    scale += 1
                seen = True
                i += 1
            if i < e and buf_p[i] == DOT:
                i += 1
                while i < e and is_digit(buf_p[i]):
                    if m > 0 or buf_p[i] != ZERO:
                        digits += 1
                    if digits <= 18:
                        m = m * 10 + (buf_p[i] - ZERO)
                        scale -= 1
                    seen = True
                    i += 1
            if i < e and (buf_p[i] == LOWER_E or buf_p[i] == UPPER_E):
                i += 1
                eneg = i < e and buf_p[i] == MINUS
                if i < e and (buf_p[i] == MINUS or buf_p[i] == PLUS):
                    i += 1
                x = 0
                seen_e = False
                while i < e and is_digit(buf_p[i]) and x < 10000:
                    x = x * 10 + (buf_p[i] - ZERO)
                    seen_e = True
                    i += 1
                ok = seen_e
                scale += -x if eneg else x
            ok = ok and seen and i == e and digits <= 18 and m < 9007199254740992LL and -22 <= scale <= 22
            if ok:
                v = <double>m * P10[scale] if scale >= 0 else <double>m / P10[-scale]
                out_p[r] = -v if neg else v
            exact_p[r] = ok


# ------------------------------------------------------------------------- double → %.15g

cdef inline TwoProduct two_product(double a, double b) noexcept nogil:
    """(p, err) with p + err = a·b exactly (Dekker's splitting; no fused multiply-add)."""
    cdef TwoProduct t
    cdef double c, ah, al, bh, bl
    t.p = a * b
    c = 134217729.0 * a
    ah = c - (c - a)
    al = a - ah
    c = 134217729.0 * b
    bh = c - (c - b)
    bl = b - bh
    t.err = ((ah * bh - t.p) + ah * bl + al * bh) + al * bl
    return t


def _two_product(double a, double b):
    """:func:`two_product` from Python (for tests): (p, err) with p + err = a·b exactly."""
    cdef TwoProduct t = two_product(a, b)
    return t.p, t.err


def format_g15(const double[::1] x, const uint8_t[::1] nan, uint8_t[::1] out, int64_t[::1] offsets):
    """``%.15g`` of each value, each followed by a newline, into ``out`` (at least 25
    bytes per value), value r at ``offsets[r]``; ``nan`` (bytes) for a non-finite value;
    ``-0`` as ``0``.  Exact (round half to even on the exact binary value, as C's printf)
    for zero and 1e-8 ≤ |x| < 1e15; returns False (and stops) at any other magnitude, and
    for the values within 2 below 1e15 (where log10 rounds to 15, or 15 digits round up to
    1e15): callers leave a margin at both ends."""
    cdef uint8_t digits[15]
    cdef int64_t size = x.shape[0], j = 0, r, i, e, m, k, nd, ee, attempt
    cdef double a, y, f, d
    cdef bint ok, in_range = True
    cdef TwoProduct t
    with nogil:
        for r in range(size):
            offsets[r] = j
            a = x[r]
            if a < 0.0:
                a = -a
            if not isfinite(a) or a == 0.0:
                if a == 0.0:
                    out[j] = ZERO
                    j += 1
                else:
                    for i in range(nan.shape[0]):
                        out[j] = nan[i]
                        j += 1
                out[j] = NL
                j += 1
                continue
            if not (1e-8 <= a < 1e15):
                in_range = False
                break
            e = <int64_t>floor(log10(a))
            m = 0
            ok = False
            for attempt in range(3):  # log10 may be one off near powers of ten
                k = 14 - e
                if k < 0 or k > 22:
                    break
                t = two_product(a, P10[k])
                y = t.p
                if y < 1e14:
                    e -= 1
                    continue
                if y >= 1e15:
                    e += 1
                    continue
                f = floor(y)
                d = (y - f) - 0.5
                m = <int64_t>f
                if d > -t.err or (d == -t.err and m % 2 == 1):
                    m += 1
                if m == 1000000000000000LL:
                    m = 100000000000000LL
                    e += 1
                ok = True
                break
            if not ok:
                in_range = False
                break
            for i in range(14, -1, -1):
                digits[i] = <uint8_t>(ZERO + m % 10)
                m //= 10
            nd = 15
            while nd > 1 and digits[nd - 1] == ZERO:
                nd -= 1
            if x[r] < 0.0:
                out[j] = MINUS
                j += 1
            if -4 <= e < 15:
                if e < 0:
                    out[j] = ZERO
                    out[j + 1] = DOT
                    j += 2
                    for i in range(-e - 1):
                        out[j] = ZERO
                        j += 1
                    for i in range(nd):
                        out[j] = digits[i]
                        j += 1
                else:
                    for i in range(nd if nd > e + 1 else e + 1):
                        if i == e + 1:
                            out[j] = DOT
                            j += 1
                        out[j] = digits[i] if i < nd else ZERO
                        j += 1
            else:
                out[j] = digits[0]
                j += 1
                if nd > 1:
                    out[j] = DOT
                    j += 1
                    for i in range(1, nd):
                        out[j] = digits[i]
                        j += 1
                out[j] = LOWER_E
                out[j + 1] = MINUS if e < 0 else PLUS
                j += 2
                ee = -e if e < 0 else e
                if ee >= 100:
                    out[j] = <uint8_t>(ZERO + ee // 100)
                    j += 1
                out[j] = <uint8_t>(ZERO + (ee // 10) % 10)
                out[j + 1] = <uint8_t>(ZERO + ee % 10)
                j += 2
            out[j] = NL
            j += 1
        if in_range:
            offsets[size] = j
    return bool(in_range)


# ------------------------------------------------------------------------- JSON arrays

cdef inline JsonNumber json_number(const uint8_t* buf, int64_t n, int64_t i) noexcept nogil:
    """End of the JSON number (RFC 8259 grammar) starting at ``i`` and whether it is an
    integer literal; end −1 when there is none."""
    cdef JsonNumber none
    none.end = NOT_FOUND
    none.integer = False
    if i < n and buf[i] == MINUS:
        i += 1
    if i >= n or not is_digit(buf[i]):
        return none
    if buf[i] == ZERO:
        i += 1
    else:
        while i < n and is_digit(buf[i]):
            i += 1
    cdef JsonNumber found
    found.integer = True
    if i < n and buf[i] == DOT:
        found.integer = False
        i += 1
        if i >= n or not is_digit(buf[i]):
            return none
        while i < n and is_digit(buf[i]):
            i += 1
    if i < n and (buf[i] == LOWER_E or buf[i] == UPPER_E):
        found.integer = False
        i += 1
        if i < n and (buf[i] == PLUS or buf[i] == MINUS):
            i += 1
        if i >= n or not is_digit(buf[i]):
            return none
        while i < n and is_digit(buf[i]):
            i += 1
    found.end = i
    return found


cdef inline int64_t skip_ws(const uint8_t* buf, int64_t n, int64_t i) noexcept nogil:
    """The first position from ``i`` that is not JSON white space (``_ws``)."""
    while i < n and (buf[i] == SPACE or buf[i] == NL or buf[i] == CR or buf[i] == TAB):
        i += 1
    return i


cdef NumberRow number_row(const uint8_t* buf, int64_t n, int64_t j, int64_t* tokens, int64_t ntok,
                          uint8_t* is_int, int64_t k) noexcept nogil:
    """Numbers separated by commas from ``j`` up to a closing bracket, their spans into
    ``tokens[k:]`` (``ntok`` rows of (start, end)): (the bracket's position, the next free
    token) or (−1, k)."""
    cdef NumberRow row
    cdef JsonNumber num
    row.full = False
    while True:
        num = json_number(buf, n, j)
        if num.end < 0 or k >= ntok:
            row.close = NOT_FOUND
            row.next_token = k
            row.full = num.end >= 0
            return row
        tokens[2 * k + SPAN_START] = j
        tokens[2 * k + SPAN_END] = num.end
        is_int[k] = num.integer
        k += 1
        j = skip_ws(buf, n, num.end)
        if j < n and buf[j] == COMMA:
            j = skip_ws(buf, n, j + 1)
            continue
        row.next_token = k
        row.close = j if j < n and buf[j] == CLOSE else NOT_FOUND
        return row


cdef NumericArray numeric_array(const uint8_t* buf, int64_t n, int64_t i, int64_t* tokens, int64_t ntok,
                                uint8_t* is_int, int64_t k0) noexcept nogil:
    """The JSON array at ``i`` when it holds only numbers (one level) or only rows of
    numbers of one width (two levels): (end, rows, width, tokens used) with rows 0 for one
    level, end −1 otherwise. Token spans go to ``tokens[k0:]``."""
    cdef NumericArray found
    cdef NumberRow row
    cdef int64_t j = skip_ws(buf, n, i + 1), k = k0
    found.end = NOT_FOUND
    found.rows = 0
    found.width = 0
    found.used = 0
    found.full = False
    if not (j < n and buf[j] == OPEN):  # one level
        row = number_row(buf, n, j, tokens, ntok, is_int, k0)
        found.full = row.full
        if row.close >= 0:
            found.end = row.close + 1
            found.used = row.next_token - k0
        return found
    cdef int64_t rows = 0, width = -1
    while True:
        row = number_row(buf, n, skip_ws(buf, n, j + 1), tokens, ntok, is_int, k)
        if row.close < 0 or (width >= 0 and row.next_token - k != width):
            found.full = row.full
            return found
        width = row.next_token - k
        k = row.next_token
        rows += 1
        j = skip_ws(buf, n, row.close + 1)
        if j < n and buf[j] == COMMA:
            j = skip_ws(buf, n, j + 1)
            if j < n and buf[j] == OPEN:
                continue
            return found
        if j < n and buf[j] == CLOSE:
            found.end = j + 1
            found.rows = rows
            found.width = width
            found.used = k - k0
        return found


def numeric_arrays(const uint8_t[::1] buf, int64_t min_tokens, int64_t[:, ::1] arrays,
                   int64_t[:, ::1] tokens, uint8_t[::1] is_int):
    """The JSON arrays of ``buf`` (outside strings) that hold at least ``min_tokens``
    numbers, one level or rows of one width: ``arrays[a]`` = (start, end, rows (0: one
    level), width, first token, tokens); token spans in ``tokens`` (start, end), with
    ``is_int`` (a bool array) whether each is an integer literal. Returns the number of
    arrays, −1 (``Arrays.TABLES_FULL``) when the tables are too small. Nothing here checks
    the rest of the JSON."""
    cdef int64_t resume = 0
    return _arrays(buf, min_tokens, arrays, tokens, is_int, 0, False, &resume)


def numeric_arrays_from(const uint8_t[::1] buf, int64_t min_tokens, int64_t[:, ::1] arrays,
                        int64_t[:, ::1] tokens, uint8_t[::1] is_int, int64_t start, int64_t[::1] resume):
    """:func:`numeric_arrays` from ``start`` (0, or a position this returned: outside any
    string) with a token table of any size: when an array's numbers do not fit in what is
    left of ``tokens``, stops before it, sets ``resume[0]`` to its position and returns
    −2 − (arrays found), i.e. ``Arrays.TOKENS_FULL`` or less; the caller takes those
    arrays' tokens and calls again from ``resume[0]`` (with a larger table when none was
    found).  Else as :func:`numeric_arrays`, tokens counted from 0 in each call."""
    cdef int64_t pos = start
    cdef int64_t a = _arrays(buf, min_tokens, arrays, tokens, is_int, start, True, &pos)
    resume[0] = pos
    return a


cdef int64_t _arrays(const uint8_t[::1] buf, int64_t min_tokens, int64_t[:, ::1] arrays,
                     int64_t[:, ::1] tokens, uint8_t[::1] is_int, int64_t start, bint stop_when_full,
                     int64_t* resume):
    cdef int64_t n = buf.shape[0], narr = arrays.shape[0], ntok = tokens.shape[0]
    cdef int64_t a = 0, k = 0, i = start
    cdef uint8_t c
    cdef bint in_str = False
    cdef NumericArray found
    cdef const uint8_t* b = &buf[0] if n else NULL
    cdef int64_t* tok = &tokens[0, 0] if ntok else NULL
    cdef uint8_t* ints = &is_int[0] if is_int.shape[0] else NULL
    with nogil:
        while i < n:
            c = b[i]
            if in_str:
                if c == BACKSLASH:
                    i += 2
                    continue
                if c == QUOTE:
                    in_str = False
                i += 1
                continue
            if c == QUOTE:
                in_str = True
                i += 1
                continue
            if c == OPEN:
                found = numeric_array(b, n, i, tok, ntok, ints, k)
                if stop_when_full and found.full:
                    resume[0] = i
                    a = TOKENS_FULL - a
                    break
                if found.end > 0 and found.used >= min_tokens:
                    if a >= narr:
                        a = TABLES_FULL
                        break
                    arrays[a, ARRAY_START] = i
                    arrays[a, ARRAY_END] = found.end
                    arrays[a, ARRAY_ROWS] = found.rows
                    arrays[a, ARRAY_WIDTH] = found.width
                    arrays[a, ARRAY_FIRST] = k
                    arrays[a, ARRAY_USED] = found.used
                    a += 1
                    k += found.used
                    i = found.end
                    continue
            i += 1
    if a >= 0:
        resume[0] = n
    return a


def json_lists(const uint8_t[::1] text, const int64_t[::1] offsets, const int64_t[::1] first,
               const int64_t[::1] count, const int64_t[::1] width, uint8_t[::1] out, int64_t[::1] bounds):
    """Many arrays' values (:func:`format_g15`'s output, array a being values ``first[a]`` …
    ``first[a] + count[a] − 1``) as JSON lists, flat (``width[a]`` 0) or of rows of
    ``width[a]``, one after the other into ``out``; array a at ``bounds[a]`` …
    ``bounds[a + 1]``."""
    cdef int64_t narr = first.shape[0], j = 0, a, w, q, r, i
    with nogil:
        for a in range(narr):
            bounds[a] = j
            out[j] = OPEN
            j += 1
            w = width[a]
            for q in range(count[a]):
                r = first[a] + q
                if w and q % w == 0:
                    if q:
                        out[j] = CLOSE
                        out[j + 1] = COMMA
                        j += 2
                    out[j] = OPEN
                    j += 1
                elif q:
                    out[j] = COMMA
                    j += 1
                for i in range(offsets[r], offsets[r + 1] - 1):
                    out[j] = text[i]
                    j += 1
            if w and count[a]:
                out[j] = CLOSE
                j += 1
            out[j] = CLOSE
            j += 1
        bounds[narr] = j

"""Reference for :mod:`heikkila_cli._textkernels`: the numba kernels of commit 13e4b07 run as
plain Python (the decorator removed; the original algorithm, line for line).

The one change: every byte buffer is read through :func:`_bytes` (a list of Python ints
with numba's ``.size``), so that arithmetic on bytes is integer arithmetic as in numba
(NumPy 2 would keep ``m * 10 + buf[i] - 48`` in uint8 and wrap), and float inputs through
:func:`_floats` (Python floats: the same IEEE doubles).  Slow: for small cases in tests.
"""

from __future__ import annotations

import math

import numpy as np


class _Bytes(list):
    @property
    def size(self):
        return len(self)


def _bytes(buf):
    return buf if isinstance(buf, _Bytes) else _Bytes(np.asarray(buf, dtype=np.uint8).tolist())


def _floats(x):
    return _Bytes(np.asarray(x, dtype=float).tolist())


def scan(buf, delim, nf, ia, ib, rows, fields):
    """Rows (start, end) and fields ia, ib (start, end) of each line of ``buf``; the
    number of rows, or −1 when a row has not ``nf`` fields."""
    buf = _bytes(buf)
    n = 0
    start = 0
    k = 0
    for i in range(buf.size + 1):
        c = buf[i] if i < buf.size else 10
        if c == delim or c == 10:
            if k == ia:
                fields[n, 0], fields[n, 1] = start, i
            if k == ib:
                fields[n, 2], fields[n, 3] = start, i
            k += 1
            start = i + 1
            if c == 10:
                if k != nf:
                    return -1
                rows[n, 1] = i
                n += 1
                if n < rows.shape[0]:
                    rows[n, 0] = i + 1
                k = 0
                if i + 1 >= buf.size:
                    break
    return n

def assemble(buf, rows, fields, fa, offa, fb, offb, out):
    """Each row with its fields a, b (spans ``fields``, a before b) replaced by the texts
    ``fa``/``fb`` (row r at offsets off[r] … off[r + 1] − 1); returns the length used."""
    buf = _bytes(buf)
    fa = _bytes(fa)
    fb = _bytes(fb)
    j = 0
    for r in range(rows.shape[0]):
        for s, e, t, o in ((rows[r, 0], fields[r, 0], fa, offa), (fields[r, 1], fields[r, 2], fb, offb)):
            for i in range(s, e):
                out[j] = buf[i]
                j += 1
            for i in range(o[r], o[r + 1] - 1):
                out[j] = t[i]
                j += 1
        for i in range(fields[r, 3], rows[r, 1]):
            out[j] = buf[i]
            j += 1
        out[j] = 10
        j += 1
    return j


def parse_floats(buf, spans, out, exact):
    """The decimal number in each span → ``out``, when it converts exactly in one step: an
    integer mantissa below 2⁵³ and a power of ten of at most 22, one correctly rounded
    product or quotient (Clinger's fast path).  ``exact[r]`` is False where that
    does not hold (more digits, a larger exponent, or not such a number): the caller
    converts those another way."""
    buf = _bytes(buf)
    p10 = np.empty(23)
    p10[0] = 1.0
    for i in range(1, 23):
        p10[i] = p10[i - 1] * 10.0
    for r in range(spans.shape[0]):
        i, e = spans[r, 0], spans[r, 1]
        neg = i < e and buf[i] == 45
        if i < e and (buf[i] == 45 or buf[i] == 43):
            i += 1
        m = 0
        digits = 0
        scale = 0
        seen = False
        ok = True
        while i < e and 48 <= buf[i] <= 57:
            if m > 0 or buf[i] != 48:
                digits += 1
            m = m * 10 + (buf[i] - 48) if digits <= 18 else m
            scale += 1 if digits > 18 else 0
            seen = True
            i += 1
        if i < e and buf[i] == 46:
            i += 1
            while i < e and 48 <= buf[i] <= 57:
                if m > 0 or buf[i] != 48:
                    digits += 1
                if digits <= 18:
                    m = m * 10 + (buf[i] - 48)
                    scale -= 1
                seen = True
                i += 1
        if i < e and (buf[i] == 101 or buf[i] == 69):
            i += 1
            eneg = i < e and buf[i] == 45
            if i < e and (buf[i] == 45 or buf[i] == 43):
                i += 1
            x = 0
            seen_e = False
            while i < e and 48 <= buf[i] <= 57 and x < 10000:
                x = x * 10 + (buf[i] - 48)
                seen_e = True
                i += 1
            ok = seen_e
            scale += -x if eneg else x
        ok = ok and seen and i == e and digits <= 18 and m < 9007199254740992 and -22 <= scale <= 22
        if ok:
            v = float(m) * p10[scale] if scale >= 0 else float(m) / p10[-scale]
            out[r] = -v if neg else v
        exact[r] = ok


def _two_product(a, b):
    """(p, err) with p + err = a·b exactly (Dekker's splitting; no fused multiply-add)."""
    p = a * b
    c = 134217729.0 * a
    ah = c - (c - a)
    al = a - ah
    c = 134217729.0 * b
    bh = c - (c - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def format_g15(x, nan, out, offsets):
    """``%.15g`` of each value, each followed by a newline, into ``out`` (at least 25
    bytes per value), value r at ``offsets[r]``; ``nan`` (bytes) for a non-finite value;
    ``-0`` as ``0``.  Exact (round half to even on the exact binary value, as C's printf)
    for zero and 1e-8 ≤ |x| < 1e15; returns False (and stops) at any other magnitude."""
    nan = _bytes(nan)
    x = _floats(x)
    p10 = np.empty(23)
    p10[0] = 1.0
    for i in range(1, 23):
        p10[i] = p10[i - 1] * 10.0
    digits = np.empty(15, dtype=np.uint8)
    j = 0
    for r in range(x.size):
        offsets[r] = j
        a = abs(x[r])
        if not math.isfinite(a) or a == 0.0:
            if a == 0.0:
                out[j] = 48
                j += 1
            else:
                for c in nan:
                    out[j] = c
                    j += 1
            out[j] = 10
            j += 1
            continue
        if not (1e-8 <= a < 1e15):
            return False
        e = int(math.floor(math.log10(a)))
        m = 0
        ok = False
        for _ in range(3):  # log10 may be one off near powers of ten
            k = 14 - e
            if k < 0 or k > 22:
                break
            y, err = _two_product(a, p10[k])
            if y < 1e14:
                e -= 1
                continue
            if y >= 1e15:
                e += 1
                continue
            f = math.floor(y)
            d = (y - f) - 0.5
            m = int(f)
            if d > -err or (d == -err and m % 2 == 1):
                m += 1
            if m == 1000000000000000:
                m = 100000000000000
                e += 1
            ok = True
            break
        if not ok:
            return False
        for i in range(14, -1, -1):
            digits[i] = 48 + m % 10
            m //= 10
        nd = 15
        while nd > 1 and digits[nd - 1] == 48:
            nd -= 1
        if x[r] < 0.0:
            out[j] = 45
            j += 1
        if -4 <= e < 15:
            if e < 0:
                out[j] = 48
                out[j + 1] = 46
                j += 2
                for _ in range(-e - 1):
                    out[j] = 48
                    j += 1
                for i in range(nd):
                    out[j] = digits[i]
                    j += 1
            else:
                for i in range(max(nd, e + 1)):
                    if i == e + 1:
                        out[j] = 46
                        j += 1
                    out[j] = digits[i] if i < nd else 48
                    j += 1
        else:
            out[j] = digits[0]
            j += 1
            if nd > 1:
                out[j] = 46
                j += 1
                for i in range(1, nd):
                    out[j] = digits[i]
                    j += 1
            out[j] = 101
            out[j + 1] = 45 if e < 0 else 43
            j += 2
            ee = -e if e < 0 else e
            if ee >= 100:
                out[j] = 48 + ee // 100
                j += 1
            out[j] = 48 + (ee // 10) % 10
            out[j + 1] = 48 + ee % 10
            j += 2
        out[j] = 10
        j += 1
    offsets[x.size] = j
    return True


def _json_number(buf, i):
    """End of the JSON number (RFC 8259 grammar) starting at ``i`` and whether it is an
    integer literal; end −1 when there is none."""
    n = buf.size
    if i < n and buf[i] == 45:
        i += 1
    if i >= n or not 48 <= buf[i] <= 57:
        return -1, False
    if buf[i] == 48:
        i += 1
    else:
        while i < n and 48 <= buf[i] <= 57:
            i += 1
    integer = True
    if i < n and buf[i] == 46:
        integer = False
        i += 1
        if i >= n or not 48 <= buf[i] <= 57:
            return -1, False
        while i < n and 48 <= buf[i] <= 57:
            i += 1
    if i < n and (buf[i] == 101 or buf[i] == 69):
        integer = False
        i += 1
        if i < n and (buf[i] == 43 or buf[i] == 45):
            i += 1
        if i >= n or not 48 <= buf[i] <= 57:
            return -1, False
        while i < n and 48 <= buf[i] <= 57:
            i += 1
    return i, integer


def _ws(buf, i):
    while i < buf.size and (buf[i] == 32 or buf[i] == 10 or buf[i] == 13 or buf[i] == 9):
        i += 1
    return i


def _numeric_array(buf, i, tokens, is_int, k0):
    """The JSON array at ``i`` when it holds only numbers (one level) or only rows of
    numbers of one width (two levels): (end, rows, width, tokens used) with rows 0 for one
    level, end −1 otherwise. Token spans go to ``tokens[k0:]``."""
    n = buf.size
    j = _ws(buf, i + 1)
    if not (j < n and buf[j] == 91):  # one level
        j, k = _number_row(buf, j, tokens, is_int, k0)
        return (j + 1, 0, 0, k - k0) if j >= 0 else (-1, 0, 0, 0)
    rows, width, k = 0, -1, k0
    while True:
        j, k_end = _number_row(buf, _ws(buf, j + 1), tokens, is_int, k)
        if j < 0 or (width >= 0 and k_end - k != width):
            return -1, 0, 0, 0
        width, k = k_end - k, k_end
        rows += 1
        j = _ws(buf, j + 1)
        if j < n and buf[j] == 44:
            j = _ws(buf, j + 1)
            if j < n and buf[j] == 91:
                continue
            return -1, 0, 0, 0
        if j < n and buf[j] == 93:
            return j + 1, rows, width, k - k0
        return -1, 0, 0, 0


def _number_row(buf, j, tokens, is_int, k):
    """Numbers separated by commas from ``j`` up to a closing bracket, their spans into
    ``tokens[k:]``: (the bracket's position, the next free token) or (−1, k)."""
    n = buf.size
    while True:
        e, integer = _json_number(buf, j)
        if e < 0 or k >= tokens.shape[0]:
            return -1, k
        tokens[k, 0], tokens[k, 1], is_int[k] = j, e, integer
        k += 1
        j = _ws(buf, e)
        if j < n and buf[j] == 44:
            j = _ws(buf, j + 1)
            continue
        if j < n and buf[j] == 93:
            return j, k
        return -1, k


def numeric_arrays(buf, min_tokens, arrays, tokens, is_int):
    """The JSON arrays of ``buf`` (outside strings) that hold at least ``min_tokens``
    numbers, one level or rows of one width: ``arrays[a]`` = (start, end, rows (0: one
    level), width, first token, tokens); token spans in ``tokens`` (start, end), with
    ``is_int`` whether each is an integer literal. Returns the number of arrays, −1 when
    the tables are too small. Nothing here checks the rest of the JSON."""
    buf = _bytes(buf)
    n = buf.size
    a = 0
    k = 0
    i = 0
    in_str = False
    while i < n:
        c = buf[i]
        if in_str:
            if c == 92:
                i += 2
                continue
            if c == 34:
                in_str = False
            i += 1
            continue
        if c == 34:
            in_str = True
            i += 1
            continue
        if c == 91:
            end, rows, width, used = _numeric_array(buf, i, tokens, is_int, k)
            if end > 0 and used >= min_tokens:
                if a >= arrays.shape[0]:
                    return -1
                arrays[a, 0], arrays[a, 1], arrays[a, 2], arrays[a, 3] = i, end, rows, width
                arrays[a, 4], arrays[a, 5] = k, used
                a += 1
                k += used
                i = end
                continue
        i += 1
    return a


def json_lists(text, offsets, first, count, width, out, bounds):
    """Many arrays' values (:func:`format_g15`'s output, array a being values ``first[a]`` …
    ``first[a] + count[a] − 1``) as JSON lists, flat (``width[a]`` 0) or of rows of
    ``width[a]``, one after the other into ``out``; array a at ``bounds[a]`` …
    ``bounds[a + 1]``."""
    text = _bytes(text)
    j = 0
    for a in range(first.size):
        bounds[a] = j
        out[j] = 91
        j += 1
        w = width[a]
        for q in range(count[a]):
            r = first[a] + q
            if w and q % w == 0:
                if q:
                    out[j] = 93
                    out[j + 1] = 44
                    j += 2
                out[j] = 91
                j += 1
            elif q:
                out[j] = 44
                j += 1
            for i in range(offsets[r], offsets[r + 1] - 1):
                out[j] = text[i]
                j += 1
        if w and count[a]:
            out[j] = 93
            j += 1
        out[j] = 93
        j += 1
    bounds[first.size] = j

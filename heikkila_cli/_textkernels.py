"""Compiled byte scans for :mod:`heikkila_cli.numtext` (delimited tables at C speed)."""

from __future__ import annotations

import numpy as np

from heikkila_cli.model.kernels import _kernel


@_kernel
def scan(buf, delim, nf, ia, ib, rows, fields):
    """Rows (start, end) and fields ia, ib (start, end) of each line of ``buf``; the
    number of rows, or −1 when a row has not ``nf`` fields."""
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

@_kernel
def assemble(buf, rows, fields, fa, offa, fb, offb, out):
    """Each row with its fields a, b (spans ``fields``, a before b) replaced by the texts
    ``fa``/``fb`` (row r at offsets off[r] … off[r + 1] − 1); returns the length used."""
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


@_kernel
def parse_floats(buf, spans, out, exact):
    """The decimal number in each span → ``out``, when it converts exactly in one step: an
    integer mantissa below 2⁵³ and a power of ten of at most 22, one correctly rounded
    product or quotient (Clinger's fast path).  ``exact[r]`` is False where that
    does not hold (more digits, a larger exponent, or not such a number): the caller
    converts those another way."""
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

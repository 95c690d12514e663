"""Numbers ↔ text for big arrays: one C-level formatting or parsing call per array
instead of a Python call per number.

``format_g15`` writes each float with 15 significant digits (``%.15g``), ``-0`` as ``0``
and a non-finite value as ``nan`` (or the ``nan`` text given, e.g. JSON's ``null``).
"""

from __future__ import annotations

import gc
import math
from contextlib import contextmanager

import numpy as np


@contextmanager
def no_gc():
    """Pause the cyclic garbage collector while millions of small objects (row lists,
    strings) are made: they hold no cycles, and its passes would cost more than the work."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def format_g15(values, nan: str = "nan") -> list[str]:
    """Each value of ``values`` as ``%.15g`` text, in order."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size < 64:  # small: the array machinery would cost more than it saves
        return [("%.15g" % (v + 0.0)) if math.isfinite(v) else nan for v in x.tolist()]
    found = _format_compiled(x, nan)
    if found is not None:
        return found[0].tobytes().decode("ascii")[:-1].split("\n")
    finite = np.isfinite(x)
    x = x + 0.0  # -0.0 → 0.0
    with no_gc():
        out = (("%.15g\n" * x.size) % tuple(np.where(finite, x, 0.0).tolist()))[:-1].split("\n")
        if not finite.all():
            for i in np.flatnonzero(~finite).tolist():
                out[i] = nan
    return out


JSON_GROUP_VALUES = 1 << 20  # values formatted in one compiled pass (about 80 MB of scratch)


def json_lists(arrays: list[np.ndarray]) -> list[str]:
    """Numeric arrays (N,) or (N, k ≥ 1) as compact JSON lists: integers as they are, floats
    ``%.15g`` with ``-0`` as ``0``, non-finite values as null (``str`` of each integer).

    Formatted by :func:`_json_lists_pass`, JSON_GROUP_VALUES values at a time: arrays are
    grouped, a longer one cut into pieces of whole rows whose lists are joined (every value's
    text is its own, so the pieces give the bytes of one pass, in memory bounded by a group)."""
    out: list[str | list[str]] = []
    group: list[tuple[int, np.ndarray]] = []  # (index in out, array or piece)
    size = 0

    def flush():
        nonlocal size
        for (k, _), text in zip(group, _json_lists_pass([x for _, x in group])):
            if isinstance(out[k], list):
                out[k].append(text)
            else:
                out[k] = text
        group.clear()
        size = 0

    for a in arrays:
        a = np.asarray(a)
        out.append("")
        per_row = max(a.size // max(len(a), 1), 1) if a.ndim == 2 else 1
        step = max(JSON_GROUP_VALUES // per_row, 1)
        if a.size > JSON_GROUP_VALUES:
            out[-1] = []
        for s in range(0, max(len(a), 1), step) if a.size > JSON_GROUP_VALUES else [None]:
            piece = a if s is None else a[s:s + step]
            if size and size + piece.size > JSON_GROUP_VALUES:
                flush()
            group.append((len(out) - 1, piece))
            size += piece.size
    if group:
        flush()
    return [x if isinstance(x, str) else "[" + ",".join(t[1:-1] for t in x) + "]" for x in out]


def _json_lists_pass(arrays: list[np.ndarray]) -> list[str]:
    """:func:`json_lists` of the arrays in one compiled pass."""
    from heikkila_cli._textkernels import format_g15 as fmt
    from heikkila_cli._textkernels import json_lists as kernel

    if not arrays:
        return []
    flat = [np.asarray(a).ravel() for a in arrays]
    count = np.array([f.size for f in flat], dtype=np.int64)
    first = np.zeros(len(flat), dtype=np.int64)
    np.cumsum(count[:-1], out=first[1:])
    width = np.array([a.shape[1] if a.ndim == 2 else 0 for a in arrays], dtype=np.int64)
    x = np.concatenate(flat).astype(float) if count.sum() else np.zeros(0)
    integer = np.repeat(np.array([f.dtype.kind in "iu" for f in flat]), count)
    a = np.abs(x)
    # left to Python: magnitudes outside the compiled formatting's [1e-8, 1e15), with a
    # margin at the ends (where log10 rounds across the power of ten), and so integers it
    # would have to round
    other = np.isfinite(x) & (x != 0) & ((a < 1.000001e-8) | (a >= 9.99999e14))
    del a
    other_idx = np.flatnonzero(other)
    xs = np.where(other, 0.0, x)
    del x, other
    text = np.empty(xs.size * 25 + 30, dtype=np.uint8)
    offsets = np.empty(xs.size + 1, dtype=np.int64)
    if not fmt(xs, np.frombuffer(b"null", dtype=np.uint8), text, offsets):
        raise AssertionError("format_g15 refused a value in its range")
    if other_idx.size:  # splice in Python's text for those values
        pieces, prev = [], 0
        lengths = np.diff(offsets)
        for i in other_idx.tolist():
            pieces.append(text[offsets[prev]:offsets[i]].tobytes())
            v = flat_value(flat, first, i)
            pieces.append((str(int(v)) if integer[i] else "%.15g" % (float(v) + 0.0)).encode("ascii") + b"\n")
            prev = i + 1
        pieces.append(text[offsets[prev]:offsets[-1]].tobytes())
        text = np.frombuffer(b"".join(pieces), dtype=np.uint8)
        lengths[other_idx] = [len(p) for p in pieces[1::2]]
        offsets = np.zeros(xs.size + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
    out = np.empty(int(offsets[-1]) + 2 * xs.size + 4 * len(flat) + 2, dtype=np.uint8)
    bounds = np.empty(len(flat) + 1, dtype=np.int64)
    kernel(text, offsets, first, count, width, out, bounds)
    joined = out[:bounds[-1]].tobytes().decode("ascii")
    b = bounds.tolist()
    return [joined[b[k]:b[k + 1]] for k in range(len(flat))]


def flat_value(flat: list[np.ndarray], first: np.ndarray, i: int):
    """Value i of the arrays ``flat`` laid end to end (``first``: where each starts)."""
    k = int(np.searchsorted(first, i, side="right")) - 1
    return flat[k][i - int(first[k])].item()


def _format_compiled(x: np.ndarray, nan: str):
    """(bytes, offsets) of :func:`heikkila_cli._textkernels.format_g15`, or None."""
    from heikkila_cli._textkernels import format_g15 as kernel

    out = np.empty(x.size * (25 + len(nan)), dtype=np.uint8)
    offsets = np.empty(x.size + 1, dtype=np.int64)
    if not kernel(np.ascontiguousarray(x), np.frombuffer(nan.encode("ascii"), dtype=np.uint8), out, offsets):
        return None
    return out[:offsets[-1]], offsets


def parse_floats(strings) -> np.ndarray:
    """Strings → float array (raises ValueError naming nothing; the caller finds the row)."""
    return np.array(strings, dtype=float) if len(strings) else np.zeros(0)


# ---------------------------------------------------------------------------- delimited tables
#
# The fast path of a CSV/TSV table with one header line, a one-byte delimiter and nothing
# else (no comments, blank lines, carriage returns or spaces): the field boundaries are
# found by a compiled scan of the bytes, two columns are parsed by numpy in one call each,
# and the table is written back with those two columns replaced, bytes copied as they were.
# Anything else returns None, and the caller takes its general (line by line) path.

def fast_columns(body: bytes, delim: str, nf: int, ia: int, ib: int):
    """``body``: the table's bytes after its header line.  Returns (rows, fields, a, b) —
    row and field spans and the float columns ``ia`` < ``ib`` — or None (use the general
    path)."""
    if len(delim) != 1 or not body or any(x in body for x in (b"#", b"\r", b"\n\n", b" ")) or body[:1] == b"\n":
        return None
    from heikkila_cli._textkernels import parse_floats, scan

    buf = np.frombuffer(body, dtype=np.uint8)
    n = body.count(b"\n") + (not body.endswith(b"\n"))
    rows, fields = np.zeros((n, 2), dtype=np.int64), np.zeros((n, 4), dtype=np.int64)
    if scan(buf, ord(delim), nf, ia, ib, rows, fields) != n:
        return None
    cols = []
    for spans in (np.ascontiguousarray(fields[:, 0:2]), np.ascontiguousarray(fields[:, 2:4])):
        col, exact = np.empty(n), np.empty(n, dtype=bool)
        parse_floats(buf, spans, col, exact)
        for r in np.flatnonzero(~exact).tolist():  # more digits, or not a plain number
            try:
                col[r] = float(body[spans[r, 0]:spans[r, 1]])
            except ValueError:
                return None
        cols.append(col)
    return rows, fields, cols[0], cols[1]


def fast_write(body: bytes, rows, fields, a, b) -> bytes:
    """The table's rows again with the columns found by :func:`fast_columns` replaced by
    ``a`` and ``b`` (``%.15g``, ``nan`` where not finite)."""
    from heikkila_cli._textkernels import assemble

    buf = np.frombuffer(body, dtype=np.uint8)
    texts = []
    for x in (a, b):
        x = np.asarray(x, dtype=float)
        found = _format_compiled(x, "nan")
        if found is None:
            items = format_g15(x)
            offsets = np.zeros(len(items) + 1, dtype=np.int64)
            np.cumsum(np.fromiter(map(len, items), dtype=np.int64, count=len(items)) + 1, out=offsets[1:])
            found = (np.frombuffer(("\n".join(items) + "\n").encode("ascii"), dtype=np.uint8), offsets)
        texts.append(found)
    size = len(body) + 1 + sum(int(t.size) for t, _ in texts)
    out = np.empty(size, dtype=np.uint8)
    used = assemble(buf, rows, fields, texts[0][0], texts[0][1], texts[1][0], texts[1][1], out)
    return out[:used].tobytes()

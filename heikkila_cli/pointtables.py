"""Point tables: the text tables the tool reads and writes.

* Control-point tables (``import-points``, :func:`parse_point_table`): one file per view,
  one row per control point, ``X Y Z u v`` or ``X Y Z u v nx ny nz`` (mm, mm, mm, px, px,
  unit normal), separated by white space or commas. ``#`` starts a comment; blank lines are
  ignored; one header line of column names is allowed before the first row. This is the
  data format of the authors' Matlab toolbox.
* Image-point tables (``undistort --points``, :func:`read_uv_table`,
  :func:`format_uv_table`): CSV/TSV/white space with a header naming ``u`` and ``v``
  columns among any others, written back with u and v replaced.
"""

from __future__ import annotations

import io
import math
import re

import numpy as np

from heikkila_cli.errors import InputError

_SPLIT = re.compile(r"[,\s;]+")


def parse_point_table(text: str, path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Parse a point table. Returns object (N, 3), image (N, 2), normals (N, 3) or None.

    Raises InputError naming the file and line for malformed rows, NaN/inf, a varying
    number of columns, a zero normal or an empty table.
    """
    data = _parse_plain(text)
    if data is not None:  # the common case at numpy's C speed; anything else line by line
        normals = None if data.shape[1] == 5 else data[:, 5:8] / np.linalg.norm(data[:, 5:8], axis=1)[:, None]
        return data[:, 0:3], data[:, 3:5], normals
    rows: list[list[float]] = []
    ncols = None
    header_allowed = True
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f for f in _SPLIT.split(line) if f]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if header_allowed and not any(_is_number(f) for f in fields):
                header_allowed = False
                continue
            bad = next(f for f in fields if not _is_number(f))
            raise InputError(f"line {lineno}: not a number: {bad!r}", path) from None
        header_allowed = False
        if len(values) not in (5, 8):
            raise InputError(
                f"line {lineno}: expected 5 columns (X Y Z u v) or 8 (X Y Z u v nx ny nz), got {len(values)}",
                path,
            )
        if ncols is None:
            ncols = len(values)
        elif len(values) != ncols:
            raise InputError(f"line {lineno}: {len(values)} columns, earlier rows have {ncols}", path)
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"line {lineno}: NaN or infinite value", path)
        if any(abs(v) > 1e9 for v in values):
            raise InputError(f"line {lineno}: value out of range", path)
        rows.append(values)
    if not rows:
        raise InputError("no data rows", path)
    data = np.array(rows)
    normals = None
    if ncols == 8:
        normals = data[:, 5:8]
        norms = np.linalg.norm(normals, axis=1)
        if np.any(norms < 1e-9):
            bad = int(np.argmax(norms < 1e-9))
            raise InputError(f"data row {bad + 1}: zero normal vector", path)
        normals = normals / norms[:, None]
    return data[:, 0:3], data[:, 3:5], normals


def _parse_plain(text: str) -> np.ndarray | None:
    """The table as an (N, 5 or 8) array when it is plain numbers (no comments, no header)
    that pass every check of :func:`parse_point_table`; None otherwise."""
    if "#" in text or not text.strip():
        return None
    try:
        data = np.loadtxt(io.StringIO(text.replace(",", " ").replace(";", " ")), ndmin=2)
    except ValueError:
        return None
    if data.shape[1] not in (5, 8) or not np.isfinite(data).all() or (np.abs(data) > 1e9).any():
        return None
    if data.shape[1] == 8 and (np.linalg.norm(data[:, 5:8], axis=1) < 1e-9).any():
        return None
    return data


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def read_uv_table(path: str, text: str | None = None):
    """A CSV/TSV/whitespace table with a header naming ``u`` and ``v`` columns.

    Returns (delimiter, header fields, columns: each column's fields as written, u index,
    v index, u, v).  Lines are split and numbers parsed a column at a time (C speed).
    """
    from heikkila_cli.artefacts import read_text
    from heikkila_cli.numtext import no_gc, parse_floats

    if text is None:
        text = read_text(path)
    fast = _read_fast(text)
    if fast is not None:
        return fast
    with no_gc():
        lines = text.splitlines()
        if "#" in text:
            lines = [ln for ln in lines if not ln.lstrip().startswith("#")]
        lines = [ln for ln in lines if ln and not ln.isspace()]
        if not lines:
            raise InputError("no header line (expected columns named u and v)", path)
        head = lines[0]
        delim = "\t" if "\t" in head else ("," if "," in head else None)
        strip = delim is not None and any(c in text for c in " \t\r\f\v" if c != delim)
        fields = [x.strip() for x in head.split(delim)] if delim else head.split()
        names = [f.lower() for f in fields]
        if "u" not in names or "v" not in names:
            raise InputError(f"header must name columns 'u' and 'v' (got {', '.join(fields)})", path)
        twice = next((c for c in ("u", "v") if names.count(c) > 1), None)
        if twice is not None:
            raise InputError(f"header names column {twice!r} {names.count(twice)} times (got {', '.join(fields)})", path)
        iu, iv = names.index("u"), names.index("v")
        rows = [ln.split(delim) for ln in lines[1:]]
        lens = list(map(len, rows))
        if rows and (min(lens) != len(fields) or max(lens) != len(fields)):
            k = next(k for k, m in enumerate(lens) if m != len(fields))
            raise InputError(f"line {k + 2}: {lens[k]} fields, header has {len(fields)}", path)
        columns = [list(c) for c in zip(*rows)] if rows else [[] for _ in fields]
        del rows
        if strip:
            columns = [[x.strip() for x in c] for c in columns]
    try:
        u, v = parse_floats(columns[iu]), parse_floats(columns[iv])
    except ValueError:  # name the first row that Python cannot read either
        for k, (x, y) in enumerate(zip(columns[iu], columns[iv])):
            try:
                float(x), float(y)
            except ValueError:
                raise InputError(f"line {k + 2}: u, v are not numbers ({x!r}, {y!r})", path) from None
        u, v = (np.array([float(x) for x in columns[i]]) for i in (iu, iv))
    bad = np.flatnonzero(~(np.isfinite(u) & np.isfinite(v)))
    if bad.size:
        raise InputError(f"line {bad[0] + 2}: u, v must be finite", path)
    return delim, fields, columns, iu, iv, u, v


def _read_fast(text: str):
    """:func:`read_uv_table` for a plain CSV/TSV (one header line, then rows and nothing
    else), at C speed; None for anything else."""
    from heikkila_cli.numtext import fast_columns

    head, nl, rest = text.partition("\n")
    delim = "\t" if "\t" in head else ("," if "," in head else None)
    if delim is None or not nl or head != head.strip() or " " in head:
        return None
    fields = head.split(delim)
    names = [f.lower() for f in fields]
    if "u" not in names or "v" not in names or names.count("u") > 1 or names.count("v") > 1:
        return None
    iu, iv = names.index("u"), names.index("v")
    body = rest.encode("utf-8")
    found = fast_columns(body, delim, len(fields), min(iu, iv), max(iu, iv))
    if found is None:
        return None
    rows, spans, a, b = found
    u, v = (a, b) if iu < iv else (b, a)
    if not (np.isfinite(u).all() and np.isfinite(v).all()):
        return None  # the general path names the row
    return delim, fields, _FastRows(body, rows, spans), iu, iv, u, v


class _FastRows:
    """A plain table's bytes and the spans of its rows and of its u and v fields."""

    def __init__(self, body, rows, spans):
        self.body, self.rows, self.spans = body, rows, spans


def format_uv_table(delim, fields, columns, iu, iv, u, v) -> str:
    """The table again, with the u and v columns replaced (``%.15g``, nan where not converged)."""
    from heikkila_cli.numtext import fast_write, format_g15, no_gc

    sep = delim if delim else " "
    if isinstance(columns, _FastRows):
        a, b = (u, v) if iu < iv else (v, u)
        return sep.join(fields) + "\n" + fast_write(columns.body, columns.rows, columns.spans, a, b).decode("utf-8")
    cols = list(columns)
    cols[iu], cols[iv] = format_g15(u), format_g15(v)
    with no_gc():
        body = "\n".join(map(sep.join, zip(*cols)))
    return sep.join(fields) + "\n" + (body + "\n" if body else "")

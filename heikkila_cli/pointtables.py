"""Point tables: one text file per view, one row per control point.

Rows are ``X Y Z u v`` or ``X Y Z u v nx ny nz`` (mm, mm, mm, px, px, unit normal),
separated by white space or commas. ``#`` starts a comment; blank lines are ignored; one
header line of column names is allowed before the first row. This is the data format of
the authors' Matlab toolbox.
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

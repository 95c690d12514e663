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
    finite = np.isfinite(x)
    x = x + 0.0  # -0.0 → 0.0
    with no_gc():
        out = (("%.15g\n" * x.size) % tuple(np.where(finite, x, 0.0).tolist()))[:-1].split("\n")
        if not finite.all():
            for i in np.flatnonzero(~finite).tolist():
                out[i] = nan
    return out


def parse_floats(strings) -> np.ndarray:
    """Strings → float array (raises ValueError naming nothing; the caller finds the row)."""
    return np.array(strings, dtype=float) if len(strings) else np.zeros(0)

"""Transitional: numba's decorator for the kernels not yet compiled ahead of time (issue 24
moves each module's kernels to Cython; this module goes when the last one has moved)."""

from __future__ import annotations

import os
import tempfile

import numba


def _kernel(fn):
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # numba found no writable cache location
        uid = os.getuid() if hasattr(os, "getuid") else 0
        numba.config.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"heikkila-numba-{uid}")
        try:
            return numba.njit(cache=True, nogil=True)(fn)
        except RuntimeError:
            return numba.njit(nogil=True)(fn)

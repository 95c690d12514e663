"""The camera model's compiled loops: the inverse model (eqs 21–22), exact undistortion
(Newton on eqs 4–5, certified), the image-correction tables, and the projection of eqs 1–6
with its Jacobian, normal-equation blocks and Schur-complement step for Levenberg–Marquardt.

They are Cython code in :mod:`heikkila_cli.model._kernels`, compiled ahead of time by
``setup.py`` (``pip install .``), not on first use; this module re-exports them with the
Python-side helpers (:func:`bound_coeffs`) and constants (``CHORD_RATE``, ``METHOD``: the
codes of :func:`undistort`'s ``method``).  Plain sequential loops, one point at a time:
every result is the same in every run, whatever the number of threads calling them (each
releases the GIL).
"""

from __future__ import annotations

import numpy as np

from heikkila_cli.model._kernels import (  # noqa: F401 - re-exported
    CHORD_RATE,
    METHOD,
    inverse_model,
    lm_blocks,
    normal_blocks,
    projection,
    remap_table,
    schur_back,
    schur_step,
    undistort,
    view_sums,
)


def bound_coeffs(k1, k2, k3, p1, p2):
    """(b0, b1, b2, b3) with M(r) = r·(b0 + r²·(b1 + r²·b2)) + b3, the bound of
    :func:`heikkila_cli.model.inverse.second_derivative_bound`: 6|h'|·r + 4|h''|·r³ + 8(|p1| +
    |p2|) with |h'| ≤ |k1| + 2|k2|r² + 3|k3|r⁴ and |h''| ≤ 2|k2| + 6|k3|r²."""
    return np.array([6.0 * abs(k1), 20.0 * abs(k2), 42.0 * abs(k3), 8.0 * (abs(p1) + abs(p2))])

"""Lattice growth (detect.grid._grow) on lattices wider than the compiled loop's first
occupancy block (keys beyond ±32 from the seed), grown from either end."""

from __future__ import annotations

import numpy as np
import pytest

from heikkila_cli.detect.grid import _grow

COLS, ROWS = 75, 4


def _lattice():
    j, i = np.meshgrid(np.arange(COLS), np.arange(ROWS))
    j, i = j.ravel(), i.ravel()
    wobble = 0.2 * np.sin(np.arange(len(j)) * 1.7)  # not a perfect lattice: no ties
    centre = np.column_stack([10.0 + 7.0 * j + 0.4 * i + wobble, 12.0 + 6.5 * i - 0.1 * j + wobble])
    return centre, np.full(len(j), 2.0), np.zeros(len(j), bool)


@pytest.mark.parametrize("seed, sign", [(0, 1), (COLS * ROWS - 1, -1)])
def test_grow_takes_a_long_lattice_from_either_end(seed, sign):
    centre, radius, cut = _lattice()
    v1 = centre[seed + sign] - centre[seed]  # along a row
    v2 = centre[seed + sign * COLS] - centre[seed]  # along a column
    lat = _grow(seed, v1, v2, centre, radius, cut)
    assert len(lat) == COLS * ROWS
    assert next(iter(lat.items())) == ((0, 0), seed)
    for (a, b), c in lat.items():
        assert c == seed + sign * (a + COLS * b)

"""Placing a grown lattice as a part of the grid (detect.grid._place_partial) against the
truth it was made from, and against a brute-force enumeration with sets: every unimodular
matrix and every shift that puts the lattice's first key on a target point, the lattice
kept where all its keys land on target points."""

from __future__ import annotations

import numpy as np
import pytest

from heikkila_cli.detect import grid as G
from heikkila_cli.targets import CircleGrid


def _target(kind, rows, cols, markers=()):
    return CircleGrid(kind, rows, cols, 10.0, 2.5, markers=markers)


def _lattice(target, ids, A, shift, rng):
    """A lattice of keys A·t + shift for the target ids ``ids``, candidates in random order,
    image centres 12 px per lattice unit (with a small rotation)."""
    t, _ = G.target_lattice(target)
    keys = t[ids] @ A.T + shift
    cand = rng.permutation(len(ids))
    order = np.argsort(cand)
    th = 0.1
    E = 12.0 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    centre = np.zeros((len(ids), 2))
    centre[cand] = keys @ E.T + 300.0
    lat = {tuple(int(v) for v in keys[j]): int(cand[j]) for j in order}
    return lat, centre, cand


def _brute_force(lat, centre, target, classes, max_anisotropy=G.MAX_ANISOTROPY):
    """Every placement (candidate index per id) by sets, before the symmetry and tie rules,
    that puts each key of a size class on an id of that radius."""
    t, basis = G.target_lattice(target)
    keys = list(lat)
    _, _, _, _, E = G._occupancy(lat, centre)
    out = []
    for A in G._MATS:
        if np.sign(np.linalg.det(E)) * np.sign(np.linalg.det(A)) * np.sign(np.linalg.det(basis)) <= 0:
            continue
        sv = np.linalg.svd(E @ A @ np.linalg.inv(basis.astype(float)), compute_uv=False)
        if sv[0] / sv[1] > max_anisotropy:
            continue
        pos = {tuple(int(v) for v in p): i for i, p in enumerate(t @ A.T)}
        for p in pos:
            d = (p[0] - keys[0][0], p[1] - keys[0][1])
            ids = [pos.get((k[0] + d[0], k[1] + d[1])) for k in keys]
            if None in ids or any(classes[k] != target.radii()[i] for k, i in zip(keys, ids)):
                continue
            index = -np.ones(target.n_points, dtype=int)
            index[ids] = [lat[k] for k in keys]
            out.append(index)
    return out


@pytest.mark.parametrize("kind, rows, cols", [("asymmetric-circle-grid", 12, 28), ("symmetric-circle-grid", 9, 13)])
def test_a_nearly_whole_grid_is_placed_where_it_was_cut_from(kind, rows, cols):
    """The whole grid but a few dots (as a real view of a big target has it): one placement,
    the true one."""
    rng = np.random.default_rng(3)
    target = _target(kind, rows, cols)
    n = target.n_points
    missing = {0, cols - 1, n - 1, n // 2}
    ids = np.array([i for i in range(n) if i not in missing])
    basis = G.target_lattice(target)[1]
    A = next(A for A in G._MATS[4:] if np.linalg.det(A) * np.linalg.det(basis) > 0)  # not mirrored
    lat, centre, cand = _lattice(target, ids, A, np.array([4, -7]), rng)
    t, basis = G.target_lattice(target)
    index = G._place_partial(lat, centre, t, basis, target, {}, len(ids))
    assert not isinstance(index, str), index
    truth = -np.ones(n, dtype=int)
    truth[ids] = cand
    sym = G.target_symmetries(target)
    assert any(np.array_equal(index[p], truth) or np.array_equal(index, truth[p]) for p in sym)
    assert np.array_equal(index, truth) or len(sym) > 1


@pytest.mark.parametrize("seed", range(12))
def test_placements_are_those_a_brute_force_finds(seed):
    """Random blocks of a grid with one marker dot in them: the placement (or the reason there
    is none) is the one the brute-force placements imply."""
    rng = np.random.default_rng(seed)
    kind = ("asymmetric-circle-grid", "symmetric-circle-grid")[seed % 2]
    rows, cols = 7 + seed % 3, 9 + seed % 4
    r0, c0 = rng.integers(0, 3), rng.integers(0, 4)
    r1, c1 = rng.integers(r0 + 3, rows + 1), rng.integers(c0 + 3, cols + 1)
    ids = np.array([r * cols + c for r in range(r0, r1) for c in range(c0, c1)])
    marker = int(ids[rng.integers(len(ids))]) if seed % 3 else None  # a third without: ambiguous
    target = _target(kind, rows, cols, () if marker is None else ((marker, 4.0),))
    basis = G.target_lattice(target)[1]
    # mostly seen as it is, one in four mirrored (then only placements of its mirror image)
    mirrored = seed % 4 == 3
    mats = [A for A in G._MATS if abs(A).max() <= 1 and (np.linalg.det(A) * np.linalg.det(basis) < 0) == mirrored]
    A = mats[rng.integers(len(mats))]
    lat, centre, cand = _lattice(target, ids, A, rng.integers(-5, 5, 2), rng)
    t, basis = G.target_lattice(target)
    radii = target.radii()
    classes = {k: radii[ids[np.flatnonzero(cand == c)[0]]] for k, c in lat.items()}  # each dot's size
    got = G._place_partial(lat, centre, t, basis, target, classes, min(len(ids), 6))
    brute = _brute_force(lat, centre, target, classes)
    sym = G.target_symmetries(target)
    distinct = {min(tuple(s[p]) for p in sym) for s in brute}
    if not brute:
        assert got == "target not found: the lattice of dots is not part of the grid"
    elif isinstance(got, str) and got.startswith("target not found: the visible part"):
        pass  # too few rows or columns: the rule applies before placements are compared
    elif len(distinct) > 1:
        assert isinstance(got, str) and got.startswith("ambiguous") and f"fit {len(distinct)} places" in got
    else:
        assert not isinstance(got, str), got
        assert any(np.array_equal(got, s) for s in brute)
        if not mirrored:  # the block itself, up to the target's symmetries
            truth = -np.ones(target.n_points, dtype=int)
            truth[ids] = cand
            assert any(np.array_equal(got[p], truth) or np.array_equal(got, truth[p]) for p in sym)

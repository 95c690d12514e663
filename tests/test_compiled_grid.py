"""The compiled grid passes (heikkila_cli.detect._grid) against their Python reference
(tests/oracles/grid.py: the numba kernels run as plain Python, with numba's argsort), exactly:
lattice growth on hand-made point lattices (holes, distortion, clutter, marker sizes, cut dots,
the 3-D shape test, both growth directions, lattices beyond the first occupancy block, equal
distances decided by the x order) and on a rendered view, and the whole-grid placement."""

from __future__ import annotations

import numpy as np
import pytest

from heikkila_cli import synth
from heikkila_cli.detect import _grid as K
from heikkila_cli.detect import grid as G
from heikkila_cli.detect.candidates import find_candidates
from heikkila_cli.model.camera import Sensor
from heikkila_cli.targets import CircleGrid
from oracles import grid as ref


def _both(seed, v1, v2, centre, radius, cut, shape=None, shape_tol=G.SHAPE_TOL, ratios=(1.0,)):
    """The lattice grown by the compiled pass (through grid._grow) and by the reference, as
    lists of (a, b, candidate) in the order taken."""
    use_shape = shape is not None
    sh = np.asarray(shape, float) if use_shape else np.zeros((1, 2, 2))
    want = ref.grow_kernel(int(seed), float(v1[0]), float(v1[1]), float(v2[0]), float(v2[1]),
                           np.asarray(centre, float), np.asarray(radius, float), np.asarray(cut, bool), sh,
                           use_shape, float(shape_tol), np.array(ratios, float))
    got = G._grow(seed, v1, v2, centre, radius, cut, shape, shape_tol, ratios)
    pts = K.grow_lattice(int(seed), float(v1[0]), float(v1[1]), float(v2[0]), float(v2[1]),
                         np.ascontiguousarray(centre, float), np.ascontiguousarray(radius, float),
                         np.ascontiguousarray(cut, bool).view(np.uint8), sh, use_shape, float(shape_tol),
                         np.array(ratios, float))
    assert pts.dtype == K.LATTICE_POINT
    rows = list(zip(pts["a"].tolist(), pts["b"].tolist(), pts["cand"].tolist()))
    assert list(got.items()) == [((a, b), c) for a, b, c in rows]
    return rows, [tuple(r) for r in want.tolist()]


def _lattice(rng, cols, rows, *, holes=0.0, distort=0.0, clutter=0, wobble=0.15, step=(9.0, 7.0), skew=0.3):
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    j, i = j.ravel().astype(float), i.ravel().astype(float)
    x = 20.0 + step[0] * j + skew * i
    y = 15.0 + step[1] * i - 0.2 * j
    if distort:  # a perspective-like change of spacing and a barrel bend
        w = 1.0 + distort * (j / cols)
        cx, cy = x.mean(), y.mean()
        x, y = cx + (x - cx) / w, cy + (y - cy) / w
        r2 = ((x - cx) ** 2 + (y - cy) ** 2) / (cx * cx + cy * cy)
        x, y = cx + (x - cx) * (1 - 0.5 * distort * r2), cy + (y - cy) * (1 - 0.5 * distort * r2)
    centre = np.column_stack([x, y]) + rng.normal(0, wobble, (len(x), 2))
    radius = rng.uniform(1.8, 2.4, len(x))
    keep = rng.random(len(x)) >= holes
    keep[0] = keep[-1] = True
    centre, radius = centre[keep], radius[keep]
    if clutter:
        lo, hi = centre.min(axis=0), centre.max(axis=0)
        centre = np.concatenate([centre, rng.uniform(lo, hi, (clutter, 2))])
        radius = np.concatenate([radius, rng.uniform(0.5, 5.0, clutter)])
    return centre, radius, np.zeros(len(radius), bool)


def _steps(centre, p):
    """Seed steps as identify takes them: the lattice neighbours nearest p."""
    d = centre - centre[p]
    n = np.argsort(np.hypot(*d.T))[1:9]
    v1 = d[n[0]]
    v2 = next(d[k] for k in n[1:] if abs(v1[0] * d[k, 1] - v1[1] * d[k, 0]) > 0.3 * np.hypot(*v1) * np.hypot(*d[k]))
    return v1, v2


@pytest.mark.parametrize("seed", range(6))
def test_grow_hand_made(seed):
    rng = np.random.default_rng(seed)
    centre, radius, cut = _lattice(rng, 14, 11, holes=0.08 * (seed % 3), distort=0.25 * (seed % 2),
                                   clutter=15 * (seed // 3))
    cut[rng.random(len(cut)) < 0.1] = True
    for p in rng.choice(len(radius), 3, replace=False):
        v1, v2 = _steps(centre, p)
        for a, b in ((v1, v2), (-v1, v2), (v2, -v1)):  # both directions along each axis
            got, want = _both(p, a, b, centre, radius, cut)
            assert got == want


def test_grow_markers_and_sizes():
    rng = np.random.default_rng(11)
    centre, radius, cut = _lattice(rng, 12, 9)
    big = rng.choice(len(radius), 10, replace=False)
    radius[big] *= 2.0  # marker dots twice the size: taken only with their ratio allowed
    cut[big[:3]] = True
    radius[rng.choice(len(radius), 5, replace=False)] *= 0.2  # too small for any ratio
    v1, v2 = _steps(centre, 50)
    sizes = []
    for ratios in ((1.0,), (0.5, 1.0, 2.0)):
        got, want = _both(50, v1, v2, centre, radius, cut, ratios=ratios)
        assert got == want
        sizes.append(len(got))
    assert sizes[0] < sizes[1] < len(radius)


def test_grow_shape_test():
    rng = np.random.default_rng(3)
    centre, radius, cut = _lattice(rng, 10, 10)
    shape = np.tile(np.eye(2), (len(radius), 1, 1))
    other = np.arange(len(radius)) % 10 >= 6  # another face: dots foreshortened across
    shape[other] = [[2.5, 0.3], [0.3, 0.45]]
    shape += rng.normal(0, 0.05, shape.shape)
    v1, v2 = _steps(centre, 0)
    lens = []
    for tol in (G.SHAPE_TOL, 10.0):
        got, want = _both(0, v1, v2, centre, radius, cut, shape=shape, shape_tol=tol)
        assert got == want
        lens.append(len(got))
    assert lens[0] < lens[1] == len(radius)


@pytest.mark.parametrize("seed, end", [(0, "first"), (1, "last"), (2, "middle")])
def test_grow_beyond_the_first_block(seed, end):
    """Keys beyond ±32 of the seed (the first occupancy block) in both directions: the block
    is enlarged once or twice (±96)."""
    rng = np.random.default_rng(seed)
    cols = 110 if end == "middle" else 75
    centre, radius, cut = _lattice(rng, cols, 4, holes=0.01, step=(6.0, 5.0), skew=0.1, wobble=0.1)
    p = {"first": 0, "last": len(radius) - 1, "middle": int(np.argmin(np.abs(centre[:, 0] - centre[:, 0].mean())))}[end]
    v1, v2 = _steps(centre, p)
    got, want = _both(p, v1, v2, centre, radius, cut)
    assert got == want
    keys = np.array([(a, b) for a, b, _ in got])
    assert np.abs(keys).max() > 32 and len(got) > 0.9 * len(radius)


def test_grow_ties_go_by_the_x_order():
    """Duplicate candidates (the same centre and radius): equal distances, the first of them in
    numba's x order is taken (its order of equal keys, not numpy's)."""
    rng = np.random.default_rng(7)
    centre, radius, cut = _lattice(rng, 9, 8, wobble=0.0)
    v1, v2 = _steps(centre, 30)
    dup = rng.choice(len(radius), 25, replace=False)
    centre = np.concatenate([centre, centre[dup], centre[dup]])
    radius = np.concatenate([radius, radius[dup], radius[dup]])
    cut = np.zeros(len(radius), bool)
    got, want = _both(30, v1, v2, centre, radius, cut)
    assert got == want
    assert any(c >= 72 for _, _, c in got)  # some duplicates were the first in x order


def test_grow_rendered_view():
    target = CircleGrid("symmetric-circle-grid", 8, 11, 20.0, 5.0)
    sensor = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
    params = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])
    pose = synth.generate_poses(sensor, params, target, 1, seed=3, tilt_range_deg=(40.0, 55.0), fill=0.7)[0]
    img = synth.render_view(synth.dots_from_target(target), *pose, params, sensor,
                            synth.RenderOptions(blur_sigma=1.0, noise_sigma=2.0), seed=5).image
    cand = find_candidates(img.astype(np.float32), target.polarity, first_level=0)
    seeds = list(G._seeds(cand.centre, cand.radius, G.cKDTree(cand.centre)))[:4]
    assert seeds
    for p, v1, v2 in seeds:
        got, want = _both(p, v1, v2, cand.centre, cand.radius, cand.cut)
        assert got == want
    assert len(got) == target.n_points


def _fit_both(mats, dets, sign, t, keys, lo, occ):
    got = K.fit_grid(mats, dets, float(sign), t, keys, lo, occ)
    want = ref.fit_kernel(mats, dets, sign, t, keys, lo, occ)
    assert got.dtype == np.int64 and got.shape == want.shape
    return got, want


@pytest.mark.parametrize("rows, cols, asym", [(3, 3, False), (4, 5, False), (2, 2, False), (4, 3, True), (1, 4, False)])
def test_fit_whole_grid(rows, cols, asym):
    """Every placement in a grown lattice with holes (fewer than 16, and more: the buffer
    grows), for both orientations (and a zero or NaN sign) and both sets of matrices."""
    target = CircleGrid("asymmetric-circle-grid" if asym else "symmetric-circle-grid", rows, cols, 20.0, 5.0)
    t, basis = G.target_lattice(target)
    rng = np.random.default_rng(rows * 10 + cols)
    n_sol = []
    for lattice_seed in range(3):
        keys = np.array([(a, b) for a in range(-3, 7) for b in range(-2, 6)])
        keys = keys[rng.random(len(keys)) > 0.1 * lattice_seed]
        lat = {(int(a), int(b)): int(k) for k, (a, b) in enumerate(rng.permutation(keys))}
        centre = np.array([[7.0 * a + 0.5 * b, 6.0 * b - 0.3 * a] for a, b in lat]) + rng.normal(0, 0.1, (len(lat), 2))
        centre = centre[np.argsort(list(lat.values()))]
        keys, vals, lo, occ, E = G._occupancy(lat, centre)
        for mats, dets in G._MATS_BY_SIZE:
            for sign in (1.0, -1.0, 0.0, np.nan):  # (0: a degenerate lattice, none; NaN: all)
                got, want = _fit_both(mats, dets, sign, t.astype(np.int64), keys, lo, occ)
                assert np.array_equal(got, want)
                n_sol.append(len(got))
        # through grid._fits and placements
        assert [s.tolist() for s in G._fits(t, keys, lo, occ, 1.0)] == \
            [s.tolist() for s in _ref_fits(t, keys, lo, occ, 1.0)]
    assert max(n_sol) > 16


def _ref_fits(t, keys, lo, occ, sign):
    for mats, dets in G._MATS_BY_SIZE:
        solutions = ref.fit_kernel(mats, dets, sign, t, keys, lo, occ)
        if len(solutions):
            return list(solutions)
    return []


def test_fit_no_room_and_none():
    """A grid larger than the lattice: no placement (each matrix skipped or no translation)."""
    target = CircleGrid("symmetric-circle-grid", 6, 7, 20.0, 5.0)
    t, _ = G.target_lattice(target)
    lat = {(a, b): k for k, (a, b) in enumerate((a, b) for a in range(5) for b in range(5))}
    keys, vals, lo, occ, E = G._occupancy(lat, np.array([[a, b] for a, b in lat], float))
    for mats, dets in G._MATS_BY_SIZE:
        got, want = _fit_both(mats, dets, 1.0, t, keys, lo, occ)
        assert got.shape == want.shape == (0, target.n_points)

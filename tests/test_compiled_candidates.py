"""The compiled candidate passes (heikkila_cli.detect._candidates) against their Python reference
(tests/oracles/candidates.py: the numba kernels run as plain Python, with numba's argsort),
exactly: the components' statistics on random label images, the sorted range search on sorted
arrays (empty, ties, the range's ends on a value), the argsort (ties, NaN), the cluster test
and the overlap suppression on random blob sets across pyramid levels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from heikkila_cli.detect import _candidates as K
from heikkila_cli.detect import candidates
from oracles import candidates as ref


def _labels(rng, h, w, level=0.52, blur=2.0):
    mask = (cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), blur) > level).astype(np.uint8)
    return cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("h, w", [(97, 131), (40, 8), (33, 17), (1, 29), (25, 1)])
def test_label_stats(seed, h, w):
    rng = np.random.default_rng(seed)
    n, labels = _labels(rng, h, w, level=0.5 if min(h, w) > 1 else 0.45, blur=2.0 if min(h, w) > 1 else 0.7)
    got = K.label_stats(labels, n)
    want = ref.label_stats(labels, n)
    assert got.shape == want.shape == (n, len(K.LABEL_STATS_FIELDS)) and got.dtype == np.float64
    assert got.tobytes() == want.tobytes()
    assert candidates._label_stats is K.label_stats


@pytest.mark.parametrize("seed", range(3))
def test_label_stats_on_dense_labels(seed):
    """Labels everywhere (no background to skip), not connected, some absent."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 9, (23, 37)).astype(np.int32)
    got, want = K.label_stats(labels, 12), ref.label_stats(labels, 12)
    assert got.tobytes() == want.tobytes()
    assert np.isinf(got[10, 1]) and got[10, 3] == -1.0  # absent label: the initial box


def test_sorted_range():
    rng = np.random.default_rng(5)
    cases = [np.zeros(0), np.array([3.0]), np.sort(rng.uniform(0, 100, 200)),
             np.sort(rng.integers(0, 20, 150).astype(float)), np.full(30, 7.0)]
    for values in cases:
        queries = [(-5.0, 1.0), (200.0, 3.0), (7.0, 0.0), (7.0, 2.0), (50.0, 10.0)]
        queries += [(float(v), float(r)) for v in values[::13] for r in (0.0, 1.0, 2.5)]
        # the range's ends exactly on a value (the pad decides)
        queries += [(float(values[i]) + 4.0, 4.0) for i in range(0, len(values), 17)]
        queries += [(float(v), 0.5) for v in rng.uniform(-10, 110, 20)]
        for y, r in queries:
            want = ref.sorted_range(values, y, r)
            got = K.sorted_range(values, y, r)
            assert got == (int(want[0]), int(want[1])), (y, r)
    values = np.sort(rng.uniform(0, 10, 50))
    assert K.sorted_range(values, np.nan, 1.0) == tuple(int(v) for v in ref.sorted_range(values, np.nan, 1.0))
    # the public name (detect/centroid.py imports it): callable from Python, the same range
    lo, hi = candidates.sorted_range(values, 5.0, 1.0)
    assert (int(lo), int(hi)) == K.sorted_range(values, 5.0, 1.0)


@pytest.mark.parametrize("seed", range(6))
def test_argsort_is_numbas_quicksort(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 400))
    keys = rng.integers(0, max(1, n // 8), n).astype(float) if seed % 2 else rng.random(n)
    if seed == 4 and n:
        keys[rng.integers(0, n, 5)] = np.nan
    for k in (keys, np.sort(keys), np.sort(keys)[::-1].copy()):
        assert np.array_equal(K.argsort(k), ref.numba_argsort(k))
    if seed % 2 and n > 40:  # ties: not numpy's order
        assert not np.array_equal(K.argsort(keys), np.argsort(keys, kind="stable"))


def _blobs(rng, n_groups=25):
    """Pyramid-level blobs as _merge sees them: dots at levels 1–8, each also seen (larger,
    shifted) at coarser levels, clusters over groups of small dots, pairs of merged dots."""
    centre, radius, scale = [], [], []
    for _ in range(n_groups):
        c = rng.uniform(0, 600, 2)
        kind = rng.integers(0, 3)
        if kind == 0:  # a dot seen at several levels
            r = rng.uniform(2, 12)
            for s in (1, 2, 4, 8)[: rng.integers(1, 5)]:
                centre.append(c + rng.normal(0, 0.3 * s, 2))
                radius.append(r * (1 + 0.1 * np.log2(s)) + rng.uniform(0, 1))
                scale.append(s)
        elif kind == 1:  # a coarse region over a few small dots (a cluster)
            s = int(rng.choice([2, 4, 8]))
            R = rng.uniform(15, 40)
            centre.append(c)
            radius.append(R)
            scale.append(s)
            for _ in range(rng.integers(1, 5)):
                centre.append(c + rng.uniform(-0.7, 0.7, 2) * R)
                radius.append(rng.uniform(0.1, 0.6) * R)
                scale.append(int(rng.choice([1, s // 2])))
        else:  # two neighbouring dots, merged at a coarse level
            R = rng.uniform(6, 20)
            d = rng.uniform(0.6, 1.2) * R
            s = int(rng.choice([2, 4]))
            centre.append(c)
            radius.append(R)
            scale.append(2 * s)
            for sign in (-1, 1):
                centre.append(c + [sign * d, rng.normal(0, 1)])
                radius.append(rng.uniform(0.3, 0.7) * R)
                scale.append(s)
    centre = np.array(centre)
    if rng.random() < 0.5:  # ties in y
        centre[::7, 1] = np.round(centre[::7, 1] / 50) * 50
    return centre, np.array(radius), np.array(scale, np.int64)


@pytest.mark.parametrize("seed", range(12))
def test_clusters(seed):
    rng = np.random.default_rng(seed)
    centre, radius, scale = _blobs(rng)
    got = K.clusters(centre, radius, scale)
    want = ref.clusters(centre, radius, scale)
    assert got.dtype == np.bool_ and np.array_equal(got, want)


def test_clusters_finds_both_kinds():
    """The scenes reach both tests (clusters of finer regions, merged pairs) and neither."""
    found = np.zeros(3, int)
    for seed in range(12):
        centre, radius, scale = _blobs(np.random.default_rng(seed))
        got = K.clusters(centre, radius, scale)
        cluster = np.zeros(len(radius), bool)  # the first test, pair by pair
        for i in np.flatnonzero(scale > 1):
            d2 = ((centre - centre[i]) ** 2).sum(axis=1)
            cluster[i] = np.count_nonzero((d2 <= radius[i] ** 2) & (scale < scale[i]) & (radius < 0.5 * radius[i])) >= 2
        assert not np.any(cluster & ~got)
        found += [np.count_nonzero(cluster), np.count_nonzero(got & ~cluster), np.count_nonzero(~got)]
    assert found.min() > 20


@pytest.mark.parametrize("seed", range(8))
def test_suppress(seed):
    rng = np.random.default_rng(seed)
    centre, radius, _ = _blobs(rng, 40)
    if seed % 2:
        radius = np.concatenate([radius, rng.uniform(40, 150, 3)])
        centre = np.concatenate([centre, rng.uniform(0, 600, (3, 2))])
    for order in (rng.permutation(len(radius)), np.argsort(-radius, kind="stable"), rng.permutation(len(radius))[:30]):
        order = order.astype(np.int64)
        got = K.suppress(order, centre, radius)
        want = ref.suppress(order, centre, radius)
        assert got.dtype == np.int64 and got.tolist() == want.tolist()
        assert 0 < len(got) <= len(order)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_suppress_few(n):
    """The median of one or two radii; every region in reach of the first."""
    rng = np.random.default_rng(n)
    centre, radius = rng.uniform(0, 5, (n, 2)), rng.uniform(2, 4, n)
    order = np.arange(n, dtype=np.int64)
    assert K.suppress(order, centre, radius).tolist() == ref.suppress(order, centre, radius).tolist()

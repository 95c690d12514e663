"""Outliers and degenerate geometry: found and explained, not converged into nonsense."""

import numpy as np
from synthetic import SONY, TABLE1, planar_views

from heikkila_cli.model.camera import IDX
from heikkila_cli.model.estimate import ViewData, calibrate, calibrate_rejecting_outliers, undetermined


def _with_blunders(views, fraction, size, seed):
    rng = np.random.default_rng(seed)
    out, truth = [], set()
    for v in views:
        img = v.image.copy()
        idx = rng.choice(v.n, size=int(round(fraction * v.n)), replace=False)
        angle = rng.uniform(0, 2 * np.pi, len(idx))
        img[idx] += size * np.c_[np.cos(angle), np.sin(angle)]
        truth |= {(v.name, int(v.ids[i])) for i in idx}
        out.append(ViewData(v.name, v.ids, v.object, img, v.normal))
    return out, truth


def test_blunders_are_rejected_and_clean_result_recovered():
    views, _ = planar_views(TABLE1, n_views=8, noise=0.05, seed=21)
    clean = calibrate(views, SONY, fixed={"k3"}).result
    dirty, blunders = _with_blunders(views, 0.05, 10.0, seed=2)
    naive = calibrate(dirty, SONY, fixed={"k3"}).result
    cal, used, rejected = calibrate_rejecting_outliers(dirty, SONY, fixed={"k3"})
    found = {(r.view, r.id) for r in rejected}
    assert blunders <= found  # every blunder found
    assert len(found - blunders) <= 3  # and hardly any good point lost
    res = cal.result
    for name in ("f", "u0", "v0", "k1", "k2"):
        i = IDX[name]
        # within the noise: the clean estimate's σ, and far better than the naive estimate
        assert abs(res.params[i] - clean.params[i]) < clean.std[i], name
        assert abs(res.params[i] - TABLE1[i]) < 3 * clean.std[i], name
    # absolute companions (measured: f 0.006 %, u0 0.07 px, v0 0.05 px from the clean estimate)
    assert abs(res.params[IDX["f"]] / clean.params[IDX["f"]] - 1) < 2e-4
    assert abs(res.params[IDX["u0"]] - clean.params[IDX["u0"]]) < 0.2
    assert abs(res.params[IDX["v0"]] - clean.params[IDX["v0"]]) < 0.2
    assert naive.rms_px > 1.0 and res.rms_px < 0.08


def test_parallel_views_report_undetermined_parameters():
    """All views parallel to the image plane, at one distance: focal length and distance are
    inseparable. The estimate must say so (high correlation / condition), not hide it."""
    from synthetic import parallel_views

    views = parallel_views(n_views=5)
    res = calibrate(views, SONY, fixed={"k3"}).result
    issues = undetermined(res)
    assert any(u["parameters"] == ["f"] and "parallel" in u["why"] for u in issues), issues
    assert any("fix" in u["advice"] for u in issues)
    # and the estimate is indeed poor: f is off by far more than on tilted views
    assert res.std[IDX["f"]] > 0.01


def test_sound_geometry_reports_nothing_undetermined():
    from synthetic import cube_view

    views, _ = planar_views(TABLE1, n_views=8, noise=0.05, seed=5)
    assert undetermined(calibrate(views, SONY, fixed={"k3"}).result) == []
    cube, _ = cube_view(TABLE1, noise=0.02)
    assert undetermined(calibrate([cube], SONY, fixed={"k3"}).result) == []


def test_tiny_target_reports_undetermined_distortion():
    """A target that covers a small patch in the image centre cannot determine the
    distortion or the principal point."""
    views, _ = planar_views(TABLE1, n_views=6, noise=0.05, seed=2, distance=(1800.0, 2200.0))
    res = calibrate(views, SONY, fixed={"k3"}).result
    issues = undetermined(res)
    assert issues, (res.condition, res.correlations)
    named = {p for u in issues for p in u["parameters"]}
    assert named & {"k1", "k2", "u0", "v0", "p1", "p2"}

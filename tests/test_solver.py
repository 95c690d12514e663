"""Step 2's solver: convergence on ill-conditioned problems, the second start, stopping rules.

Ground truth: synthetic long-lens scenes (solver_scenes), an independent optimiser (scipy)
started from the true parameters, Zhang's closed form on exact homographies, and on the
shared real photographs OpenCV's cv2.calibrateCamera on the same points and model.
"""

import numpy as np
import pytest
from real_data import real_views
from solver_scenes import LONG_SENSOR, LONG_TRUTH, long_lens_views, scipy_minimum
from synthetic import SONY, TABLE1, planar_views

from heikkila_cli.model.camera import IDX
from heikkila_cli.model.dlt import _plane_homographies, point_set_shape, zhang_intrinsics
from heikkila_cli.model.estimate import calibrate, refine

FREE = [i for i in range(9) if i != IDX["k3"]]


def _cost(res):
    return float(sum(np.sum(r * r) for r in res.residuals))


def test_zhang_closed_form_is_exact_on_a_pinhole_camera():
    truth = TABLE1.copy()
    truth[4:] = 0.0
    truth[IDX["u0"]] += 20.0  # off-centre: the closed form must find it, not assume it
    views, _ = planar_views(truth, n_views=4)
    Hs = _plane_homographies([v.object for v in views], [v.image for v in views],
                             [point_set_shape(v.object) for v in views], range(len(views)))
    fx, fy, u0, v0 = zhang_intrinsics(Hs)
    f, s_u = truth[IDX["f"]], truth[IDX["s_u"]]
    assert fx == pytest.approx(f * SONY.Du * s_u, rel=1e-7)
    assert fy == pytest.approx(f * SONY.Dv, rel=1e-7)
    assert u0 == pytest.approx(truth[IDX["u0"]], abs=1e-4)
    assert v0 == pytest.approx(truth[IDX["v0"]], abs=1e-4)


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_long_lens_reaches_the_minimum_an_independent_optimiser_finds_from_the_truth(seed):
    """Nearly face-on views through a long lens (the real sets' geometry): converged, with a
    cost not above scipy's least_squares started at the true parameters (relative 1e-9)."""
    n = 3 + seed % 5
    views, poses = long_lens_views(n, seed=seed)
    res = calibrate(views, LONG_SENSOR, fixed={"k3"}).result
    assert res.converged, res.message
    ref, _ = scipy_minimum(views, LONG_SENSOR, LONG_TRUTH, poses, FREE)
    assert _cost(res) <= ref * (1 + 1e-9)
    assert res.iterations < 200


def test_converges_from_a_poor_start():
    """From a start 30 % off in f and 60 px off in the principal point, LM stops on a
    convergence rule well inside the default budget, at the minimum."""
    views, poses = long_lens_views(6, seed=5)
    p0 = LONG_TRUTH.copy()
    p0[IDX["f"]] *= 1.3
    p0[IDX["u0"]] += 60.0
    p0[4:] = 0.0
    res = refine(views, LONG_SENSOR, p0, poses, fixed={"k3"})
    assert res.converged and res.stop_reason in ("gradient", "cost", "step", "rounding"), res.message
    assert res.iterations < 100
    ref, _ = scipy_minimum(views, LONG_SENSOR, LONG_TRUTH, poses, FREE)
    assert _cost(res) <= ref * (1 + 1e-9)


def test_max_iter_is_an_honest_limit():
    views, poses = long_lens_views(6, seed=5)
    p0 = LONG_TRUTH.copy()
    p0[IDX["f"]] *= 1.3
    res = refine(views, LONG_SENSOR, p0, poses, fixed={"k3"}, max_iter=2)
    assert not res.converged and res.iterations == 2 and res.stop_reason == "max_iter"


def test_well_conditioned_problem_runs_one_start():
    views, _ = planar_views(TABLE1, n_views=8, noise=0.05, seed=2)
    cal = calibrate(views, SONY, fixed={"k3"})
    assert [s["start"] for s in cal.starts] == ["homographies"]
    assert cal.chosen == "homographies"


# the acircles subsets (view indices in name order) on which the direct path from the
# homography start ends in a worse minimum than OpenCV's, or step 1 cannot start
HARD_SUBSETS = [[0, 5, 6], [0, 2, 3, 4, 5, 8], [0, 1, 3, 4, 5, 6, 7], [0, 2, 3, 6]]


def _opencv_cost(views, sensor):
    import cv2

    obj = [v.object.reshape(-1, 1, 3).astype(np.float64) for v in views]
    img = [v.image.reshape(-1, 1, 2).astype(np.float64) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    rms, *_ = cv2.calibrateCamera(obj, img, sensor.image_size, None, None, flags=cv2.CALIB_FIX_K3, criteria=crit)
    return rms**2 * sum(v.n for v in views)


def test_real_hard_subsets_reach_opencvs_cost_and_report_the_winning_start():
    views, sensor = real_views("abhijit_acircles_4x11")
    worse_without = 0
    for sub in HARD_SUBSETS:
        vs = [views[i] for i in sub]
        cv_cost = _opencv_cost(vs, sensor)
        cal = calibrate(vs, sensor, fixed={"k3"})
        assert cal.result.converged, (sub, cal.result.message)
        assert _cost(cal.result) <= cv_cost * (1 + 1e-9), sub
        assert len(cal.starts) > 1 and cal.chosen in [s["start"] for s in cal.starts if "cost_px2" in s]
        costs = [s["cost_px2"] for s in cal.starts if "cost_px2" in s]
        assert _cost(cal.result) <= min(costs) * (1 + 1e-10)  # a later start wins only when lower by 1e-10
        try:
            single = calibrate(vs, sensor, fixed={"k3"}, second_start="never").result
            worse_without += _cost(single) > cv_cost * (1 + 1e-9)
        except ValueError:
            worse_without += 1
    assert worse_without >= 3  # the second starts are what closes the gap


def test_second_start_finds_the_lower_minimum_on_a_synthetic_long_lens_scene():
    """Six nearly face-on views (seed 3): the direct path ends 0.26 % above the minimum that
    scipy reaches from the truth; the independent starts reach it."""
    views, poses = long_lens_views(6, seed=3)
    ref, _ = scipy_minimum(views, LONG_SENSOR, LONG_TRUTH, poses, FREE)
    cal = calibrate(views, LONG_SENSOR, fixed={"k3"})
    assert _cost(cal.result) <= ref * (1 + 1e-9)
    assert cal.chosen != "homographies"
    single = calibrate(views, LONG_SENSOR, fixed={"k3"}, second_start="never").result
    assert _cost(single) > ref * (1 + 1e-4)  # the scene does have the trap this test is about


def test_correct_bias_max_iter_option_and_pipeline_key(tmp_path):
    import yaml
    from cli_util import run_cli
    from test_crossval import _write_observations

    from heikkila_cli.pipeline import load_pipeline_config, plan

    views, _ = planar_views(TABLE1, n_views=5, noise=0.02, seed=3)
    obs = tmp_path / "obs.json"
    _write_observations(obs, views)
    cam = tmp_path / "cam.json"
    assert run_cli("calibrate", obs, "-o", cam, "-q").returncode == 0
    few = run_cli("correct-bias", obs, cam, "-o", tmp_path / "b1.json", "--max-iter", "1")
    assert few.returncode == 1 and "try --max-iter" in few.stderr and not (tmp_path / "b1.json").exists()
    ok = run_cli("correct-bias", obs, cam, "-o", tmp_path / "b2.json", "--max-iter", "50", "-q")
    assert ok.returncode == 0, ok.stderr
    import json

    solver = json.loads((tmp_path / "b2.json").read_text())["solver"]
    assert solver["converged"] and 1 < solver["iterations"] <= 50
    camera = tmp_path / "camera.yaml"
    camera.write_text(yaml.safe_dump({"name": "sony", "image_size": [768, 576], "sensor_size_mm": [6.2031, 4.6515]}))
    table = tmp_path / "t.txt"
    table.write_text("0 0 0 1 1\n")
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"output_dir": str(tmp_path / "o"), "camera": str(camera), "point_tables": [str(table)],
                                   "correct_bias": {"max_iter": 50}, "calibrate": {"board_warp": True}}))
    steps = {s.name: s.options for s in plan(load_pipeline_config(str(cfg)).cameras[0])}
    assert steps["correct_bias"].max_iter == 50
    assert steps["calibrate"].board_warp is True and "cross_validate" not in steps

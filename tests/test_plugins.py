"""Extending the tool: a bias model registered from outside (this file alone) is accepted by
the step-3 options, the pipeline config and the step function, and reaches the estimator.

The test-only model shifts every dot by the same (δu, δv) px. Correcting U' = U − δ is then
exactly a shift of the principal point: the re-estimate must be step 2's camera with
u0 − δu, v0 − δv and every other parameter unchanged (the camera model absorbs a constant
image offset in u0, v0 and nothing else).
"""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import TABLE1, planar_views

from heikkila_cli.model import circles

SHIFT = np.array([0.75, -0.4])  # px


@pytest.fixture
def shifted_model():
    def offsets(C, N, radius, R, t, params, sensor, n_samples=None):
        return np.tile(SHIFT, (len(np.asarray(C).reshape(-1, 3)), 1))

    model = circles.register_bias_model(circles.BiasModel("shifted", offsets))
    yield model
    from heikkila_cli import names

    del circles.BIAS_MODELS["shifted"]
    names.BIAS_MODELS.remove("shifted")


def _sources(tmp_path):
    from test_crossval import _write_observations

    from heikkila_cli.steps import Source
    from heikkila_cli.steps.calibrate import calibrate
    from heikkila_cli.artefacts import dumps

    views, _ = planar_views(TABLE1, n_views=5, noise=0.0, seed=4)
    p = tmp_path / "obs.json"
    _write_observations(p, views)
    obs = Source(str(p), p.read_bytes())
    cam = calibrate(obs)
    return obs, Source(str(tmp_path / "cam.json"), dumps(cam).encode())


def test_registered_bias_model_runs_through_step_3(tmp_path, shifted_model):
    from heikkila_cli.artefacts import camera_from_text, dumps
    from heikkila_cli.steps.correct_bias import correct_bias
    from heikkila_cli.steps.options import CorrectBiasOptions

    obs, cam_lm = _sources(tmp_path)
    before = cam_lm.camera().params
    np.testing.assert_allclose(before, TABLE1, atol=1e-6)  # noise-free: step 2 finds the truth
    out = correct_bias(obs, cam_lm, CorrectBiasOptions(model="shifted"))
    assert out.camera["bias"]["model"] == "shifted"
    after = camera_from_text("c.json", dumps(out.camera)).params
    expected = before.copy()
    expected[2] -= SHIFT[0]
    expected[3] -= SHIFT[1]
    # the estimate is exact up to the solver's convergence (noise-free data): 1e-6 px / mm
    np.testing.assert_allclose(after, expected, rtol=0, atol=1e-6)
    assert out.camera["bias"]["corrections"]["max_px"] == pytest.approx(np.hypot(*SHIFT), rel=1e-12)


def test_registered_bias_model_is_a_valid_option_and_config_value(tmp_path, shifted_model):
    from heikkila_cli.errors import InputError
    from heikkila_cli.steps.options import CorrectBiasOptions, check_config_section

    def fail(key, message):
        raise InputError(f"correct_bias{key}: {message}")

    assert check_config_section(CorrectBiasOptions, {"model": "shifted"}, fail) == {"model": "shifted"}
    with pytest.raises(InputError, match="expected one of centroid, ellipse, shifted"):
        check_config_section(CorrectBiasOptions, {"model": "other"}, fail)


def test_unregistered_model_is_refused():
    from heikkila_cli.errors import InputError
    from heikkila_cli.steps.options import CorrectBiasOptions, check_config_section

    def fail(key, message):
        raise InputError(f"correct_bias{key}: {message}")

    with pytest.raises(InputError, match="expected one of centroid, ellipse, got 'shifted'"):
        check_config_section(CorrectBiasOptions, {"model": "shifted"}, fail)
    with pytest.raises(ValueError, match="unknown bias model"):
        circles.bias_model("shifted")

"""Step 4: the implicit inverse model a1…a8 (eqs 21–24), as a function."""

from __future__ import annotations

from heikkila_cli.steps import Source
from heikkila_cli.steps.options import FitInverseOptions


def fit_inverse(camera: Source, opts: FitInverseOptions = FitInverseOptions()) -> dict:
    """The ``heikkila/inverse-model`` artefact of a camera artefact."""
    from heikkila_cli.errors import ComputationError
    from heikkila_cli.inverse_artefact import inverse_to_dict
    from heikkila_cli.model.camera import pixel_scale
    from heikkila_cli.model.inverse import evaluate, fit_inverse as fit, fold_inside_image

    cam = camera.camera()
    fold = fold_inside_image(cam.params, cam.sensor)
    if fold is not None:
        su, _ = pixel_scale(cam.params, cam.sensor)
        raise ComputationError(
            f"the camera's radial distortion folds over inside the image (r = {fold[0]:.3g} mm, "
            f"{fold[0] * su:.0f} px from the principal point; the image reaches {fold[1] * su:.0f} px): "
            "no inverse model can represent it there. Check the calibration (k1, k2 of opposite "
            "signs fitted beyond the data? try calibrate --radial-terms 1, or views that reach the "
            "image corners); undistort --method exact works inside the fold", camera.path)
    try:
        result = fit(cam.params, cam.sensor, opts.grid, opts.margin, refine=opts.refine, cover=opts.cover)
    except (ValueError, ArithmeticError) as exc:
        raise ComputationError(f"cannot fit the inverse model: {exc}", camera.path) from None
    ev = evaluate(result.model, result.grid, n_random=opts.random_points, seed=opts.seed)
    return inverse_to_dict(result, ev, camera.record(), cam.raw)

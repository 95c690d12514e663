"""Cross-validation: calibrate disjoint halves of the views and compare them."""

from __future__ import annotations

from heikkila_cli.names import artefact_key
from heikkila_cli.steps import Source, records
from heikkila_cli.steps.options import CrossValidateOptions


def cross_validate(observations: Source, opts: CrossValidateOptions = CrossValidateOptions()) -> dict:
    """The ``heikkila/cross-validation`` artefact of the observations."""
    from heikkila_cli.artefacts import header
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.model.crossval import cross_validate as run_splits
    from heikkila_cli.model.estimate import MAX_ITER
    from heikkila_cli.steps.calibrate import model_setup, view_data

    obs = observations.observations()
    views = view_data(obs)
    if len(views) < 4:
        raise InputError(f"cross-validation needs at least 4 views with points, found {len(views)}", observations.path)
    fixed, values = model_setup(opts, obs.sensor)
    cv = run_splits(views, obs.sensor, fixed, values, k=opts.splits, seed=opts.seed,
                    max_iter=MAX_ITER if opts.max_iter is None else opts.max_iter, board_warp=opts.board_warp)
    if not cv.splits:
        reason = cv.failed[0][1] if cv.failed else "no split"
        raise ComputationError(f"no split could be calibrated ({reason})", observations.path)
    return {**header("heikkila/cross-validation", records(observations)), **_as_dict(cv, opts.seed, opts.splits)}


def _keyed(d: dict) -> dict:
    return {artefact_key(n): v for n, v in d.items()}


def _as_dict(cv, seed: int, k: int) -> dict:
    from heikkila_cli.model.crossval import INFLATION_ILL, ill_determined

    return {
        "splits_requested": {"random": k, "seed": seed},
        "free_parameters": [artefact_key(n) for n in cv.free],
        "board_warp": cv.board_warp,
        "inflation": cv.inflation,
        "inflation_threshold": INFLATION_ILL,
        "z_rms": _keyed(cv.z_rms),
        "whole_set": {
            "estimate": _keyed(cv.params_all),
            "std_reported": _keyed(cv.std_reported),
            "std_empirical": _keyed(cv.std_empirical),
            "note": "std_empirical = std_reported × max(1, RMS z) of the parameter",
        },
        "projection": {
            "rms_px_median": cv.projection_rms_px,
            "max_px": cv.projection_max_px,
            "note": "rays of half A's model through a grid of pixels, projected with half B's, after the best-fit "
                    "rotation between the two camera frames",
            "grid_u": cv.grid_u,
            "grid_v": cv.grid_v,
        },
        "ill_determined": ill_determined(cv),
        "splits": [
            {
                "name": r.name,
                "views_a": r.views_a,
                "views_b": r.views_b,
                "rms_px": [r.rms_a_px, r.rms_b_px],
                "difference": _keyed(r.diff),
                "z": _keyed(r.z),
                "projection_rms_px": r.projection_rms_px,
                "projection_max_px": r.projection_max_px,
                "projection_grid_px": r.projection_grid_px,
            }
            for r in cv.splits
        ],
        "failed": [{"split": s, "reason": why} for s, why in cv.failed],
    }

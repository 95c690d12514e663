"""``heikkila calibrate``: steps 1–2 (DLT initialisation, Levenberg–Marquardt)."""

from __future__ import annotations

import click

from heikkila_cli.cli.options import FiniteFloat, check_files, output_option, quiet_option, stderr_console

_ALIASES = {"f_mm": "f", "f": "f", "s_u": "s_u", "su": "s_u", "u0": "u0", "v0": "v0", "k1": "k1", "k2": "k2", "k3": "k3", "p1": "p1", "p2": "p2"}


def parse_fix(items) -> dict[str, float | None]:
    """``--fix s_u=1 --fix p1,p2`` → {"s_u": 1.0, "p1": None, "p2": None} (None: keep initial)."""
    from heikkila_cli.errors import InputError

    out: dict[str, float | None] = {}
    for item in items:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            name, _, value = part.partition("=")
            key = _ALIASES.get(name.strip())
            if key is None:
                raise InputError(f"--fix: unknown parameter {name.strip()!r} (one of s_u, f_mm, u0, v0, k1, k2, k3, p1, p2; f for f_mm)")
            if value:
                try:
                    v = float(value)
                except ValueError:
                    raise InputError(f"--fix: {name}: not a number: {value!r}") from None
                if v != v or v in (float("inf"), float("-inf")):
                    raise InputError(f"--fix: {name}: not a finite number")
                out[key] = v
            else:
                out[key] = None
    return out


@click.command(
    "calibrate",
    epilog="""\b
Examples:
  heikkila calibrate obs.json -o camera.json
  heikkila calibrate obs.json --fix s_u=1 --fix p1,p2 -o camera.yaml
  heikkila calibrate obs.json --radial-terms 3 -o - | jq .intrinsics
""",
)
@click.argument("observations", metavar="OBSERVATIONS")
@output_option
@click.option("--fix", "fix", multiple=True, metavar="NAME[=VALUE][,…]", help="Hold parameters fixed: at VALUE, or at the step-1 value (0 for distortion). Repeatable.")
@click.option("--radial-terms", type=click.IntRange(1, 3), default=2, show_default=True, help="Radial coefficients k1…k3 (the paper uses 2; k3 is our extension).")
@click.option(
    "--reject-outliers",
    "reject_k",
    type=FiniteFloat(min=2.0, max=1e6),
    default=None,
    is_flag=False,
    flag_value=4.0,
    metavar="[K]",
    help="Drop points whose residual exceeds K·σ (σ from the median absolute deviation; K = 4 "
    "when given without a value), re-estimate, and repeat until none does. Dropped points are listed.",
)
@click.option("--max-iter", type=click.IntRange(1, 100000), default=None, metavar="N",
              help="Levenberg–Marquardt iteration limit per start [default: 1000].")
@click.option("--board-warp", is_flag=True,
              help="Also estimate the target's bow along its two axes (mm, with σ): a parabolic deformation "
              "Z = b_x(1 − x_n²) + b_y(1 − y_n²) of a planar target. Recorded in the artefact; correct-bias keeps it.")
@quiet_option
def command(observations, output, fix, radial_terms, reject_k, max_iter, board_warp, quiet):
    """Estimate the camera from observations: step 1 (DLT for 3-D targets, homographies for
    coplanar ones) gives the start, step 2 (Levenberg–Marquardt on eq 10 over all intrinsics
    and every view's pose) the estimate, with one-σ uncertainties from the covariance.

    A 3-D target calibrates from a single view; a coplanar one needs several views at
    different tilts. Views that failed detection are skipped. A summary goes to stderr.
    """
    from heikkila_cli.artefacts import input_record, load_observations, write_artefact
    from heikkila_cli.camera_report import build_camera_artefact
    from heikkila_cli.cli.summary import print_camera_summary, print_outliers
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.model.dlt import DegenerateError
    from heikkila_cli.model.estimate import ViewData, calibrate, calibrate_rejecting_outliers, fixed_set, robust_sigma
    from heikkila_cli.model.warp import extent_of

    def board_extent(vs):
        import numpy as np

        return extent_of(np.concatenate([v.object for v in vs]))

    from heikkila_cli.model.estimate import MAX_ITER

    check_files([observations], [(output, "-o")])
    if max_iter is None:
        max_iter = MAX_ITER
    fixes = parse_fix(fix)
    obs = load_observations(observations)
    views = [ViewData(v.name, v.ids, v.object, v.image, v.normal) for v in obs.good_views]
    if not views:
        raise InputError("no view with observations (all views failed detection or are empty)", observations)
    fixed = fixed_set(radial_terms, fixes.keys())
    values = {k: v for k, v in fixes.items() if v is not None}
    if values:
        import numpy as np

        from heikkila_cli.artefacts import check_intrinsics
        from heikkila_cli.model.camera import IDX, PARAM_NAMES

        vec = np.zeros(len(PARAM_NAMES))
        for k, v in values.items():
            vec[IDX[k]] = v
        check_intrinsics(vec, obs.sensor, None, values.keys(), where="--fix")
    rejected = []
    try:
        if reject_k is None:
            extent = board_extent(views) if board_warp else None
            cal = calibrate(views, obs.sensor, fixed=fixed, fixed_values=values, max_iter=max_iter,
                            board_warp=board_warp, warp_extent=extent)
        else:
            cal, views, rejected = calibrate_rejecting_outliers(
                views, obs.sensor, fixed=fixed, fixed_values=values, k=reject_k, max_iter=max_iter,
                board_warp=board_warp,
            )
    except DegenerateError as exc:
        raise InputError(str(exc), observations) from None
    except ValueError as exc:
        raise ComputationError(f"calibration failed: {exc}", observations) from None
    res = cal.result
    if not res.converged:
        raise ComputationError(f"Levenberg–Marquardt did not converge in {res.iterations} iterations; try --max-iter", observations)
    from heikkila_cli.artefacts import check_intrinsics

    try:
        check_intrinsics(res.params, obs.sensor, None)
    except InputError as exc:
        raise ComputationError(f"the estimate is not a physical camera ({exc.message}); the data do not "
                               "determine it (too few views or tilts?)", observations) from None
    art = build_camera_artefact(
        obs.sensor,
        views,
        res,
        steps=["dlt", "lm"],
        inputs=[input_record(observations)] if observations != "-" else [],
        model={"radial_terms": radial_terms, "tangential": not {"p1", "p2"} <= fixed},
        initialisation={"method": cal.init_report.get("method"), "intrinsics": _intr(cal.initial_params)},
        target=obs.target,
        skipped_views=[{"view": v.name, "reason": v.reason} for v in obs.views if not v.ok],
        outliers=_outlier_report(res, views, rejected, reject_k, robust_sigma),
    )
    write_artefact(output, art)
    console = stderr_console(quiet)
    print_camera_summary(console, art)
    print_outliers(console, art)


def _outlier_report(res, views, rejected, reject_k, robust_sigma) -> dict:
    """Rejected points (with --reject-outliers) and suspects: residual > 4σ̂ among those kept."""
    import numpy as np

    sigma = robust_sigma(res.residuals)
    suspects = []
    for v, r in zip(views, res.residuals):
        norms = np.linalg.norm(r, axis=1)
        for i in np.flatnonzero(norms > 4.0 * sigma):
            suspects.append({"view": v.name, "id": int(v.ids[i]), "residual_px": float(norms[i])})
    return {
        "rule": None if reject_k is None else f"|residual| > {reject_k:g}·σ̂ (σ̂ = 1.4826·MAD), iterated",
        "robust_sigma_px": sigma,
        "rejected": [{"view": x.view, "id": x.id, "residual_px": x.residual_px, "round": x.round} for x in rejected],
        "suspects": suspects,
    }


def _intr(vec):
    from heikkila_cli.artefacts import intrinsics_to_dict

    return intrinsics_to_dict(vec)

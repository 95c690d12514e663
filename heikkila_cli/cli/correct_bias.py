"""``heikkila correct-bias``: step 3, the perspective (and distortion) bias of circular dots."""

from __future__ import annotations

import click

from heikkila_cli.cli.options import FiniteFloat, check_files, output_option, quiet_option, stderr_console


@click.command(
    "correct-bias",
    epilog="""\b
Examples:
  heikkila correct-bias obs.json camera.json -o camera_bias.json
  heikkila correct-bias obs.json camera.json -o camera_bias.json \\
      --corrected-observations obs_corrected.json
  heikkila correct-bias obs.json camera.json -o cam_paper.json --model ellipse
  heikkila correct-bias obs.json camera.json -o cam2.json --iterations 2
  heikkila correct-bias obs.json camera.json -o camj.json --mode joint --radius 5
""",
)
@click.argument("observations", metavar="OBSERVATIONS")
@click.argument("camera", metavar="CAMERA")
@output_option
@click.option(
    "--corrected-observations",
    "corrected_out",
    metavar="FILE",
    default=None,
    help="Also write the observations with the bias removed (U' = U − Δ, eq 17 form).",
)
@click.option(
    "--model",
    type=click.Choice(["centroid", "ellipse"]),
    default="centroid",
    show_default=True,
    help="centroid: area centroid of the distorted image of each dot (what a centroid "
    "detector measures; exact). ellipse: the paper's eqs 15–17 (undistorted image plane).",
)
@click.option(
    "--mode",
    type=click.Choice(["recursive", "joint"]),
    default="recursive",
    show_default=True,
    help="recursive: correct the observations with the current parameters, then re-estimate "
    "(the paper). joint: estimate with the bias inside the observation model.",
)
@click.option(
    "--iterations",
    type=click.IntRange(min=1, max=20),
    default=1,
    show_default=True,
    metavar="N",
    help="Correct-and-re-estimate cycles (recursive mode); the artefact records how much "
    "each later cycle changed the parameters.",
)
@click.option(
    "--radius",
    type=FiniteFloat(min=0.0, max=1e4, min_open=True),
    default=None,
    metavar="MM",
    help="Dot radius in mm (default: the observations' target.dot_radius_mm).",
)
@click.option("--max-iter", type=click.IntRange(1, 100000), default=None, metavar="N",
              help="Levenberg–Marquardt iteration limit of the re-estimation [default: 1000].")
@quiet_option
def command(observations, camera, output, corrected_out, model, mode, iterations, radius, max_iter, quiet):
    """Step 3 (§2.3): remove the bias of circular control points and re-estimate.

    The centre a detector measures for a circular dot is not the projection of the dot's
    centre: perspective turns the circle into an ellipse whose centre is displaced, and lens
    distortion moves the centroid again. With the step-2 parameters in CAMERA this command
    evaluates that offset Δ for every point of OBSERVATIONS, corrects the observations
    (U' = U − Δ), re-runs the step-2 estimation from the current parameters, and writes the
    new camera artefact; its `steps` gain `bias` and its `bias` section records the model,
    the mode, and the corrections (max, RMS, per view).

    The dot radius comes from the observations' target (`dot_radius_mm`) or --radius, the
    surface normals from the observations' points (`normal`).

    Exit status: 0 success, 2 bad input (missing normals or radius, a view without a pose
    in CAMERA), 1 the estimation failed.
    """
    import numpy as np

    from heikkila_cli.artefacts import (
        input_record,
        load_camera,
        load_observations,
        observations_to_dict,
        write_artefact,
    )
    from heikkila_cli.camera_report import build_camera_artefact
    from heikkila_cli.cli.summary import print_camera_summary
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.model import circles
    from heikkila_cli.model.camera import PARAM_NAMES
    from heikkila_cli.model.estimate import MAX_ITER, ViewData

    check_files([observations, camera], [(output, "-o"), (corrected_out, "--corrected-observations")])
    if mode == "joint" and iterations != 1:
        raise click.UsageError("--iterations applies to --mode recursive only (joint mode is one estimation)")

    obs = load_observations(observations)
    cam = load_camera(camera)
    if tuple(obs.sensor.image_size) != tuple(cam.sensor.image_size):
        raise InputError(
            f"image size {list(cam.sensor.image_size)} differs from the observations' "
            f"{list(obs.sensor.image_size)} ({observations})",
            camera,
        )
    sensor = cam.sensor

    rad = radius if radius is not None else obs.dot_radius_mm
    if rad is None:
        raise InputError("no dot radius: the target has no dot_radius_mm; give --radius MM", observations)

    used = obs.good_views
    if not used:
        raise InputError("no views with points", observations)
    missing_normals = [v.name for v in used if v.normal is None]
    if missing_normals:
        more = f" and {len(missing_normals) - 1} more" if len(missing_normals) > 1 else ""
        raise InputError(
            f"no surface normals: view {missing_normals[0]!r}{more} has points without 'normal'",
            observations,
        )
    missing_poses = [v.name for v in used if v.name not in cam.poses]
    if missing_poses:
        raise InputError(f"no pose for view {missing_poses[0]!r} of {observations}", camera)

    fixed_raw = cam.raw.get("fixed")
    if fixed_raw is None:
        fixed = {"k3"}
    elif isinstance(fixed_raw, list) and all(isinstance(x, str) for x in fixed_raw):
        fixed = {"f" if x == "f_mm" else x for x in fixed_raw}
        bad = sorted(fixed - set(PARAM_NAMES))
        if bad:
            raise InputError(f"fixed: unknown parameter {bad[0]!r}", camera)
    else:
        raise InputError("fixed: expected a list of parameter names", camera)

    views = [ViewData(v.name, v.ids, v.object, v.image, v.normal) for v in used]
    poses0 = [cam.poses[v.name] for v in used]
    warp_in = _board_warp(cam.raw, camera)
    if warp_in is not None and mode != "recursive":
        raise InputError("the camera estimates a board warp: use --mode recursive", camera)
    try:
        bc = circles.correct_bias(
            views, sensor, cam.params, poses0, rad if radius is not None else _view_radii(obs.target, views, rad, observations),
            model=model, mode=mode, iterations=iterations, fixed=fixed,
            max_iter=MAX_ITER if max_iter is None else max_iter, board_warp=warp_in,
        )
    except ValueError as exc:
        raise ComputationError(f"bias correction failed: {exc}", camera) from None
    res = bc.result
    if not res.converged:
        raise ComputationError(f"the re-estimation did not converge ({res.message}); try --max-iter", camera)

    inputs = [input_record(p) for p in (observations, camera) if p != "-"]
    steps = list(cam.steps) if cam.steps else ["dlt", "lm"]
    if "bias" not in steps:
        steps.append("bias")
    extra = {}
    if cam.raw.get("skipped_views"):
        extra["skipped_views"] = cam.raw["skipped_views"]
    artefact = build_camera_artefact(
        sensor,
        views,
        res,
        steps=steps,
        inputs=inputs,
        model=cam.raw.get("model") if isinstance(cam.raw.get("model"), dict) else None,
        target=obs.target,
        bias=_bias_section(bc, used, rad, iterations, cam.params),
        **extra,
    )

    corrected_obs = None
    if corrected_out is not None:
        corrected = {v.name: cv.image for v, cv in zip(used, bc.corrected)}
        for v in obs.views:
            if v.name in corrected:
                v.image = corrected[v.name]
        obs.inputs = inputs
        obs.info = dict(obs.info)
        obs.info["bias_corrected"] = {"model": model, "mode": mode, "iterations": iterations, "radius_mm": rad}
        corrected_obs = observations_to_dict(obs)
    write_artefact(output, artefact)
    if corrected_obs is not None:
        write_artefact(corrected_out, corrected_obs)

    console = stderr_console(quiet)
    if console is not None:
        all_off = np.concatenate(bc.offsets)
        f0, f1 = cam.params[1], res.params[1]
        console.print(
            f"correct-bias ({model}, {mode}): corrections max {np.max(np.linalg.norm(all_off, axis=1)):.4f} px, "
            f"RMS {np.sqrt(np.mean(np.sum(all_off**2, axis=1))):.4f} px; f changed by {(f1 / f0 - 1) * 100:+.5f} %"
        )
        print_camera_summary(console, artefact, title="correct-bias")


def _board_warp(raw: dict, path: str):
    """(b, extent) from a camera artefact's board_warp section, or None."""
    import numpy as np

    from heikkila_cli.errors import InputError

    bw = raw.get("board_warp")
    if bw is None:
        return None
    try:
        b = np.asarray(bw["b_mm"], float).reshape(2)
        ext = np.asarray(bw["extent_mm"], float).reshape(4)
    except (KeyError, TypeError, ValueError):
        raise InputError("board_warp: expected b_mm [2] and extent_mm [4]", path) from None
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(ext))):
        raise InputError("board_warp: not finite", path)
    return b, ext


def _view_radii(target: dict, views, rad, path):
    """The dot radius per view: ``rad`` (mm), or, for a target with marker dots (its
    ``markers`` list of {id, radius_mm}), an array per view with each marker's own radius."""
    import math

    import numpy as np

    from heikkila_cli.errors import InputError

    markers = target.get("markers") if isinstance(target, dict) else None
    if markers is None:
        return rad
    own = {}
    for k, m in enumerate(markers if isinstance(markers, list) else [None]):
        mid = m.get("id") if isinstance(m, dict) else None
        r = m.get("radius_mm") if isinstance(m, dict) else None
        if (isinstance(mid, bool) or not isinstance(mid, int) or isinstance(r, bool) or not isinstance(r, (int, float))
                or not math.isfinite(r) or r <= 0):
            raise InputError(f"target.markers[{k}]: expected {{id: whole number, radius_mm: positive number}}", path)
        own[mid] = float(r)
    return [np.array([own.get(int(i), float(rad)) for i in v.ids]) for v in views]


def _bias_section(bc, used, rad, iterations, params_in) -> dict:
    import numpy as np

    from heikkila_cli.artefacts import intrinsics_to_dict

    all_off = np.concatenate(bc.offsets)
    norms = np.linalg.norm(all_off, axis=1)
    per_view = []
    for v, o in zip(used, bc.offsets):
        nv = np.linalg.norm(o, axis=1)
        per_view.append(
            {
                "view": v.name,
                "max_px": float(nv.max()),
                "rms_px": float(np.sqrt(np.mean(nv**2))),
                "mean_px": o.mean(axis=0),
            }
        )
    section = {
        "model": bc.model,
        "mode": bc.mode,
        "iterations": int(iterations),
        "radius_mm": float(rad),
        "corrections": {"max_px": float(norms.max()), "rms_px": float(np.sqrt(np.mean(norms**2))), "per_view": per_view},
        "change_from_input": intrinsics_to_dict(bc.result.params - np.asarray(params_in)),
    }
    if bc.model == "centroid" and bc.n_samples:
        section["rim_samples"] = int(bc.n_samples)
    if len(bc.iterations) > 1:
        changes = []
        std = bc.result.std
        for k in range(1, len(bc.iterations)):
            prev, cur = bc.iterations[k - 1].result, bc.iterations[k].result
            d = cur.params - prev.params
            with np.errstate(invalid="ignore", divide="ignore"):
                in_sigma = np.where(np.isfinite(std) & (std > 0), np.abs(d) / std, np.nan)
            changes.append(
                {
                    "iteration": k + 1,
                    "intrinsics": intrinsics_to_dict(d),
                    "max_in_sigma": float(np.nanmax(in_sigma)) if np.any(np.isfinite(in_sigma)) else None,
                    "rms_px": float(cur.rms_px),
                    "max_correction_change_px": float(
                        np.max(np.abs(np.concatenate(bc.iterations[k].offsets) - np.concatenate(bc.iterations[k - 1].offsets)))
                    ),
                }
            )
        section["iteration_changes"] = changes
    return section

"""``heikkila fit-inverse``: step 4, fit the implicit inverse model a1…a8 (eqs 21–24)."""

from __future__ import annotations

import click

from heikkila_cli.cli.options import FiniteFloat, output_option, quiet_option

KIND = "heikkila/inverse-model"


def inverse_to_dict(fit, evaluation: dict, camera_input: dict, cam_raw: dict) -> dict:
    """The ``heikkila/inverse-model`` artefact mapping."""
    from heikkila_cli.artefacts import header, intrinsics_to_dict, sensor_to_config
    from heikkila_cli.model.inverse import COEFF_NAMES, COEFF_UNITS

    g = fit.grid
    out = header(KIND, [camera_input])
    out["camera"] = sensor_to_config(fit.model.sensor)
    out["intrinsics"] = intrinsics_to_dict(fit.model.params)
    if isinstance(cam_raw.get("units"), dict):
        out["units"] = cam_raw["units"]
    out["model"] = {
        "equations": "Heikkila & Silven 1997, eqs 21-22",
        "input": "distorted metric coordinates u' = (u - u0)/(Du*s_u), v' = (v - v0)/Dv (mm)",
        "output": "corrected metric coordinates (mm); corrected pixels u = Du*s_u*u~ + u0, v = Dv*v~ + v0",
    }
    out["a"] = [float(x) for x in fit.model.a]
    out["a_units"] = [COEFF_UNITS[n] for n in COEFF_NAMES]
    if fit.report.refine is not None:
        out["a_linear"] = [float(x) for x in fit.a_linear]
    out["grid"] = {
        "n_u": g.n_u,
        "n_v": g.n_v,
        "margin": g.margin,
        "cover": g.cover,
        "space": "corrected (undistorted) pixels, distorted with the camera model",
        "extent_px": {"u_min": g.extent_px[0], "u_max": g.extent_px[1],
                      "v_min": g.extent_px[2], "v_max": g.extent_px[3]},
        "points": g.n,
    }
    out["fit"] = fit.report.as_dict()
    out["residuals"] = evaluation
    return out


def load_inverse(path: str):
    """Read an inverse-model artefact → (InverseModel, raw mapping)."""
    import numpy as np

    from heikkila_cli.artefacts import Checker, intrinsics_from_dict, read_artefact, read_text, sensor_from_config
    from heikkila_cli.model.inverse import InverseModel, N_COEFFS

    text = read_text(path)
    data = read_artefact(path, KIND, text)
    c = Checker(str(path))
    sensor = sensor_from_config(c.get(data, "camera", "", dict), str(path), "camera")
    params = intrinsics_from_dict(c.get(data, "intrinsics", "", dict), str(path))
    a = c.vector(c.get(data, "a", ""), "a", N_COEFFS)
    return InverseModel(np.asarray(a, float), params, sensor), data


def load_extent(data: dict, path: str):
    """The corrected-pixel rectangle the tie points covered (grid.extent_px), or None for an
    artefact that does not record it."""
    from heikkila_cli.artefacts import Checker

    grid = data.get("grid")
    if not isinstance(grid, dict) or grid.get("extent_px") is None:
        return None
    c = Checker(str(path))
    ext = c.get(grid, "extent_px", "grid", dict)
    vals = tuple(c.number(c.get(ext, k, "grid.extent_px"), f"grid.extent_px.{k}")
                 for k in ("u_min", "u_max", "v_min", "v_max"))
    if not (vals[0] < vals[1] and vals[2] < vals[3]):
        c.fail("grid.extent_px", "empty rectangle")
    return vals


def check_same_camera(model, cam, inverse_path: str) -> None:
    """The inverse model must belong to the camera given (same intrinsics and sensor)."""
    import numpy as np

    from heikkila_cli.errors import InputError

    same = (np.allclose(model.params, cam.params, rtol=1e-12, atol=1e-15)
            and tuple(model.sensor.image_size) == tuple(cam.sensor.image_size)
            and np.allclose(model.sensor.sensor_size_mm, cam.sensor.sensor_size_mm, rtol=1e-12))
    if not same:
        raise InputError("inverse model was fitted for a different camera (intrinsics or sensor differ)",
                         inverse_path)


@click.command("fit-inverse")
@click.argument("camera", metavar="CAMERA")
@output_option
@click.option("--grid", "grid", type=click.IntRange(min=3, max=1000), default=40, show_default=True,
              help="Tie points along each axis (grid × grid).")
@click.option("--margin", type=FiniteFloat(min=0.0, max=1.0), default=0.1, show_default=True,
              help="Extension of the image area on each side, as a fraction of its width/height.")
@click.option("--cover", type=click.Choice(["image", "measured"]), default="image", show_default=True,
              help="'image': grid over the corrected image area + margin (the paper); 'measured': widened "
                   "to also cover the corrected image of the whole measured image (strong barrel distortion).")
@click.option("--refine", is_flag=True, help="Refine a1…a8 by nonlinear least squares on the true correction error.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the random evaluation points.")
@click.option("--random-points", "n_random", type=click.IntRange(min=1, max=10_000_000), default=2000,
              show_default=True, help="Random points for the evaluation.")
@quiet_option
def command(camera, output, grid, margin, cover, refine, seed, n_random, quiet):
    """Fit the implicit inverse model (eqs 21–22) of a camera: step 4.

    Tie points on a GRID × GRID grid over the image area extended by MARGIN on each
    side are laid out in the corrected (undistorted) plane and distorted with the camera
    model; eq 24 is solved by least squares (SVD, on column-scaled T).  The artefact
    records a1…a8, the grid, the conditioning of eq 24, and the correction error in
    pixels (max and RMS) over the tie points, over random corrected points in the image
    (the paper's experiment) and over random measured points in the image (truth by
    exact Newton undistortion).

    \b
    Examples:
      heikkila fit-inverse camera.json -o inverse.json
      heikkila fit-inverse camera.json -o inverse.yaml --grid 60 --refine
      heikkila undistort camera.json --inverse inverse.json --points pts.csv -o out.csv
    """
    from heikkila_cli.artefacts import input_record, load_camera, write_artefact
    from heikkila_cli.cli.options import check_files, stderr_console
    from heikkila_cli.errors import ComputationError
    from heikkila_cli.model.inverse import evaluate, fit_inverse, fold_inside_image

    check_files([camera], [(output, "-o")])
    cam = load_camera(camera)
    fold = fold_inside_image(cam.params, cam.sensor)
    if fold is not None:
        from heikkila_cli.model.inverse import pixel_scale

        su, _ = pixel_scale(cam.params, cam.sensor)
        raise ComputationError(
            f"the camera's radial distortion folds over inside the image (r = {fold[0]:.3g} mm, "
            f"{fold[0] * su:.0f} px from the principal point; the image reaches {fold[1] * su:.0f} px): "
            "no inverse model can represent it there. Check the calibration (k1, k2 of opposite "
            "signs fitted beyond the data? try calibrate --radial-terms 1, or views that reach the "
            "image corners); undistort --method exact works inside the fold", camera)
    try:
        fit = fit_inverse(cam.params, cam.sensor, grid, margin, refine=refine, cover=cover)
    except (ValueError, ArithmeticError) as exc:
        raise ComputationError(f"cannot fit the inverse model: {exc}", camera) from None
    ev = evaluate(fit.model, fit.grid, n_random=n_random, seed=seed)
    out = inverse_to_dict(fit, ev, input_record(camera), cam.raw)
    write_artefact(output, out)
    con = stderr_console(quiet)
    if con is not None:
        rp, rd, tp = ev["random_points"], ev["random_distorted_points"], ev["tie_points"]
        con.print(
            f"inverse model: tie points max {tp['max_px']:.2e} px rms {tp['rms_px']:.2e}; "
            f"{rp['n']} random points max {rp['max_px']:.2e} px rms {rp['rms_px']:.2e}; "
            f"measured-image points max {rd.get('max_px', float('nan')):.2e} px; "
            f"cond(T) {fit.report.condition_number:.3g} (scaled {fit.report.condition_number_scaled:.3g})"
        )

"""The inverse-model artefact (``heikkila/inverse-model``, step 4): building, reading and
checking it against its camera."""

from __future__ import annotations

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
    from heikkila_cli.artefacts import read_text

    return inverse_from_text(str(path), read_text(path))


def inverse_from_text(path: str, text: str):
    """An inverse-model artefact's text → (InverseModel, raw mapping)."""
    import numpy as np

    from heikkila_cli.artefacts import Checker, intrinsics_from_dict, read_artefact, sensor_from_config
    from heikkila_cli.model.inverse import InverseModel, N_COEFFS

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

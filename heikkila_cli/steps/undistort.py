"""Correcting measured points and whole images, as functions.

Points come out as *corrected pixels*: the pinhole pixels of eq 3 of the same camera,
u = D_u·s_u·ũ + u0, v = D_v·ṽ + v0, where (ũ, ṽ) = f·(x, y)/z is the undistorted metric
image point. They equal OpenCV's ``undistortPoints(..., P=K)`` with the exported camera
matrix K.
"""

from __future__ import annotations

from dataclasses import dataclass

from heikkila_cli.steps import Source
from heikkila_cli.steps.options import INTERPOLATION, UndistortOptions


def is_artefact_path(path: str) -> bool:
    return path.lower().endswith((".json", ".yaml", ".yml"))


@dataclass
class PointsResult:
    method: str
    n: int  # points read
    not_converged: int
    outside: int  # outside the region the inverse model was fitted on
    fitted_here: bool  # the inverse model was fitted on the fly
    artefact: dict | None = None  # observations in → observations out
    table: str | None = None  # a table in → the table with u and v replaced


def undistort_points(camera: Source, points: Source, opts: UndistortOptions = UndistortOptions(),
                     inverse: Source | None = None) -> PointsResult:
    """Correct the points of a u/v table or of an observations artefact."""
    import numpy as np

    from heikkila_cli.errors import InputError
    from heikkila_cli.model.inverse import fit_inverse, fitted_region_mask, undistort_pixels
    from heikkila_cli.pointtables import format_uv_table, read_uv_table

    cam = camera.camera()
    model = extent = None
    inputs = [camera.record()]
    if inverse is not None:
        from heikkila_cli.inverse_artefact import check_same_camera, inverse_from_text, load_extent

        model, inv_raw = inverse_from_text(inverse.path, inverse.text())
        extent = load_extent(inv_raw, inverse.path)
        check_same_camera(model, cam, inverse.path)
        inputs.append(inverse.record())
    method = opts.method or ("inverse" if model is not None else "exact")
    is_obs = is_artefact_path(points.path)
    if is_obs:
        obs = points.observations()
        if tuple(obs.sensor.image_size) != tuple(cam.sensor.image_size):
            raise InputError("observations were made with a different image size than the camera's", points.path)
        u = np.concatenate([vw.image[:, 0] for vw in obs.views]) if obs.views else np.zeros(0)
        v = np.concatenate([vw.image[:, 1] for vw in obs.views]) if obs.views else np.zeros(0)
    else:
        table = read_uv_table(points.path, points.text())
        u, v = table[5], table[6]
    fitted_here = False
    if method in ("inverse", "hybrid") and model is None:
        fit = fit_inverse(cam.params, cam.sensor)  # default grid, deterministic
        model, extent = fit.model, fit.grid.extent_px
        fitted_here = True
    from heikkila_cli.processes import default_jobs

    workers = min(default_jobs(opts.jobs), 8)
    uc, vc, ok, _ = undistort_pixels(u, v, cam.params, cam.sensor, method, model, tol_px=opts.tol, workers=workers)
    n_outside = 0
    if method == "inverse" and extent is not None and len(u):
        # eqs 21-22 extrapolate outside the tie points' region: no answer there, not a wrong one
        inside = fitted_region_mask(u, v, uc, vc, cam.params, cam.sensor, extent)
        outside = ok & ~inside
        n_outside = int(outside.sum())
        uc, vc = uc.copy(), vc.copy()
        uc[outside] = np.nan
        vc[outside] = np.nan
        ok = ok & inside
    result = PointsResult(method, len(u), int((~ok).sum()) - n_outside, n_outside, fitted_here)
    if not is_obs:
        result.table = format_uv_table(table[0], table[1], table[2], table[3], table[4], uc, vc)
        return result
    from heikkila_cli.artefacts import observations_to_dict

    k = 0
    for vw in obs.views:
        sl = slice(k, k + vw.n)
        k += vw.n
        good = ok[sl]
        if not good.all():
            vw.info = dict(vw.info)
            vw.info["undistort_failed_ids"] = [int(i) for i in vw.ids[~good]]
        vw.image = np.stack([uc[sl], vc[sl]], axis=1)[good]
        vw.ids, vw.object = vw.ids[good], vw.object[good]
        if vw.normal is not None:
            vw.normal = vw.normal[good]
        vw.extra = {key: arr[good] for key, arr in vw.extra.items()}
    obs.info = dict(obs.info)
    obs.info["undistorted"] = {
        "method": method,
        "coordinates": "corrected pixels: u = Du*s_u*u~ + u0, v = Dv*v~ + v0 (pinhole, eq 3)",
        "tolerance_px": opts.tol if method != "inverse" else None,
        "inverse_model": "fitted on the fly (default grid)" if fitted_here else (inverse.path if inverse else None),
        "not_converged": result.not_converged,
        "outside_fitted_region": n_outside,
    }
    obs.inputs = list(obs.inputs) + inputs + [points.record()]
    result.artefact = observations_to_dict(obs)
    return result


@dataclass
class ImageMaps:
    """What correcting images of one camera needs, computed once: cv2.remap's tables."""

    map_x: object
    map_y: object
    out_cam: object  # model.remap's output camera
    outline_not_invertible: int
    interpolation: int  # cv2 flag
    size: tuple[int, int]
    alpha: float | None
    f_mm: float  # the camera's focal length (the output camera matrix's scale)


def image_maps(cam, opts: UndistortOptions = UndistortOptions(), path: str | None = None) -> ImageMaps:
    """The tables of a camera artefact (``artefacts.CameraArtefact``; ``path`` for errors)."""
    import cv2

    from heikkila_cli.errors import ComputationError
    from heikkila_cli.model.camera import IDX
    from heikkila_cli.model.remap import new_camera, remap_tables, same_camera

    alpha = opts.alpha
    if alpha is None and opts.keep != "same":
        alpha = 1.0 if opts.keep == "all" else 0.0
    try:
        out_cam, n_bad = (same_camera(cam.params, cam.sensor), 0) if alpha is None else \
            new_camera(cam.params, cam.sensor, alpha)
    except ValueError as exc:
        raise ComputationError(f"cannot build the output camera: {exc}", path) from None
    map_x, map_y = remap_tables(cam.params, cam.sensor, out_cam)
    return ImageMaps(map_x, map_y, out_cam, n_bad, getattr(cv2, INTERPOLATION[opts.interpolation]),
                     tuple(cam.sensor.image_size), alpha, float(cam.params[IDX["f"]]))


def undistort_image(img, maps: ImageMaps, path: str):
    """One image (as decoded) corrected; InputError when its size is not the camera's."""
    import cv2

    from heikkila_cli.errors import InputError

    w, h = maps.size
    if img.shape[1] != w or img.shape[0] != h:
        raise InputError(f"image is {img.shape[1]}×{img.shape[0]}, the camera's is {w}×{h}", path)
    return cv2.remap(img, maps.map_x, maps.map_y, maps.interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def images_summary(camera: Source, maps: ImageMaps, opts: UndistortOptions, images: list[dict],
                   outputs: list[str]) -> dict:
    """The ``heikkila/summary`` artefact of an images run: the output camera and the files."""
    from heikkila_cli.artefacts import header

    out_cam = maps.out_cam
    out = header("heikkila/summary", [camera.record()])
    out["undistort"] = {
        "mode": "images",
        "interpolation": opts.interpolation,
        "keep": opts.keep if maps.alpha is None or opts.keep != "same" else None,
        "alpha": maps.alpha,
        "output_camera": {
            "image_size": list(out_cam.size),
            "camera_matrix": out_cam.camera_matrix(maps.f_mm),
            "pixels_per_mm": [out_cam.a_u, out_cam.a_v],
            "centre_px": [out_cam.c_u, out_cam.c_v],
            "distortion_coefficients": [0.0, 0.0, 0.0, 0.0, 0.0],
        },
        "outline_points_not_invertible": maps.outline_not_invertible,
        "images": [{"source": s, "output": o} for s, o in zip(images, outputs)],
    }
    return out

"""``heikkila synth``: render target images with known ground truth."""

from __future__ import annotations

import os

import click

from heikkila_cli.cli.options import FiniteFloat, default_jobs, jobs_option, progress_bar, quiet_option
from heikkila_cli.names import ARTEFACT_KEYS

_INTR_KEYS = ARTEFACT_KEYS


def _float_range(text: str, option: str, lo: float, hi: float) -> tuple[float, float]:
    """``"X"`` or ``"A:B"`` → (a, b) within [lo, hi]; bad values are usage errors (exit 2)."""
    import math

    parts = str(text).split(":")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (1, 2) or not all(math.isfinite(v) and lo <= v <= hi for v in vals):
        raise click.BadParameter(f"expected a number or MIN:MAX from {lo:g} to {hi:g}, got {text!r}",
                                 param_hint=option)
    a, b = vals[0], vals[-1]
    if a > b:
        raise click.BadParameter(f"MIN {a:g} is larger than MAX {b:g}", param_hint=option)
    return a, b


def _load_intrinsics(path: str, sensor) -> dict:
    """Intrinsics mapping from a YAML/JSON file: plain keys, ``intrinsics:`` or a camera artefact."""
    from heikkila_cli import artefacts
    from heikkila_cli.errors import InputError

    data = artefacts.load_data(path)
    if isinstance(data, dict) and data.get("kind") is not None:
        data = artefacts.read_artefact(path, "heikkila/camera")
        return dict(artefacts.intrinsics_to_dict(artefacts.camera_from_dict(data, path).params))
    if isinstance(data, dict) and isinstance(data.get("intrinsics"), dict):
        data = data["intrinsics"]
    if not isinstance(data, dict):
        raise InputError("intrinsics: expected a mapping with keys " + ", ".join(_INTR_KEYS), path)
    allowed = set(_INTR_KEYS) | {"name", "description"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in intrinsics (expected {', '.join(_INTR_KEYS)})", path)
    return {k: v for k, v in data.items() if k in _INTR_KEYS}


def _load_poses(path: str):
    """Poses from a camera artefact (extrinsics) or a list of {rvec, t} mappings."""
    from heikkila_cli import artefacts
    from heikkila_cli.errors import InputError

    data = artefacts.load_data(path)
    if isinstance(data, dict) and data.get("kind") is not None:
        cam = artefacts.camera_from_dict(artefacts.read_artefact(path, "heikkila/camera"), path)
        return list(cam.poses.values())
    if isinstance(data, dict) and "poses" in data:
        data = data["poses"]
    c = artefacts.Checker(path)
    if not isinstance(data, list) or not data:
        raise InputError("expected a non-empty list of poses {rvec: [..], t: [..]}", path)
    out = []
    for i, p in enumerate(data):
        rvec = c.vector(c.get(p, "rvec", f"poses[{i}]"), f"poses[{i}].rvec", 3)
        t = c.vector(c.get(p, "t", f"poses[{i}]"), f"poses[{i}].t", 3)
        out.append((rvec, t))
    return out


def _intrinsics_vector(sensor, camera_path, intr_path, overrides):
    import numpy as np

    from heikkila_cli import artefacts
    from heikkila_cli.errors import InputError

    vals: dict = {
        "s_u": 1.0,
        "f_mm": sensor.nominal_focal_mm,
        "u0": (sensor.width - 1) / 2.0,
        "v0": (sensor.height - 1) / 2.0,
        "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0,
    }
    src = camera_path
    if intr_path is not None:
        vals.update(_load_intrinsics(intr_path, sensor))
        src = intr_path
    for k, v in overrides.items():
        if v is not None:
            vals[k] = v
    if vals["f_mm"] is None:
        raise InputError("no nominal_focal_mm: give --f-mm or --intrinsics", camera_path)
    vec = artefacts.intrinsics_from_dict(vals, src)
    if not np.all(np.isfinite(vec)):
        raise InputError("intrinsics are not finite", src)
    return vec


@click.command(name="synth")
@click.option("--camera", "camera_path", required=True, metavar="CAMERA.yaml",
              help="Camera config (image_size, sensor_size_mm, nominal_focal_mm) or camera artefact.")
@click.option("--target", "target_path", required=True, metavar="TARGET.yaml", help="Target definition.")
@click.option("--intrinsics", "intr_path", metavar="FILE.yaml",
              help="Intrinsics: a mapping with s_u, f_mm, u0, v0, k1, k2, k3, p1, p2 (missing keys "
                   "take the defaults), or a heikkila/camera artefact.")
@click.option("--s-u", "s_u", type=FiniteFloat(), help="Aspect ratio s_u (default 1).")
@click.option("--f-mm", "f_mm", type=FiniteFloat(), help="Focal length in mm (default: nominal_focal_mm).")
@click.option("--u0", type=FiniteFloat(), help="Principal point u0 in pixels (default: image centre).")
@click.option("--v0", type=FiniteFloat(), help="Principal point v0 in pixels (default: image centre).")
@click.option("--k1", type=FiniteFloat(), help="Radial distortion k1 (mm⁻², default 0).")
@click.option("--k2", type=FiniteFloat(), help="Radial distortion k2 (mm⁻⁴, default 0).")
@click.option("--k3", type=FiniteFloat(), help="Radial distortion k3 (mm⁻⁶, default 0).")
@click.option("--p1", type=FiniteFloat(), help="Tangential distortion p1 (mm⁻¹, default 0).")
@click.option("--p2", type=FiniteFloat(), help="Tangential distortion p2 (mm⁻¹, default 0).")
@click.option("--poses", "poses_path", metavar="FILE",
              help="Use these poses instead of generated ones: a list of {rvec, t} or a camera artefact.")
@click.option("--views", type=click.IntRange(1, 10000), default=12, show_default=True,
              help="Number of generated views.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="Random seed for poses, illumination direction and noise.")
@click.option("--tilt-min", type=click.FloatRange(0, 85), default=0.0, show_default=True,
              help="Smallest tilt of the target to the optical axis (degrees).")
@click.option("--tilt-max", type=click.FloatRange(0, 85), default=None,
              help="Largest tilt (degrees); tilts are spread evenly between min and max. "
                   "Default 60 for a circle grid; 10 for a 3-D target, where the tilt is that of the "
                   "line of sight from the mean of the faces' outward normals.")
@click.option("--max-incidence", type=click.FloatRange(10, 89), default=75.0, show_default=True,
              help="3-D targets: every dot must face the camera, the angle between its outward normal "
                   "and its line of sight below this (degrees); poses that break it are redrawn.")
@click.option("--roll-max", type=click.FloatRange(0, 180), default=30.0, show_default=True,
              help="Largest in-plane rotation (degrees, either way).")
@click.option("--fill", default="0.7", show_default=True, metavar="F|MIN:MAX",
              help="Fraction of the image the target's projection spans (tighter axis), 0.05-0.98; "
                   "MIN:MAX spreads it over the views (varied dot sizes).")
@click.option("--blur", default="0.8", show_default=True, metavar="SIGMA|MIN:MAX",
              help="Gaussian optical blur σ in pixels (0: none); MIN:MAX spreads it over the views.")
@click.option("--blur-model", type=click.Choice(["optical", "discrete"]), default="optical", show_default=True,
              help="optical: PSF before pixel integration (exact, as a lens); discrete: "
                   "cv2.GaussianBlur of the pixel image.")
@click.option("--noise", type=click.FloatRange(0, 1000), default=2.0, show_default=True,
              help="Additive Gaussian noise σ in 8-bit grey levels.")
@click.option("--illumination", type=click.FloatRange(0, 1.9), default=0.0, show_default=True,
              help="Uneven illumination: relative gain change across the image (0.4: 0.8…1.2), "
                   "direction drawn per view.")
@click.option("--background", type=click.FloatRange(0, 255), default=None,
              help="Background grey level (8-bit units; default 200 dark-on-light, 40 light-on-dark).")
@click.option("--foreground", type=click.FloatRange(0, 255), default=None,
              help="Dot grey level (8-bit units; default 40 dark-on-light, 200 light-on-dark).")
@click.option("--bit-depth", type=click.Choice(["8", "16"]), default="8", show_default=True,
              help="PNG bit depth; 16-bit scales the grey levels by 257.")
@click.option("--supersample", type=click.IntRange(2, 64), default=8, show_default=True,
              help="Sub-cells per pixel side for pixels cut by a dot edge.")
@click.option("--board-warp", "board_warp", default=None, metavar="BX,BY",
              help="Bow the planar target (mm): Z = BX·(1 − x_n²) + BY·(1 − y_n²) over the board (see "
              "calibrate --board-warp); each dot moves onto the surface and takes its normal.")
@click.option("-o", "--output", "outdir", required=True, metavar="OUTDIR",
              help="Directory for view_NNN.png, view_NNN.truth.json and truth.json (created).")
@click.option("--force", is_flag=True, help="Overwrite the view_NNN.png and truth files of an earlier run in OUTDIR.")
@jobs_option
@quiet_option
def command(camera_path, target_path, intr_path, s_u, f_mm, u0, v0, k1, k2, k3, p1, p2, poses_path,
            views, seed, tilt_min, tilt_max, max_incidence, roll_max, fill, blur, blur_model, noise, illumination, background,
            foreground, bit_depth, supersample, board_warp, outdir, force, jobs, quiet):
    """Render images of a circle-grid or 3-D target with known ground truth.

    Poses are generated (tilts spread over --tilt-min…--tilt-max, the whole grid inside the
    image) unless --poses gives them. For a 3-D target (points-3d, multi-grid) the generated
    poses see every dot from its printed side (--max-incidence), and dots seen from behind
    in given poses are not drawn (their truth says "visible": false). Each pixel is the exact fraction of its area covered by
    the dots' images through the full camera model (lens distortion included), seen through
    a Gaussian optical blur applied before pixel integration (--blur-model optical); then
    uneven illumination, noise and quantisation. For every view the tool writes
    OUTDIR/view_NNN.png and OUTDIR/view_NNN.truth.json (kind heikkila/ground-truth: camera,
    intrinsics, pose, target, rendering options, and per dot its projected centre, the area
    centroid and area of its image, and whether it is wholly in frame), plus a summary
    OUTDIR/truth.json. The same arguments give byte-identical files.

    \b
    Examples:
      heikkila synth --camera configs/cameras/sony.yaml --target configs/targets/circles_11x8.yaml \\
          --intrinsics configs/synth/sony_table1.yaml --views 12 --seed 1 -o out/synth
      heikkila synth --camera cam.yaml --target configs/targets/acircles_4x11.yaml \\
          --k1 -2e-3 --blur 1.2 --noise 2 --illumination 0.4 --bit-depth 16 -o out/s16
      heikkila synth --camera cam.yaml --target configs/targets/circles_11x8.yaml --views 12 \\
          --tilt-max 60 --blur 0.5:1.5 --fill 0.3:0.9 --noise 2 -o out/varied
      heikkila synth --camera configs/cameras/sony.yaml --target configs/targets/cube3_8x8.yaml \\
          --intrinsics configs/synth/sony_table1.yaml --views 1 --fill 0.85 -o out/cube
    """
    import numpy as np

    from heikkila_cli import artefacts, synth, targets
    from heikkila_cli.errors import ComputationError, InputError

    # ---- validate every input before writing anything
    fill_lo, fill_hi = _float_range(fill, "--fill", 0.05, 0.98)
    blur_lo, blur_hi = _float_range(blur, "--blur", 0.0, 50.0)
    sensor = artefacts.load_camera_config(camera_path)
    target = targets.target_from_dict(artefacts.load_data(target_path), target_path)
    spatial = targets.is_3d(target)
    if tilt_max is None:
        tilt_max = max(10.0 if spatial else 60.0, tilt_min)
    params = _intrinsics_vector(sensor, camera_path, intr_path,
                                {"s_u": s_u, "f_mm": f_mm, "u0": u0, "v0": v0, "k1": k1, "k2": k2,
                                 "k3": k3, "p1": p1, "p2": p2})
    if tilt_min > tilt_max:
        raise InputError(f"--tilt-min {tilt_min} is larger than --tilt-max {tilt_max}")
    given_poses = _load_poses(poses_path) if poses_path else None
    warp = _parse_board_warp(board_warp, target, spatial)
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise InputError("exists and is not a directory", outdir)
    parent = os.path.dirname(os.path.abspath(outdir))
    if not os.path.isdir(parent):
        raise InputError("parent directory does not exist", outdir)

    inputs = [artefacts.input_record(camera_path), artefacts.input_record(target_path)]
    if intr_path:
        inputs.append(artefacts.input_record(intr_path))
    if poses_path:
        inputs.append(artefacts.input_record(poses_path))

    dots = _warped_dots(synth.dots_from_target(target), warp)
    rng = np.random.default_rng([seed, 0])
    n_views = views if given_poses is None else len(given_poses)
    # per-view fill and blur: evenly spread over the range, in an order drawn from the seed
    fills = rng.permutation(np.linspace(fill_lo, fill_hi, n_views))
    blurs = rng.permutation(np.linspace(blur_lo, blur_hi, n_views))
    if given_poses is None:
        try:
            if spatial:
                poses = synth.generate_poses_3d(sensor, params, dots, views, seed=int(rng.integers(2**63)),
                                                tilt_range_deg=(tilt_min, tilt_max), fill=list(fills),
                                                roll_range_deg=(-roll_max, roll_max),
                                                margin_px=max(8.0, 3 * blur_hi + 2),
                                                max_incidence_deg=max_incidence)
            else:
                poses = synth.generate_poses(sensor, params, dots, views, seed=int(rng.integers(2**63)),
                                             tilt_range_deg=(tilt_min, tilt_max), fill=list(fills),
                                             roll_range_deg=(-roll_max, roll_max),
                                             margin_px=max(8.0, 3 * blur_hi + 2))
        except synth.RenderError as exc:
            raise ComputationError(f"pose generation failed: {exc}") from None
    else:
        poses = given_poses
    angles = rng.uniform(0.0, 360.0, len(poses))

    # ---- nothing of an earlier run is overwritten without --force, no input ever
    n_out = len(poses)
    out_files = [os.path.join(outdir, f"view_{k:03d}{ext}") for k in range(n_out) for ext in (".png", ".truth.json")]
    out_files.append(os.path.join(outdir, "truth.json"))
    if os.path.isdir(outdir):  # (a new directory holds nothing to overwrite)
        artefacts.check_files([camera_path, target_path, intr_path, poses_path], out_files)
    if not force:
        existing = next((f for f in out_files if os.path.lexists(f)), None)
        if existing is not None:
            raise InputError("exists (an earlier synth run?); give --force to overwrite it", existing)

    # ---- render (in memory, in parallel when asked), then write in view order
    os.makedirs(outdir, exist_ok=True)
    jobs = min(default_jobs(jobs), len(poses))
    tasks = []
    for k, (rvec, t) in enumerate(poses):
        opts = synth.RenderOptions(blur_sigma=float(blurs[k]), noise_sigma=noise, illumination=illumination,
                                   illumination_angle_deg=float(angles[k]), bit_depth=int(bit_depth),
                                   polarity=target.polarity, background=background,
                                   foreground=foreground, supersample=supersample, blur_model=blur_model)
        tasks.append((k, np.asarray(rvec, float), np.asarray(t, float), params, sensor, target, opts, seed, warp))

    summary_views = []
    with progress_bar("synth", len(poses), quiet) as advance:
        if jobs > 1:
            from heikkila_cli.processes import process_pool

            with process_pool(jobs, initializer=_worker_init) as pool:
                results = pool.map(_render_task, tasks)
                for name, data, view in results:
                    summary_views.append(_write_view(outdir, name, data, view, inputs))
                    advance()
        else:
            for task in tasks:
                name, data, view = _render_task(task)
                summary_views.append(_write_view(outdir, name, data, view, inputs))
                advance()

    summary = artefacts.header("heikkila/ground-truth", inputs)
    summary["camera"] = artefacts.sensor_to_config(sensor)
    summary["intrinsics"] = artefacts.intrinsics_to_dict(params)
    summary["target"] = target.as_dict()
    summary["rendering"] = {"seed": seed, "blur_sigma_px": [blur_lo, blur_hi], "blur_model": blur_model,
                            "noise_sigma_grey": noise,
                            "illumination": illumination, "bit_depth": int(bit_depth),
                            "supersample": supersample, "tilt_range_deg": [tilt_min, tilt_max],
                            **({"max_incidence_deg": max_incidence} if spatial else {}),
                            "roll_max_deg": roll_max, "fill": [fill_lo, fill_hi],
                            "poses": "given" if given_poses is not None else "generated"}
    if warp is not None:
        summary["board_warp"] = {"b_mm": warp[0], "extent_mm": warp[1]}
    summary["views"] = summary_views
    artefacts.write_artefact(os.path.join(outdir, "truth.json"), summary)
    if not quiet:
        n_in = sum(v["stats"]["dots_in_frame"] for v in summary_views)
        click.echo(f"synth: wrote {len(summary_views)} views ({n_in} dots in frame) to {outdir}", err=True)


def _parse_board_warp(text, target, spatial):
    """--board-warp BX,BY → (b (2,), extent (4,)) or None."""
    import numpy as np

    from heikkila_cli.model import warp

    if text is None:
        return None
    parts = text.split(",")
    try:
        b = np.array([float(x) for x in parts])
    except ValueError:
        raise click.BadParameter(f"expected BX,BY in mm, got {text!r}", param_hint="--board-warp") from None
    if b.shape != (2,) or not np.all(np.isfinite(b)):
        raise click.BadParameter(f"expected two finite numbers BX,BY, got {text!r}", param_hint="--board-warp")
    if spatial:
        raise click.BadParameter("applies to planar targets only", param_hint="--board-warp")
    return b, warp.extent_of(target.object_points())


def _warped_dots(dots, warp):
    if warp is None:
        return dots
    from heikkila_cli import synth
    from heikkila_cli.model import warp as w

    b, extent = warp
    return synth.Dots(w.warped_points(dots.centres, b, extent), w.warped_normals(dots.centres, dots.normals, b, extent),
                      dots.radii, dots.ids, dots.one_sided)


def _worker_init():
    import cv2

    cv2.setNumThreads(1)  # one process per core already


def _render_task(task):
    """Render one view (in a worker process): returns (name, PNG bytes, truth mapping)."""
    import cv2

    from heikkila_cli import synth
    from heikkila_cli.errors import ComputationError

    k, rvec, t, params, sensor, target, opts, seed, warp = task
    dots = _warped_dots(synth.dots_from_target(target), warp)
    name = f"view_{k:03d}"
    try:
        res = synth.render_view(dots, rvec, t, params, sensor, opts, seed=[seed, 1, k])
    except synth.RenderError as exc:
        raise ComputationError(f"{name}: {exc}") from None
    ok, buf = cv2.imencode(".png", res.image)
    if not ok:
        raise ComputationError(f"{name}: PNG encoding failed")
    return name, buf.tobytes(), _view_truth(name, f"{name}.png", res, dots, sensor, params, target, opts)


def _write_view(outdir, name, data, view, inputs) -> dict:
    from heikkila_cli import artefacts

    artefacts.atomic_write_bytes(os.path.join(outdir, view["image"]), data)
    img_rec = artefacts.input_record(view["image"], artefacts.sha256_bytes(data))
    doc = artefacts.header("heikkila/ground-truth", [img_rec] + inputs)
    doc.update(view)
    artefacts.write_artefact(os.path.join(outdir, f"{name}.truth.json"), doc)
    return {"name": name, "image": img_rec, "truth": f"{name}.truth.json",
            "pose": view["pose"], "stats": view["stats"], "dots": view["dots"]}


def _view_truth(name, img_name, res, dots, sensor, params, target, opts) -> dict:
    import numpy as np

    from heikkila_cli import artefacts
    from heikkila_cli.model.rotation import euler_from_matrix, matrix_from_rvec

    tr = res.truth
    R = matrix_from_rvec(res.rvec)
    normal_cam = R @ dots.normals.mean(axis=0)
    tilt = float(np.degrees(np.arccos(min(1.0, abs(normal_cam[2]) / np.linalg.norm(normal_cam)))))
    pts = []
    for i in range(len(dots)):
        pts.append({
            "id": int(dots.ids[i]),
            "object": dots.centres[i],
            "normal": dots.normals[i],
            "radius_mm": float(dots.radii[i]),
            "projected_centre_px": tr.projected_centre_px[i],
            "undistorted_projected_centre_px": tr.undistorted_projected_centre_px[i],
            "centroid_px": tr.centroid_px[i],
            "pixel_centroid_px": tr.pixel_centroid_px[i],
            "area_px": float(tr.area_px[i]),
            "centroid_green_px": tr.centroid_green_px[i],
            "ellipse_centre_undistorted_px": tr.ellipse_centre_undistorted_px[i],
            "ellipse_centre_px": tr.ellipse_centre_px[i],
            "area_green_px": float(tr.area_green_px[i]),
            "bbox_px": tr.bbox[i],
            "in_frame": bool(tr.in_frame[i]),
        })
        if tr.visible is not None:
            pts[-1]["visible"] = bool(tr.visible[i])
    seen = np.ones(len(dots), bool) if tr.visible is None else tr.visible
    if not np.any(seen):
        seen = np.ones(len(dots), bool)  # nothing visible: the figures below are over all dots (NaN)
    diam = 2.0 * np.sqrt(tr.area_px[seen] / np.pi)
    bias = np.linalg.norm(tr.centroid_px[seen] - tr.projected_centre_px[seen], axis=1)
    return {
        "name": name,
        "image": img_name,
        "camera": artefacts.sensor_to_config(sensor),
        "intrinsics": artefacts.intrinsics_to_dict(params),
        "target": target.as_dict(),
        "pose": {"rvec": res.rvec, "t": res.t, "angles_deg": np.degrees(euler_from_matrix(R)),
                 "tilt_deg": tilt},
        "rendering": opts.as_dict(),
        "stats": {
            "dots_in_frame": int(tr.in_frame.sum()),
            "dot_diameter_px": [float(diam.min()), float(diam.max())],
            "max_centroid_minus_projection_px": float(bias.max()),
            "max_coverage_minus_green_px": float(np.abs(tr.centroid_px[seen] - tr.centroid_green_px[seen]).max()),
            **({"dots_visible": int(tr.visible.sum())} if tr.visible is not None else {}),
        },
        "dots": pts,
    }

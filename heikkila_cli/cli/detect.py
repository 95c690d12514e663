"""``heikkila detect``: images of a circle-grid target → observations (dot centres)."""

from __future__ import annotations

import glob
import os
import sys

import click

from heikkila_cli.cli.options import jobs_option, output_option, quiet_option

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def expand_inputs(args, stdin=None) -> list[str]:
    """Image paths from the arguments: files as given, directories (their image files,
    sorted), glob patterns (sorted matches) and ``-`` (one path per line on stdin)."""
    from heikkila_cli.errors import InputError

    out: list[str] = []
    for a in args:
        if a == "-":
            text = (stdin or sys.stdin).read()
            out.extend(line.strip() for line in text.splitlines() if line.strip())
        elif os.path.isdir(a):
            names = sorted(n for n in os.listdir(a) if n.lower().endswith(IMAGE_EXTENSIONS)
                           and os.path.isfile(os.path.join(a, n)))
            if not names:
                raise InputError("directory holds no PNG, JPEG, TIFF or BMP files", a)
            out.extend(os.path.join(a, n) for n in names)
        elif not os.path.exists(a) and glob.has_magic(a):
            matches = sorted(p for p in glob.glob(a) if os.path.isfile(p))
            if not matches:
                raise InputError("no files match this pattern", a)
            out.extend(matches)
        else:
            out.append(a)
    if not out:
        raise InputError("no images given")
    return out


def view_names(paths: list[str]) -> list[str]:
    """Unique view names: the file name without extension, numbered when repeated."""
    names, seen = [], {}
    for p in paths:
        stem = os.path.splitext(os.path.basename(p))[0] or "view"
        n = seen.get(stem, 0)
        seen[stem] = n + 1
        names.append(stem if n == 0 else f"{stem}_{n + 1}")
    return names


def process_image(path: str, target, image_size, debug_dir: str | None, name: str) -> dict:
    """Read, detect, and return plain data for one image (runs in a worker process)."""
    import cv2
    import numpy as np

    from heikkila_cli.artefacts import sha256_bytes

    out: dict = {"path": path, "name": name}
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        return {**out, "reason": "no such file"}
    except IsADirectoryError:
        return {**out, "reason": "is a directory"}
    except OSError as exc:
        return {**out, "reason": f"cannot read: {exc.strerror or exc}"}
    out["sha256"] = sha256_bytes(data)
    if not data:
        return {**out, "reason": "empty file"}
    # OpenCV's decoders print their own complaints about broken files; the reason goes into
    # the artefact instead
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        return {**out, "reason": "not a readable image (PNG, JPEG, TIFF or BMP), or truncated"}
    h, w = img.shape[:2]
    if image_size is not None and (w, h) != tuple(image_size):
        return {**out, "reason": f"image is {w} × {h} px, the camera config says {image_size[0]} × {image_size[1]}"}
    from heikkila_cli.detect import detect_target, to_grey

    try:
        det = detect_target(img, target)
    except ValueError as exc:
        return {**out, "reason": f"cannot use this image: {exc}"}
    except Exception as exc:  # a bug must not lose the other images' results
        if os.environ.get("HEIKKILA_DEBUG"):
            raise
        return {**out, "reason": f"detection failed (internal error {type(exc).__name__}: {exc})"}
    if debug_dir is not None:
        from heikkila_cli.detect.overlay import draw_overlay

        overlay = draw_overlay(to_grey(img), det, target)
        cv2.imwrite(os.path.join(debug_dir, f"{name}.detect.png"), overlay)
    out["n_candidates"] = det.n_candidates
    if not det.found:
        out["reason"] = det.reason
        return out
    out.update(ids=det.ids, centre=det.centre, ellipse=det.ellipse, area=det.area, contrast=det.contrast,
               quality=det.quality, blur=det.blur, dropped=det.dropped)
    return out


def _to_view(r: dict, target):
    import numpy as np

    from heikkila_cli.artefacts import View, failed_view

    source = {"path": os.path.normpath(r["path"]).replace(os.sep, "/"), "sha256": r.get("sha256")}
    if "ids" not in r:
        v = failed_view(r["name"], r["reason"], source)
        if "n_candidates" in r:
            v.info = {"dot_candidates": int(r["n_candidates"])}
        return v
    ids = np.asarray(r["ids"], int)
    info = {"dot_candidates": int(r["n_candidates"]), "dots_measured": int(len(ids)),
            "blur_px": float(np.median(r["blur"])) if len(ids) else None}
    if r["dropped"]:
        info["dropped"] = [{"id": int(i), "reason": why} for i, why in r["dropped"]]
    return View(
        name=r["name"],
        ids=ids,
        object=target.object_points()[ids],
        image=np.asarray(r["centre"], float),
        normal=target.normals()[ids],
        source=source,
        status="ok",
        extra={"ellipse": np.asarray(r["ellipse"]), "area_px": np.asarray(r["area"]),
               "contrast": np.asarray(r["contrast"]), "quality": np.asarray(r["quality"])},
        info=info,
    )


@click.command(name="detect")
@click.option("--target", "target_path", required=True, metavar="TARGET.yaml", help="Target definition.")
@click.option("--camera", "camera_path", required=True, metavar="CAMERA.yaml",
              help="Camera config (image_size, sensor_size_mm, nominal_focal_mm).")
@click.argument("images", nargs=-1, required=True, metavar="IMAGES...")
@output_option
@jobs_option
@click.option("--debug-dir", "debug_dir", default=None, metavar="DIR",
              help="Write overlay images (detections, ellipses, ids) to DIR (created).")
@quiet_option
def command(target_path, camera_path, images, output, jobs, debug_dir, quiet):
    """Find the dots of a circle-grid target in images and measure their centres.

    IMAGES are PNG, JPEG, TIFF or BMP files (8 or 16 bit, grey or colour), directories
    (their image files, sorted), glob patterns (quoted; matches sorted) or '-' (a list of
    paths on stdin, one per line). Views keep the order given.

    Each centre is the area centroid of the dot's image (grey-level centroid of the intensity
    deficit over a window that holds the whole blurred dot, background fitted locally), the
    quantity that step 3 (correct-bias) predicts. Point ids follow OpenCV's ordering
    (id = row·cols + col); the assignment is never mirrored. Per point the artefact also
    records ellipse [a, b, angle_deg] (px, deg), area_px, contrast (grey levels, 8-bit scale)
    and quality (predicted 1-σ centre error in px from the image noise). Images where the
    target is not found stay in the artefact with the reason; dots cut by the image border or
    by clutter are listed under the view's info.dropped. Exit 1 when no image has the target.

    \b
    Examples:
      heikkila detect --target configs/targets/circles_11x8.yaml \\
          --camera configs/cameras/sony.yaml images/*.png -o obs.json
      heikkila detect --target configs/targets/acircles_4x11.yaml --camera cam.yaml \\
          shots/ --jobs 2 --debug-dir debug/ -o obs.yaml
      find shots -name '*.tif' | sort | heikkila detect --target t.yaml --camera c.yaml - -o obs.json
    """
    from heikkila_cli import artefacts
    from heikkila_cli.cli.options import check_output_path, default_jobs, progress_bar, stderr_console
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.targets import target_from_dict

    check_output_path(output)
    target = target_from_dict(artefacts.load_data(target_path), target_path)
    sensor = artefacts.load_camera_config(camera_path)
    paths = expand_inputs(images)
    names = view_names(paths)
    if debug_dir is not None:
        if os.path.exists(debug_dir) and not os.path.isdir(debug_dir):
            raise InputError("exists and is not a directory", debug_dir)
        try:
            os.makedirs(debug_dir, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create: {exc.strerror or exc}", debug_dir) from None
    size = (int(sensor.image_size[0]), int(sensor.image_size[1]))
    n_jobs = min(default_jobs(jobs), len(paths))
    results = []
    with progress_bar("detect", len(paths), quiet) as advance:
        if n_jobs <= 1:
            for p, nm in zip(paths, names):
                results.append(process_image(p, target, size, debug_dir, nm))
                advance()
        else:
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=n_jobs) as pool:
                futs = [pool.submit(process_image, p, target, size, debug_dir, nm) for p, nm in zip(paths, names)]
                for f in futs:
                    results.append(f.result())
                    advance()
    views = [_to_view(r, target) for r in results]
    obs = artefacts.Observations(
        sensor=sensor,
        target=target.as_dict(),
        views=views,
        inputs=[artefacts.input_record(target_path), artefacts.input_record(camera_path)],
        info={"detector": "heikkila area-centroid", "images": len(views),
              "found": sum(1 for v in views if v.ok)},
    )
    artefacts.write_artefact(output, artefacts.observations_to_dict(obs))
    n_ok = sum(1 for v in views if v.ok)
    console = stderr_console(quiet)
    if console is not None:
        for v in views:
            if not v.ok:
                console.print(f"{v.source['path'] if v.source else v.name}: {v.reason}")
        console.print(f"detect: target found in {n_ok} of {len(views)} images → {output}")
    if n_ok == 0:
        failed = [f"{v.source['path'] if v.source else v.name}: {v.reason}" for v in views]
        more = f"; … {len(failed) - 3} more" if len(failed) > 3 else ""
        raise ComputationError(
            f"the target was found in none of the {len(views)} images ({'; '.join(failed[:3])}{more}); "
            f"the reasons are in {output}"
        )

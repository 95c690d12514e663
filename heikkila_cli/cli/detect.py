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
    """Unique view names: the file name without extension, numbered (_2, _3 …) when repeated,
    skipping numbers that another file's own name already takes. Deterministic: depends only
    on the list of paths."""
    stems = [os.path.splitext(os.path.basename(p))[0] or "view" for p in paths]
    taken = set(stems)
    names, used = [], set()
    for stem in stems:
        name, n = stem, 1
        while name in used or (n > 1 and name in taken):
            n += 1
            name = f"{stem}_{n}"
        used.add(name)
        names.append(name)
    return names


def parse_seed_options(items, target) -> dict:
    """``--seed ID:U,V`` options → {id: (u, v)}; bad values are usage errors (exit 2)."""
    import math

    out: dict = {}
    for item in items:
        ident, sep, pos = str(item).partition(":")
        parts = pos.split(",")
        try:
            sid = int(ident.strip())
            uv = tuple(float(p) for p in parts)
        except ValueError:
            sid, uv = None, ()
        if not sep or sid is None or len(uv) != 2 or not all(math.isfinite(x) for x in uv):
            raise click.BadParameter(f"expected ID:U,V (e.g. 17:412.5,230), got {item!r}", param_hint="--seed")
        if sid in out:
            raise click.BadParameter(f"id {sid} given twice", param_hint="--seed")
        out[sid] = uv
    return out


def load_seeds(path: str) -> dict:
    """A seeds file: mapping image file name → {id: [u, v]} (YAML or JSON)."""
    from heikkila_cli import artefacts
    from heikkila_cli.errors import InputError

    data = artefacts.load_data(path)
    c = artefacts.Checker(path)
    if not isinstance(data, dict) or not data:
        raise InputError("expected a mapping: image file name → {id: [u, v]}", path)
    out: dict = {}
    for name, entry in data.items():
        if not isinstance(name, str) or not name:
            raise InputError(f"{name!r}: expected an image file name as key", path)
        if not isinstance(entry, dict) or not entry:
            raise InputError(f"{name}: expected a mapping id → [u, v]", path)
        seeds = {}
        for k, uv in entry.items():
            sid = k if isinstance(k, int) and not isinstance(k, bool) else (
                int(k) if isinstance(k, str) and k.strip().lstrip("-").isdigit() else None)
            if sid is None:
                raise InputError(f"{name}: seed id {k!r} is not a whole number", path)
            if sid in seeds:
                raise InputError(f"{name}: seed id {sid} given twice", path)
            seeds[sid] = tuple(c.vector(uv, f"{name}.{k}", 2))
        out[name] = seeds
    return out


def check_seeds(seeds: dict, target, where: str, path: str | None) -> None:
    """At least 6 seeds, ids of the target, control points not coplanar (exit 2 otherwise)."""
    import numpy as np

    from heikkila_cli.errors import InputError
    from heikkila_cli.model.dlt import point_set_shape

    rows = {int(i): r for r, i in enumerate(target.ids())}
    bad = [s for s in seeds if s not in rows]
    if bad:
        raise InputError(f"{where}seed id {bad[0]} is not a point of the target", path)
    if len(seeds) < 6:
        raise InputError(f"{where}{len(seeds)} seeds; at least 6 are needed (the DLT)", path)
    X = np.asarray(target.object_points())[[rows[s] for s in seeds]]
    if point_set_shape(X).rank < 3:
        raise InputError(f"{where}the seeds' control points are coplanar; give seeds on at least two faces", path)


def match_seeds(seed_map: dict, paths: list[str], path: str) -> list:
    """Seeds per image (None where the file has none); a key must name exactly one image:
    its path as given, normalised, or its file name."""
    from heikkila_cli.errors import InputError

    out: list = [None] * len(paths)
    for key, seeds in seed_map.items():
        nk = os.path.normpath(key)
        hits = [i for i, p in enumerate(paths) if p == key or os.path.normpath(p) == nk]
        if not hits:
            hits = [i for i, p in enumerate(paths) if os.path.basename(p) == key]
        if not hits:
            raise InputError(f"seeds for {key!r} match none of the images", path)
        if len(hits) > 1:
            raise InputError(f"seeds for {key!r} match {len(hits)} images; give the path", path)
        if out[hits[0]] is not None:
            raise InputError(f"two entries give seeds for {paths[hits[0]]}", path)
        out[hits[0]] = seeds
    return out


def process_image(path: str, target, image_size, debug_dir: str | None, name: str, seeds: dict | None = None,
                  sensor=None, min_dots: int | None = None) -> dict:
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
        if getattr(target, "type", "") in ("points-3d", "multi-grid"):
            det = detect_target(img, target, seeds=seeds, sensor=sensor)
        else:
            det = detect_target(img, target, **({} if min_dots is None else {"min_dots": min_dots}))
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
    if det.info.get("partial"):
        out["partial"] = True
    elif det.info:
        out["identification"] = det.info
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
            if r.get("identification"):
                v.info["identification"] = r["identification"]
        return v
    ids = np.asarray(r["ids"], int)
    info = {"dot_candidates": int(r["n_candidates"]), "dots_measured": int(len(ids)),
            "blur_px": float(np.median(r["blur"])) if len(ids) else None}
    if r.get("identification"):
        info["identification"] = r["identification"]
    if r.get("partial"):
        info["partial"] = True  # the grid was not wholly in view: placed from its visible part
    if r["dropped"]:
        info["dropped"] = [{"id": int(i), "reason": why} for i, why in r["dropped"]]
    row_of = {int(i): k for k, i in enumerate(target.ids())}
    rows = np.array([row_of[int(i)] for i in ids], dtype=int)
    return View(
        name=r["name"],
        ids=ids,
        object=target.object_points()[rows],
        image=np.asarray(r["centre"], float),
        normal=target.normals()[rows],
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
@click.option("--seeds", "seeds_path", default=None, metavar="SEEDS.yaml",
              help="3-D targets: rough positions of ≥ 6 dots per image, a mapping image file name → "
                   "{id: [u, v]} (pixels).")
@click.option("--seed", "seed_items", multiple=True, metavar="ID:U,V",
              help="3-D targets, a single image: the rough position of dot ID (repeat ≥ 6 times).")
@click.option("--min-dots", "min_dots", type=click.IntRange(4, None), default=12, show_default=True,
              help="Circle grids: a view in which the grid is not wholly visible (cut by the frame, partly "
                   "hidden) counts when at least this many of its dots, on at least 3 rows and 3 columns, "
                   "are measured.")
@quiet_option
def command(target_path, camera_path, images, output, jobs, debug_dir, seeds_path, seed_items, min_dots, quiet):
    """Find the dots of a circle-grid or 3-D target in images and measure their centres.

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

    A circle grid need not be wholly in the image: a grid cut by the frame (or partly hidden)
    is identified when its visible part fits the target in one place only (info.partial:
    true); dots cut by the border are dropped. Marker dots (the target's markers: dots of
    another radius) fix that place and the grid's orientation; without a marker in view, a
    part that fits in several places is reported as ambiguous, never guessed. --min-dots sets
    how many measured dots such a view needs.

    3-D targets (type points-3d or multi-grid, e.g. configs/targets/cube3_8x8.yaml) calibrate
    a camera from a single view. Give ≥ 6 rough dot positions per image, read off an image
    viewer, with --seeds (several images) or --seed (one image), on at least two faces: detect
    estimates the projection from them (DLT), predicts every control point, takes the
    nearest dot, re-estimates with all of them and repeats until the assignment is stable,
    then verifies it with the full camera model of the camera config. A wrong seed fails the
    view with a reason that names it. Without seeds a multi-grid target is identified grid
    by grid (every face wholly visible; a target that looks the same after a rotation is
    reported as ambiguous). Per view, info.identification says how.

    \b
    Examples:
      heikkila detect --target configs/targets/circles_11x8.yaml \\
          --camera configs/cameras/sony.yaml images/*.png -o obs.json
      heikkila detect --target configs/targets/acircles_4x11.yaml --camera cam.yaml \\
          shots/ --jobs 2 --debug-dir debug/ -o obs.yaml
      find shots -name '*.tif' | sort | heikkila detect --target t.yaml --camera c.yaml - -o obs.json
      heikkila detect --target configs/targets/cube3_8x8.yaml --camera configs/cameras/sony.yaml \\
          cube.png --seed 9:141,301 --seed 30:294,423 --seed 70:532,212 --seed 100:500,379 \\
          --seed 140:413,177 --seed 180:268,141 -o obs_cube.json
      heikkila detect --target configs/targets/cube3_8x8.yaml --camera configs/cameras/sony.yaml \\
          cubes/ --seeds seeds.yaml -o obs_cubes.json       # seeds.yaml: {view_000.png: {9: [141, 301], ...}}
      heikkila detect --target configs/targets/cube3_8x8.yaml --camera configs/cameras/sony.yaml \\
          cube.png -o obs_cube.json                          # unseeded: grid by grid
    """
    from heikkila_cli import artefacts
    from heikkila_cli.cli.options import check_output_path, default_jobs, progress_bar, stderr_console
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.targets import target_from_dict

    check_output_path(output)
    target = target_from_dict(artefacts.load_data(target_path), target_path)
    sensor = artefacts.load_camera_config(camera_path)
    paths = expand_inputs(images)
    artefacts.check_regular_inputs(paths)
    artefacts.check_files([target_path, camera_path, seeds_path, *paths], [(output, "-o")])
    names = view_names(paths)
    from heikkila_cli.targets import is_3d

    per_image = [None] * len(paths)
    if seeds_path is not None and seed_items:
        raise InputError("give either --seeds FILE or --seed options, not both")
    if (seeds_path is not None or seed_items) and not is_3d(target):
        raise InputError("seeds apply to 3-D targets (points-3d, multi-grid); a circle grid is found without them",
                         seeds_path or target_path)
    if seed_items:
        if len(paths) != 1:
            raise InputError(f"--seed applies to a single image ({len(paths)} given); use --seeds FILE")
        per_image = [parse_seed_options(seed_items, target)]
        check_seeds(per_image[0], target, "--seed: ", None)
    elif seeds_path is not None:
        per_image = match_seeds(load_seeds(seeds_path), paths, seeds_path)
        for p, s in zip(paths, per_image):
            if s is not None:
                check_seeds(s, target, f"{os.path.basename(p)}: ", seeds_path)
    if getattr(target, "type", "") == "points-3d" and all(s is None for s in per_image):
        raise InputError("a points-3d target needs seeds: give --seeds FILE or --seed ID:U,V", target_path)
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
            for p, nm, sd in zip(paths, names, per_image):
                results.append(process_image(p, target, size, debug_dir, nm, sd, sensor, min_dots))
                advance()
        else:
            from heikkila_cli.processes import process_pool

            with process_pool(n_jobs) as pool:
                futs = [pool.submit(process_image, p, target, size, debug_dir, nm, sd, sensor, min_dots)
                        for p, nm, sd in zip(paths, names, per_image)]
                for f in futs:
                    results.append(f.result())
                    advance()
    views = [_to_view(r, target) for r in results]
    obs = artefacts.Observations(
        sensor=sensor,
        target=target.as_dict(),
        views=views,
        inputs=[artefacts.input_record(target_path), artefacts.input_record(camera_path)]
        + ([artefacts.input_record(seeds_path)] if seeds_path else []),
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

"""``heikkila undistort``: correct measured image points, or whole images.

Points mode output coordinates are *corrected pixels*: the pinhole pixels of eq 3 of the
same camera, u = D_u·s_u·ũ + u0, v = D_v·ṽ + v0, where (ũ, ṽ) = f·(x, y)/z is the
undistorted metric image point.  They equal OpenCV's ``undistortPoints(..., P=K)`` with
the exported camera matrix K.
"""

from __future__ import annotations

import os

import click

from heikkila_cli.cli.options import FiniteFloat, jobs_option, quiet_option

INTERPOLATION = {"linear": "INTER_LINEAR", "cubic": "INTER_CUBIC", "lanczos": "INTER_LANCZOS4"}


# ---------------------------------------------------------------------------- point tables


def _is_artefact_path(path: str) -> bool:
    return path.lower().endswith((".json", ".yaml", ".yml"))


def read_point_table(path: str):
    """A CSV/TSV/whitespace table with a header naming ``u`` and ``v`` columns.

    Returns (delimiter, header fields, columns: each column's fields as written, u index,
    v index, u, v).  Lines are split and numbers parsed a column at a time (C speed).
    """
    import numpy as np

    from heikkila_cli.artefacts import read_text
    from heikkila_cli.errors import InputError
    from heikkila_cli.numtext import no_gc, parse_floats

    text = read_text(path)
    fast = _read_fast(text)
    if fast is not None:
        return fast
    with no_gc():
        lines = text.splitlines()
        if "#" in text:
            lines = [ln for ln in lines if not ln.lstrip().startswith("#")]
        lines = [ln for ln in lines if ln and not ln.isspace()]
        if not lines:
            raise InputError("no header line (expected columns named u and v)", path)
        head = lines[0]
        delim = "\t" if "\t" in head else ("," if "," in head else None)
        strip = delim is not None and any(c in text for c in " \t\r\f\v" if c != delim)
        fields = [x.strip() for x in head.split(delim)] if delim else head.split()
        names = [f.lower() for f in fields]
        if "u" not in names or "v" not in names:
            raise InputError(f"header must name columns 'u' and 'v' (got {', '.join(fields)})", path)
        iu, iv = names.index("u"), names.index("v")
        rows = [ln.split(delim) for ln in lines[1:]]
        lens = list(map(len, rows))
        if rows and (min(lens) != len(fields) or max(lens) != len(fields)):
            k = next(k for k, m in enumerate(lens) if m != len(fields))
            raise InputError(f"line {k + 2}: {lens[k]} fields, header has {len(fields)}", path)
        columns = [list(c) for c in zip(*rows)] if rows else [[] for _ in fields]
        del rows
        if strip:
            columns = [[x.strip() for x in c] for c in columns]
    try:
        u, v = parse_floats(columns[iu]), parse_floats(columns[iv])
    except ValueError:  # name the first row that Python cannot read either
        for k, (x, y) in enumerate(zip(columns[iu], columns[iv])):
            try:
                float(x), float(y)
            except ValueError:
                raise InputError(f"line {k + 2}: u, v are not numbers ({x!r}, {y!r})", path) from None
        u, v = (np.array([float(x) for x in columns[i]]) for i in (iu, iv))
    bad = np.flatnonzero(~(np.isfinite(u) & np.isfinite(v)))
    if bad.size:
        raise InputError(f"line {bad[0] + 2}: u, v must be finite", path)
    return delim, fields, columns, iu, iv, u, v


def _read_fast(text: str):
    """:func:`read_point_table` for a plain CSV/TSV (one header line, then rows and nothing
    else), at C speed; None for anything else."""
    import numpy as np

    from heikkila_cli.numtext import fast_columns

    head, nl, rest = text.partition("\n")
    delim = "\t" if "\t" in head else ("," if "," in head else None)
    if delim is None or not nl or head != head.strip() or " " in head:
        return None
    fields = head.split(delim)
    names = [f.lower() for f in fields]
    if "u" not in names or "v" not in names:
        return None
    iu, iv = names.index("u"), names.index("v")
    body = rest.encode("utf-8")
    found = fast_columns(body, delim, len(fields), min(iu, iv), max(iu, iv))
    if found is None:
        return None
    rows, spans, a, b = found
    u, v = (a, b) if iu < iv else (b, a)
    if not (np.isfinite(u).all() and np.isfinite(v).all()):
        return None  # the general path names the row
    return delim, fields, _FastRows(body, rows, spans), iu, iv, u, v


class _FastRows:
    """A plain table's bytes and the spans of its rows and of its u and v fields."""

    def __init__(self, body, rows, spans):
        self.body, self.rows, self.spans = body, rows, spans


def format_point_table(delim, fields, columns, iu, iv, u, v) -> str:
    """The table again, with the u and v columns replaced (``%.15g``, nan where not converged)."""
    from heikkila_cli.numtext import fast_write, format_g15, no_gc

    sep = delim if delim else " "
    if isinstance(columns, _FastRows):
        a, b = (u, v) if iu < iv else (v, u)
        return sep.join(fields) + "\n" + fast_write(columns.body, columns.rows, columns.spans, a, b).decode("utf-8")
    cols = list(columns)
    cols[iu], cols[iv] = format_g15(u), format_g15(v)
    with no_gc():
        body = "\n".join(map(sep.join, zip(*cols)))
    return sep.join(fields) + "\n" + (body + "\n" if body else "")


# ---------------------------------------------------------------------------- command


@click.command("undistort")
@click.argument("camera", metavar="CAMERA")
@click.argument("image_files", nargs=-1, metavar="[IMAGES]...")
@click.option("--inverse", "inverse_path", metavar="INVERSE",
              help="Inverse-model artefact (fit-inverse) for --method inverse or hybrid.")
@click.option("--method", type=click.Choice(["inverse", "exact", "hybrid"]), default=None,
              help="Points: eqs 21–22 (default with --inverse), Newton on the forward model "
                   "(default without), or both (inverse start, then Newton).")
@click.option("--tol", "tol_px", type=FiniteFloat(min=1e-14, max=1.0), default=1e-10, show_default=True,
              help="Newton: bound on each point's error, pixels.")
@click.option("--points", "points_path", metavar="FILE",
              help="Points mode: CSV/TSV with a header naming u and v, or an observations artefact.")
@click.option("-o", "--output", metavar="FILE", help="Points mode: output file (same format); '-' is stdout.")
@click.option("--images", "images_flag", is_flag=True, help="Images mode: correct the IMAGES given after CAMERA.")
@click.option("--out-dir", metavar="DIR", help="Images mode: directory for the corrected images (same names).")
@click.option("--interpolation", type=click.Choice(list(INTERPOLATION)), default="linear", show_default=True)
@click.option("--keep", type=click.Choice(["same", "all", "valid"]), default="same", show_default=True,
              help="Images: 'same' = the camera's own pinhole pixels; 'all' = new camera matrix keeping every "
                   "measured pixel; 'valid' = keeping only valid pixels.")
@click.option("--alpha", type=FiniteFloat(0.0, 1.0), default=None,
              help="Images: like OpenCV's alpha, 0 = --keep valid … 1 = --keep all.")
@click.option("--summary", metavar="FILE", help="Images mode: write a summary artefact (new camera matrix, files).")
@jobs_option
@quiet_option
def command(camera, image_files, inverse_path, method, tol_px, points_path, output, images_flag, out_dir,
            interpolation, keep, alpha, summary, jobs, quiet):
    """Correct measured (distorted) points or whole images.

    Points mode writes corrected pixels: the pinhole pixels of the same camera,
    u = D_u·s_u·ũ + u0, v = D_v·ṽ + v0 (eq 3), with (ũ, ṽ) = f·(x, y)/z.  Exact and hybrid
    points that do not converge (beyond the model's fold) are written as nan (tables) or
    dropped and listed (observations), with a count on stderr.

    Images mode samples each output pixel through the forward model (one table per
    camera, cv2.remap), in parallel.

    \b
    Examples:
      heikkila undistort camera.json --inverse inverse.json --points pts.csv -o corrected.csv
      heikkila undistort camera.json --method exact --points obs.json -o obs-corrected.json
      heikkila undistort camera.json --images img/*.png --out-dir corrected/ --interpolation cubic
      heikkila undistort camera.json --images img/*.png --out-dir out/ --keep valid --summary out/k.json
    """
    from heikkila_cli.errors import InputError

    if images_flag or image_files:
        if points_path:
            raise InputError("give either --points or --images, not both")
        if not images_flag:
            raise InputError(f"unexpected argument {image_files[0]!r} (images need --images)")
        if not image_files:
            raise InputError("--images needs at least one image file")
        if not out_dir:
            raise InputError("--images needs --out-dir")
        if output:
            raise InputError("-o/--output is for points mode; images go to --out-dir")
        if alpha is not None and keep != "same":
            raise InputError("give --alpha or --keep, not both")
        _images(camera, image_files, out_dir, interpolation, keep, alpha, summary, jobs, quiet)
        return
    if not points_path:
        raise InputError("nothing to do: give --points FILE -o OUT, or --images IMAGES... --out-dir DIR")
    if not output:
        raise InputError("--points needs -o/--output")
    _points(camera, points_path, output, inverse_path, method, tol_px, jobs, quiet)


def _points(camera, points_path, output, inverse_path, method, tol_px, jobs, quiet):
    import numpy as np

    from heikkila_cli.artefacts import atomic_write_text, input_record, load_camera, load_observations
    from heikkila_cli.cli.options import check_files, stderr_console
    from heikkila_cli.errors import InputError
    from heikkila_cli.model.inverse import fit_inverse, fitted_region_mask, undistort_pixels

    check_files([camera, inverse_path, points_path], [(output, "-o")])
    cam = load_camera(camera)
    model = None
    extent = None
    inputs = [input_record(camera)]
    if inverse_path:
        from heikkila_cli.inverse_artefact import check_same_camera, load_inverse, load_extent

        model, inv_raw = load_inverse(inverse_path)
        extent = load_extent(inv_raw, inverse_path)
        check_same_camera(model, cam, inverse_path)
        inputs.append(input_record(inverse_path))
    if method is None:
        method = "inverse" if model is not None else "exact"
    is_obs = _is_artefact_path(points_path)
    if is_obs:
        obs = load_observations(points_path)
        if (tuple(obs.sensor.image_size) != tuple(cam.sensor.image_size)):
            raise InputError("observations were made with a different image size than the camera's", points_path)
        u = np.concatenate([vw.image[:, 0] for vw in obs.views]) if obs.views else np.zeros(0)
        v = np.concatenate([vw.image[:, 1] for vw in obs.views]) if obs.views else np.zeros(0)
    else:
        table = read_point_table(points_path)
        u, v = table[5], table[6]
    fitted_here = False
    if method in ("inverse", "hybrid") and model is None:
        fit = fit_inverse(cam.params, cam.sensor)  # default grid, deterministic
        model, extent = fit.model, fit.grid.extent_px
        fitted_here = True
    from heikkila_cli.cli.options import default_jobs

    uc, vc, ok, _ = undistort_pixels(u, v, cam.params, cam.sensor, method, model, tol_px=tol_px,
                                     workers=min(default_jobs(jobs), 8))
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
    n_bad = int((~ok).sum()) - n_outside
    if is_obs:
        from heikkila_cli.artefacts import observations_to_dict, write_artefact

        k = 0
        for vw in obs.views:
            m = vw.n
            sl = slice(k, k + m)
            k += m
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
            "tolerance_px": tol_px if method != "inverse" else None,
            "inverse_model": "fitted on the fly (default grid)" if fitted_here else (inverse_path or None),
            "not_converged": n_bad,
            "outside_fitted_region": n_outside,
        }
        obs.inputs = list(obs.inputs) + inputs + [input_record(points_path)]
        write_artefact(output, observations_to_dict(obs))
    else:
        atomic_write_text(output, format_point_table(table[0], table[1], table[2], table[3], table[4], uc, vc))
    con = stderr_console(quiet)
    if con is not None:
        msg = f"undistort: {len(u)} points, method {method}"
        if fitted_here:
            msg += " (inverse model fitted on the fly)"
        con.print(msg)
    if n_bad:
        click.echo(f"heikkila: warning: {n_bad} point(s) did not converge (beyond the model's fold?)"
                   f" and are {'dropped' if is_obs else 'nan'}", err=True)
    if n_outside:
        click.echo(f"heikkila: warning: {n_outside} point(s) lie outside the region the inverse model was fitted on"
                   f" and are {'dropped' if is_obs else 'nan'} (--method hybrid or exact corrects them)", err=True)


# ---------------------------------------------------------------------------- images


def _images(camera, image_files, out_dir, interpolation, keep, alpha, summary, jobs, quiet):
    import cv2

    from heikkila_cli.artefacts import commit_temporary, header, input_record, load_camera, temporary_name, unregister_temporary, write_artefact
    from heikkila_cli.cli.options import check_files, default_jobs, progress_bar
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.model.camera import IDX
    from heikkila_cli.model.remap import new_camera, remap_tables, same_camera

    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError("exists and is not a directory", out_dir)
    cam = load_camera(camera)
    outputs = []
    seen = set()
    for path in image_files:
        if not os.path.isfile(path):
            raise InputError("no such image file", path)
        dst = os.path.join(out_dir, os.path.basename(path))
        if dst in seen:
            raise InputError("two images have the same file name; outputs would collide", path)
        seen.add(dst)
        ext = os.path.splitext(path)[1].lower()
        if not ext or not cv2.haveImageWriter("x" + ext):
            raise InputError(f"cannot write images of type {ext or '(none)'!r}", path)
        outputs.append(dst)
    if not os.path.isdir(out_dir):
        try:  # like --debug-dir and report -o
            os.makedirs(out_dir, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create: {exc.strerror or exc}", out_dir) from None
    check_files([camera, *image_files], [*outputs, (summary, "--summary")])
    if alpha is None and keep != "same":
        alpha = 1.0 if keep == "all" else 0.0
    try:
        out_cam, n_bad = (same_camera(cam.params, cam.sensor), 0) if alpha is None else \
            new_camera(cam.params, cam.sensor, alpha)
    except ValueError as exc:
        raise ComputationError(f"cannot build the output camera: {exc}", camera) from None
    map_x, map_y = remap_tables(cam.params, cam.sensor, out_cam)  # once per camera
    flag = getattr(cv2, INTERPOLATION[interpolation])
    w, h = cam.sensor.image_size
    tmp_paths: list[str] = []

    def work(i):
        src, dst = image_files[i], outputs[i]
        img = cv2.imread(src, cv2.IMREAD_UNCHANGED)
        if img is None:
            return InputError("cannot read the image (not an image file or unsupported format)", src)
        if img.shape[1] != w or img.shape[0] != h:
            return InputError(f"image is {img.shape[1]}×{img.shape[0]}, the camera's is {w}×{h}", src)
        res = cv2.remap(img, map_x, map_y, flag, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        tmp = temporary_name(os.path.realpath(dst), keep_extension=True)
        if not cv2.imwrite(tmp, res):
            return InputError("cannot write the corrected image", dst)
        tmp_paths.append(tmp)
        return tmp

    from concurrent.futures import ThreadPoolExecutor

    results: list = [None] * len(image_files)
    try:
        with progress_bar("undistort", len(image_files), quiet) as advance:
            with ThreadPoolExecutor(max_workers=default_jobs(jobs)) as pool:
                for i, r in zip(range(len(image_files)), pool.map(work, range(len(image_files)))):
                    results[i] = r
                    advance()
        errors = [r for r in results if isinstance(r, Exception)]
        if errors:
            raise errors[0]
        for tmp, dst in zip(results, outputs):
            commit_temporary(tmp, dst)
        tmp_paths.clear()
    finally:
        for t in tmp_paths:
            unregister_temporary(t)
            try:
                os.unlink(t)
            except OSError:
                pass
    if summary:
        f = float(cam.params[IDX["f"]])
        out = header("heikkila/summary", [input_record(camera)])
        out["undistort"] = {
            "mode": "images",
            "interpolation": interpolation,
            "keep": keep if alpha is None or keep != "same" else None,
            "alpha": alpha,
            "output_camera": {
                "image_size": list(out_cam.size),
                "camera_matrix": out_cam.camera_matrix(f),
                "pixels_per_mm": [out_cam.a_u, out_cam.a_v],
                "centre_px": [out_cam.c_u, out_cam.c_v],
                "distortion_coefficients": [0.0, 0.0, 0.0, 0.0, 0.0],
            },
            "outline_points_not_invertible": n_bad,
            "images": [{"source": input_record(s), "output": o} for s, o in zip(image_files, outputs)],
        }
        write_artefact(summary, out)
    if not quiet:
        click.echo(f"undistort: {len(outputs)} image(s) → {out_dir}", err=True)

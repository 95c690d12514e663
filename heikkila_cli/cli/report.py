"""``heikkila report``: PNG figures and a one-page report.md for a run directory."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import click

from heikkila_cli import names
from heikkila_cli.cli.options import quiet_option, stderr_console

PLOTS_HINT = 'pip install ".[plots]" in the repository (see README)'
ARTEFACT_FILES = ("observations.json", "camera_lm.json", "camera.json")


@dataclass
class Run:
    """The artefacts found in a run directory (None where absent)."""

    path: str
    obs: object = None  # artefacts.Observations
    obs_corrected: object = None
    camera_lm: object = None  # artefacts.CameraArtefact
    camera: object = None
    inverse: object = None  # (InverseModel, raw mapping)
    summary: dict | None = None
    cross_validation: dict | None = None  # cross_validation.json (heikkila cross-validate)

    @property
    def final(self):
        return self.camera if self.camera is not None else self.camera_lm

    @property
    def final_name(self) -> str:
        return "camera.json" if self.camera is not None else "camera_lm.json"

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)


@dataclass
class Report:
    figures: list[tuple[str, str, bytes]] = field(default_factory=list)  # (file, caption, png)
    notes: list[str] = field(default_factory=list)
    numbers: dict = field(default_factory=dict)

    def skip(self, what: str, why: str) -> None:
        self.notes.append(f"{what}: skipped — {why}.")


@click.command(
    "report",
    epilog="""\b
Examples:
  heikkila run configs/demo.yaml && heikkila report runs/demo -o report/
  heikkila report runs/cube -o runs/cube/report
  heikkila report runs/batch -o report/     # a batch run: one sub-report per camera
""",
)
@click.argument("run_dir", metavar="DIR")
@click.option("-o", "--output", "out_dir", required=True, metavar="OUTDIR",
              help="Directory for the PNG figures and report.md (created if needed).")
@quiet_option
def command(run_dir, out_dir, quiet):
    """Figures and a one-page report.md for the artefacts of a `heikkila run` directory.

    Reads what DIR holds — observations.json, camera_lm.json (steps 1–2), camera.json
    (step 3), observations_corrected.json, inverse.json (step 4), summary.json — and draws:
    the residual vectors of every view over the image, the residual histograms in u and v
    (before and after step 3), the lens distortion field, the inverse model's correction
    error over the image against exact undistortion (the paper's Fig. 3) and its histograms
    for 2000 random points (Fig. 4), the step-3 correction at every control point, and the
    coverage of the image by control points. report.md links them with the parameters ± σ,
    the RMS before and after step 3, the inverse-model residuals and the views found.
    A figure whose artefacts are missing is skipped, with a note in report.md. Small
    vectors are drawn exaggerated; each figure states its factor. The same artefacts give
    byte-identical files.

    For a batch run (DIR holds summary.json and one sub-directory per camera) each camera
    gets its own sub-directory of OUTDIR, and OUTDIR/report.md links them.

    Needs matplotlib: pip install ".[plots]" (in the repository). Exit status: 0 success,
    2 bad input (DIR missing or holding no artefacts, a malformed artefact, no matplotlib).
    """
    from heikkila_cli.artefacts import atomic_write_bytes, atomic_write_text
    from heikkila_cli.errors import InputError

    jobs = _find_runs(run_dir)  # [(name, run dir, output sub-dir)]
    runs = [(name, load_run(d), sub) for name, d, sub in jobs]
    plots = _import_plots()
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError("exists and is not a directory", out_dir)
    outputs: list[tuple[str, bytes]] = []
    index = []
    for name, run, sub in runs:
        rep = build_report(run, plots)
        title = name or os.path.basename(os.path.normpath(run_dir)) or run_dir
        md = render_markdown(run, rep, title)
        for fname, _, png in rep.figures:
            outputs.append((os.path.join(sub, fname), png))
        outputs.append((os.path.join(sub, "report.md"), md.encode("utf-8")))
        index.append((name, sub, run, rep))
    if len(runs) > 1 or (runs and runs[0][2]):
        outputs.append(("report.md", render_index(run_dir, index).encode("utf-8")))
    from heikkila_cli.artefacts import check_path_name, file_identity

    # no figure or report.md may replace one of the artefacts it was drawn from
    sources = {file_identity(os.path.join(d, f)): os.path.join(d, f)
               for _, d, _ in jobs for f in (*ARTEFACT_FILES, "summary.json") if os.path.isfile(os.path.join(d, f))}
    for rel, _ in outputs:
        path = check_path_name(os.path.join(out_dir, rel))
        src = sources.get(file_identity(path))
        if src is not None:
            raise InputError(f"output would overwrite the input {src} (the same file)", path)
    for rel, data in outputs:
        path = os.path.join(out_dir, rel)
        try:
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create directory: {exc.strerror or exc}", os.path.dirname(path)) from None
        if rel.endswith(".md"):
            atomic_write_text(path, data.decode("utf-8"))
        else:
            atomic_write_bytes(path, data)
    con = stderr_console(quiet)
    if con is not None:
        n_fig = sum(len(r.figures) for *_, r in index)
        n_skip = sum(len(r.notes) for *_, r in index)
        con.print(f"report: {n_fig} figures and report.md in {out_dir}"
                  + (f" ({n_skip} notes: see report.md)" if n_skip else ""))


# ---------------------------------------------------------------------------- loading


def _has_artefacts(d: str) -> bool:
    return any(os.path.isfile(os.path.join(d, f)) for f in ARTEFACT_FILES)


def _find_runs(run_dir: str) -> list[tuple[str, str, str]]:
    """One (name, directory, output sub-directory) per camera of DIR."""
    from heikkila_cli.artefacts import load_data
    from heikkila_cli.errors import InputError

    if not os.path.exists(run_dir):
        raise InputError("no such directory", run_dir)
    if not os.path.isdir(run_dir):
        raise InputError("not a directory (expected the output directory of `heikkila run`)", run_dir)
    if _has_artefacts(run_dir):
        return [("", run_dir, "")]
    summ = os.path.join(run_dir, "summary.json")
    if os.path.isfile(summ):
        data = load_data(summ)
        cams = data.get("cameras") if isinstance(data, dict) else None
        names = [c.get("name") for c in cams or [] if isinstance(c, dict)]
        found = [(n, os.path.join(run_dir, n), n) for n in names
                 if isinstance(n, str) and n and "/" not in n and _has_artefacts(os.path.join(run_dir, n))]
        if found:
            return found
    raise InputError(f"no heikkila artefacts here (expected {', '.join(ARTEFACT_FILES)}, "
                     "or a batch run's summary.json with camera sub-directories)", run_dir)


def load_run(d: str) -> Run:
    """Load every artefact present in ``d`` (malformed ones are input errors)."""
    from heikkila_cli.artefacts import load_camera, load_data, load_observations

    run = Run(d)

    def present(name):
        return os.path.isfile(run.file(name))

    if present("observations.json"):
        run.obs = load_observations(run.file("observations.json"))
    if present("observations_corrected.json"):
        run.obs_corrected = load_observations(run.file("observations_corrected.json"))
    if present("camera_lm.json"):
        run.camera_lm = load_camera(run.file("camera_lm.json"))
    if present("camera.json"):
        run.camera = load_camera(run.file("camera.json"))
    if present("inverse.json"):
        from heikkila_cli.inverse_artefact import load_inverse

        run.inverse = load_inverse(run.file("inverse.json"))
    if present("summary.json"):
        s = load_data(run.file("summary.json"))
        run.summary = s if isinstance(s, dict) else None
    if present("cross_validation.json"):
        from heikkila_cli.artefacts import read_artefact, read_text

        p = run.file("cross_validation.json")
        run.cross_validation = read_artefact(p, "heikkila/cross-validation", read_text(p))
    return run


def _import_plots():
    from heikkila_cli.errors import InputError

    try:
        from heikkila_cli import report_plots
    except ImportError as exc:
        missing = getattr(exc, "name", None) or "matplotlib"
        if not str(missing).startswith("matplotlib"):
            raise
        raise InputError(f"report needs matplotlib, which is not installed: {PLOTS_HINT}") from None
    return report_plots


# ---------------------------------------------------------------------------- figures


def build_report(run: Run, plots) -> Report:
    """All figures and key numbers for one run directory."""
    import numpy as np

    from heikkila_cli import report_data as rd

    rep = Report()
    final = run.final
    sensor = final.sensor if final is not None else (run.obs.sensor if run.obs is not None else None)
    rep.numbers["sensor"] = sensor

    # views found
    if run.obs is not None:
        views = run.obs.views
        rep.numbers["views"] = {
            "found": sum(1 for v in views if v.ok),
            "total": len(views),
            "points": sum(v.n for v in views if v.ok),
            "failed": [(v.name, v.reason or v.status) for v in views if not v.ok],
        }

    # residual vectors and histograms
    if final is None:
        rep.skip("residual vectors and histograms", "no camera.json or camera_lm.json")
    else:
        pts = (final.raw.get("residuals") or {}).get("points")
        if not pts:
            rep.skip("residual vectors and histograms", f"{run.final_name} records no per-point residuals")
        else:
            from heikkila_cli.artefacts import point_records

            res_final = np.array([p["residual"] for p in point_records(pts)], float)
            before = None
            if run.camera is not None and run.camera_lm is not None:
                bp = (run.camera_lm.raw.get("residuals") or {}).get("points")
                before = np.array([p["residual"] for p in point_records(bp)], float) if bp else None
            labels = ("after step 3", "before (steps 1–2)") if before is not None else (run.final_name, "")
            rep.figures.append(("residual_histograms.png",
                                f"Residuals (observed − model) in u and v of {len(res_final)} points ({run.final_name})"
                                + ("; outline: before step 3 (camera_lm.json)" if before is not None else "")
                                + " — the paper's Fig. 4 layout.",
                                plots.histograms_uv(res_final, f"calibration residuals ({run.final_name})",
                                                    "residual", before, labels)))
            obs_for = run.obs_corrected if (run.camera is not None and run.obs_corrected is not None) else run.obs
            if obs_for is None:
                rep.skip("residual vectors", "no observations.json (point positions)")
            else:
                vv = rd.residual_vectors(pts, obs_for.good_views)
                if not vv:
                    rep.skip("residual vectors", "no residual matches a view of the observations")
                else:
                    lengths = np.concatenate([np.hypot(v.vectors[:, 0], v.vectors[:, 1]) for v in vv])
                    scale = rd.nice_scale(lengths, 0.05 * sensor.width)
                    pages = plots.view_vectors(vv, sensor, scale, f"residuals ({run.final_name})")
                    for k, png in enumerate(pages):
                        name = "residual_vectors.png" if k == 0 else f"residual_vectors_{k + 1}.png"
                        rep.figures.append((name, f"Residual vectors (observed − model) per view, drawn ×{scale:g}"
                                            + (f" (page {k + 1})" if len(pages) > 1 else "") + ".", png))
                    rep.numbers["residual_scale"] = scale

    # distortion field
    if final is None:
        rep.skip("distortion field", "no camera artefact")
    else:
        n_u, n_v = rd.grid_shape(sensor, 17)
        coarse = rd.distortion_field(final.params, sensor, n_u, n_v)
        fine = rd.distortion_field(final.params, sensor, *rd.grid_shape(sensor, 97))
        spacing = (sensor.width - 1.0) / (n_u - 1)
        scale = rd.nice_scale([float(np.max(coarse.magnitude))], 0.9 * spacing)
        rep.numbers["distortion"] = {"max_px": float(np.max(fine.magnitude)), "scale": scale}
        rep.figures.append(("distortion.png",
                            f"Lens distortion of {run.final_name} (eqs 4–6: distorted − undistorted pixels) on a "
                            f"{n_u}×{n_v} grid, vectors ×{scale:g}; contours of its magnitude.",
                            plots.distortion(coarse, fine, sensor, scale, (final.params[2], final.params[3]))))

    # inverse model: Fig. 3 and Fig. 4
    if run.inverse is None:
        rep.skip("inverse-model figures (Fig. 3, Fig. 4)", "no inverse.json (run fit-inverse)")
    else:
        model, raw = run.inverse
        if final is not None and not (np.allclose(model.params, final.params, rtol=1e-12, atol=1e-15)):
            rep.notes.append(f"inverse.json was fitted for other intrinsics than {run.final_name} (stale?); "
                             "its figures use the intrinsics it records.")
        n_u, n_v = rd.grid_shape(model.sensor, 97)
        grid = rd.inverse_residual_grid(model, n_u, n_v)
        errs = rd.inverse_random_errors(model, 2000, 0)
        stored = raw.get("residuals") or {}
        rep.numbers["inverse"] = {
            "grid": {"n_u": n_u, "n_v": n_v, "max_px": grid.max_px, "rms_px": grid.rms_px,
                     "not_converged": int(np.count_nonzero(~grid.converged))},
            "random": {"max_px": float(np.max(np.hypot(errs[:, 0], errs[:, 1]))),
                       "rms_px": float(np.sqrt(np.mean(np.sum(errs**2, axis=1))))},
            "stored": stored,
            "tie_grid": raw.get("grid") or {},
        }
        rep.figures.append(("inverse_residual.png",
                            f"Correction error of the inverse model (eqs 21–22) against exact undistortion over a "
                            f"{n_u}×{n_v} grid of measured pixels — the paper's Fig. 3.",
                            plots.inverse_residual(grid, model.sensor, stored.get("tie_points"))))
        rep.figures.append(("inverse_histograms.png",
                            "Error of the inverse model for 2000 random points in the image (seed 0: corrected, "
                            "distorted, corrected again) in u and v — the paper's Fig. 4.",
                            plots.histograms_uv(errs, "inverse model: 2000 random points", "correction error",
                                                labels=("eqs 21–22", ""))))

    # step-3 correction field
    if run.camera is None:
        rep.skip("step-3 correction field", "no camera.json (correct-bias did not run)")
    else:
        bias = run.camera.raw.get("bias") if isinstance(run.camera.raw.get("bias"), dict) else None
        vv, how = [], ""
        if run.obs is not None and run.obs_corrected is not None:
            vv = rd.bias_from_observations(run.obs.good_views, run.obs_corrected.good_views)
            how = "observations.json − observations_corrected.json"
        elif run.obs is not None and bias is not None:
            vv, how = _recompute_bias(run, bias, rd)
        if not vv:
            rep.skip("step-3 correction field", "needs observations.json and observations_corrected.json "
                     "(or camera.json's bias section and observations with normals)")
        else:
            lengths = np.concatenate([np.hypot(v.vectors[:, 0], v.vectors[:, 1]) for v in vv])
            scale = rd.nice_scale(lengths, 0.05 * sensor.width)
            pages = plots.view_vectors(vv, sensor, scale, "step 3", what="correction Δ")
            for k, png in enumerate(pages):
                name = "bias_field.png" if k == 0 else f"bias_field_{k + 1}.png"
                rep.figures.append((name, f"Step-3 corrections Δ (measured centre − projected dot centre, {how}) "
                                    f"at the control points, drawn ×{scale:g}"
                                    + (f" (page {k + 1})" if len(pages) > 1 else "") + ".", png))
            rep.numbers["bias_field"] = {"max_px": float(lengths.max()),
                                         "rms_px": float(np.sqrt(np.mean(lengths**2))), "from": how}
        if bias is not None:
            rep.numbers["bias"] = bias

    # cross-validation: projection difference between the halves' models
    cv = run.cross_validation
    if cv and cv.get("splits"):
        worst = max(cv["splits"], key=lambda x: x.get("projection_rms_px") or 0.0)
        proj = cv.get("projection") or {}
        if proj.get("grid_u") and worst.get("projection_grid_px"):
            rep.figures.append(("cross_validation.png",
                                f"Projection difference between the models of two disjoint halves of the views "
                                f"(split {worst['name']}, the largest of {len(cv['splits'])}): rays of half A's model "
                                "through a grid of pixels projected with half B's, after the best-fit rotation.",
                                plots.projection_difference(
                                    proj["grid_u"], proj["grid_v"], worst["projection_grid_px"], sensor,
                                    f"cross-validation, split {worst['name']}: RMS {worst['projection_rms_px']:.3g} px, "
                                    f"max {worst['projection_max_px']:.3g} px")))

    # coverage
    if run.obs is None or not run.obs.good_views:
        rep.skip("coverage", "no observations.json with points")
    else:
        views = [(v.name, v.image) for v in run.obs.good_views]
        cov = rd.coverage(np.concatenate([p for _, p in views]), run.obs.sensor)
        rep.numbers["coverage"] = cov
        rep.figures.append(("coverage.png",
                            f"Control points of all views over the image ({cov.n_points} points); grey: cells of "
                            f"the {cov.counts.shape[1]}×{cov.counts.shape[0]} division that no point falls in.",
                            plots.coverage(views, run.obs.sensor, cov)))
    return rep


def _recompute_bias(run: Run, bias: dict, rd):
    """Step-3 offsets from the model when observations_corrected.json is absent."""
    model, radius = bias.get("model"), bias.get("radius_mm")
    if model not in names.BIAS_MODELS or not isinstance(radius, (int, float)):
        return [], ""
    # recursive with one cycle evaluates Δ with the step-2 camera; otherwise the final one is closest
    src = run.camera_lm if (bias.get("mode") == "recursive" and bias.get("iterations") == 1
                            and run.camera_lm is not None) else run.camera
    views = [v for v in run.obs.good_views if v.normal is not None and v.name in src.poses]
    if not views:
        return [], ""
    try:
        vv = rd.bias_from_model(model, views, [src.poses[v.name] for v in views], float(radius), src.params,
                                src.sensor)
    except ValueError:
        return [], ""
    name = "camera_lm.json" if src is run.camera_lm else "camera.json"
    return vv, f"recomputed with the {model} model and {name}"


# ---------------------------------------------------------------------------- report.md


_UNITS = {"s_u": "", "f_mm": "mm", "u0": "px", "v0": "px", "k1": "mm⁻²", "k2": "mm⁻⁴", "k3": "mm⁻⁶",
          "p1": "mm⁻¹", "p2": "mm⁻¹"}


def fmt_pm(value, sigma) -> str:
    """A value with its σ, to the σ's precision (σ with two significant digits)."""
    import math

    if value is None:
        return "—"
    v = float(value)
    if sigma is None or not isinstance(sigma, (int, float)) or not sigma > 0:
        return f"{v:.10g}"
    s = float(sigma)
    es = math.floor(math.log10(s))
    if v != 0 and abs(v) < 1e-2:
        ev = math.floor(math.log10(abs(v)))
        digits = max(1, ev - es + 1)
        return f"{v:.{digits}e} ± {s:.1e}"
    decimals = max(0, 1 - es)
    return f"{v:.{decimals}f} ± {s:.{decimals}f}"


def fmt_plain(value) -> str:
    """A value without σ: shortest round-trip digits, in e-notation below 0.01 as fmt_pm."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return "—"
    import numpy as np

    v = float(value)
    if v != 0 and abs(v) < 1e-2:
        return np.format_float_scientific(v, trim="-", exp_digits=2)
    return np.format_float_positional(v, trim="-")


def _g(x, spec=".3g") -> str:
    return "—" if not isinstance(x, (int, float)) or isinstance(x, bool) else format(float(x), spec)


def _truth_for(run: Run) -> dict | None:
    s = run.summary
    if not s:
        return None
    cams = [c for c in s.get("cameras") or [] if isinstance(c, dict)]
    here = os.path.realpath(run.path)
    for c in cams:
        if isinstance(c.get("out_dir"), str) and os.path.realpath(c["out_dir"]) == here:
            return c
    return cams[0] if len(cams) == 1 else None


def render_markdown(run: Run, rep: Report, title: str) -> str:
    """The one-page report: key numbers, then the figures with captions, then notes."""
    L: list[str] = [f"# heikkila report: {title}", ""]
    sensor = rep.numbers.get("sensor")
    facts = [f"run directory `{run.path}`"]
    if sensor is not None:
        if list(sensor.sensor_size_mm) == [float(sensor.width), float(sensor.height)]:
            facts.append(f"camera {sensor.name or '(unnamed)'}: {sensor.width}×{sensor.height} px, chip size unknown "
                         "(D_u = D_v = 1: f in px, k1, k2 in px⁻², px⁻⁴, p1, p2 in px⁻¹)")
        else:
            facts.append(f"camera {sensor.name or '(unnamed)'}: {sensor.width}×{sensor.height} px, chip "
                         f"{sensor.sensor_size_mm[0]:g}×{sensor.sensor_size_mm[1]:g} mm")
    L += ["; ".join(facts) + ".", ""]
    L += _status_lines(run)
    views = rep.numbers.get("views")
    if views:
        line = f"**Views found:** {views['found']} of {views['total']} ({views['points']} control points)"
        if views["failed"]:
            shown = ", ".join(f"{n} ({r})" for n, r in views["failed"][:5])
            line += f"; failed: {shown}" + (" …" if len(views["failed"]) > 5 else "")
        L += [line + ".", ""]
    cov = rep.numbers.get("coverage")
    if cov is not None:
        n_v, n_u = cov.counts.shape
        L += [f"**Coverage:** {100 * cov.fraction:.0f} % of the {n_u}×{n_v} image cells hold a control point; "
              f"their convex hull covers {100 * cov.hull_fraction:.0f} % of the image.", ""]

    # parameters
    cams = [(n, c) for n, c in (("steps 1–2 (camera_lm.json)", run.camera_lm), ("step 3 (camera.json)", run.camera))
            if c is not None]
    if cams:
        truth_entry = _truth_for(run)
        truth = ((truth_entry or {}).get("truth") or {}).get("intrinsics") if truth_entry else None
        head = "| parameter | " + " | ".join(f"{n} ± σ" for n, _ in cams) + (" | truth |" if truth else " |") + " unit |"
        L += ["## Parameters", "", head, "|---" * (len(cams) + 2 + (1 if truth else 0)) + "|"]
        fixed_all = [set(c.raw.get("fixed") or []) for _, c in cams]
        from heikkila_cli.quality import units

        unit = units(cams[-1][1].raw.get("camera"))
        for key in _UNITS:
            vals = [c.raw.get("intrinsics", {}).get(key) for _, c in cams]
            if key == "k3" and all(not v for v in vals):
                continue
            cells = []
            for (_, c), fx, v in zip(cams, fixed_all, vals):
                cells.append(f"{_g(v, '.10g')} (fixed)" if key in fx else fmt_pm(v, (c.raw.get("std") or {}).get(key)))
            row = f"| {key} | " + " | ".join(cells)
            if truth:
                row += f" | {fmt_plain(truth.get(key))}"
            L.append(row + f" | {unit[key]} |")
        L.append("")
        rows = []
        for n, c in cams:
            r = c.raw.get("residuals") or {}
            sd = r.get("std_px") or [None, None]
            rows.append(f"| {n} | {_g(r.get('rms_px'), '.4f')} | {_g(sd[0], '.4f')} | {_g(sd[1], '.4f')} | "
                        f"{_g(r.get('max_px'), '.4f')} | {r.get('n_points', '—')} |")
        L += ["**Residuals** (observed − model; RMS = √mean |r|², as cv2.calibrateCamera):", "",
              "| camera | RMS px | σ u px | σ v px | max px | points |", "|---|---|---|---|---|---|", *rows, ""]
        if truth_entry and truth_entry.get("errors"):
            e = truth_entry["errors"]
            L += [f"Against the ground truth (summary.json): f {100 * e.get('f_rel', float('nan')):+.4f} %, "
                  f"u0 {e.get('u0_px', float('nan')):+.3f} px, v0 {e.get('v0_px', float('nan')):+.3f} px.", ""]
    bias = rep.numbers.get("bias")
    if bias:
        corr = bias.get("corrections") or {}
        line = (f"**Step 3:** {bias.get('model')} model, {bias.get('mode')}, {bias.get('iterations')} "
                f"iteration(s), dot radius {_g(bias.get('radius_mm'), 'g')} mm; corrections max "
                f"{_g(corr.get('max_px'), '.4f')} px, RMS {_g(corr.get('rms_px'), '.4f')} px")
        if run.camera_lm is not None and run.camera is not None:
            a = (run.camera_lm.raw.get("residuals") or {}).get("rms_px")
            b = (run.camera.raw.get("residuals") or {}).get("rms_px")
            line += f"; RMS residual {_g(a, '.4f')} → {_g(b, '.4f')} px"
        L += [line + ".", ""]
    inv = rep.numbers.get("inverse")
    if inv:
        st = inv["stored"]
        rows = []
        for label, key in (("tie points (fit)", "tie_points"), ("random corrected points", "random_points"),
                           ("random measured points", "random_distorted_points")):
            d = st.get(key)
            if isinstance(d, dict):
                rows.append(f"| {label}, inverse.json | {d.get('n', '—')} | {_g(d.get('max_px'), '.2e')} | "
                            f"{_g(d.get('rms_px'), '.2e')} |")
        g = inv["grid"]
        rows.append(f"| {g['n_u']}×{g['n_v']} grid of measured pixels vs exact (this report) | {g['n_u'] * g['n_v']} | "
                    f"{_g(g['max_px'], '.2e')} | {_g(g['rms_px'], '.2e')} |")
        r = inv["random"]
        rows.append(f"| 2000 random points, seed 0 (this report) | 2000 | {_g(r['max_px'], '.2e')} | "
                    f"{_g(r['rms_px'], '.2e')} |")
        tg = inv["tie_grid"]
        grid_txt = f" (tie grid {tg.get('n_u')}×{tg.get('n_v')}, margin {tg.get('margin')})" if tg else ""
        L += [f"## Inverse model{grid_txt}", "", "| correction error | points | max px | RMS px |",
              "|---|---|---|---|", *rows, ""]
        if g["not_converged"]:
            L += [f"Exact undistortion did not converge at {g['not_converged']} grid points (left blank).", ""]
    if rep.figures:
        L += ["## Figures", ""]
        for fname, caption, _ in rep.figures:
            L += [f"- [{fname}]({fname}): {caption}"]
        L.append("")
    if rep.notes:
        L += ["## Notes", ""] + [f"- {n}" for n in rep.notes] + [""]
    return "\n".join(L).rstrip() + "\n"


def _status_lines(run: Run) -> list[str]:
    """**Status:** ok / ill-determined (with why and advice) / failed, and the cross-validation
    figures, from summary.json, the camera artefact and cross_validation.json."""
    from heikkila_cli import quality

    entry = _truth_for(run) or {}
    fin = run.final
    reasons = entry.get("ill_determined")
    if reasons is None:
        reasons = quality.ill_reasons(fin.raw if fin is not None else None, run.cross_validation)
    status = entry.get("status") or quality.status(fin is None, reasons)
    L = [f"**Status:** {status}" + (f" — {entry['error']}" if entry.get("error") else "") + ".", ""]
    for r in reasons:
        L.append(f"- ill-determined: {r.get('why')}")
    for a in quality.advice(reasons):
        L.append(f"- advice: {a}")
    if reasons:
        L.append("")
    cv = run.cross_validation
    if cv:
        z = cv.get("z_rms") or {}
        proj = cv.get("projection") or {}
        L += [f"**Cross-validation** ({len(cv.get('splits') or [])} splits into disjoint halves of the views): "
              f"σ-inflation factor {_g(cv.get('inflation'))} (RMS of the z-scores of the half-to-half differences; "
              f"≈ 1 when the reported σ are honest); projection difference between the halves' models "
              f"{_g(proj.get('rms_px_median'))} px RMS (median over splits), max {_g(proj.get('max_px'))} px.", "",
              "| parameter | " + " | ".join(z) + " |", "|---" * (len(z) + 1) + "|",
              "| RMS z | " + " | ".join(_g(v) for v in z.values()) + " |", ""]
    return L


def render_index(run_dir: str, index) -> str:
    """report.md of a batch run: one line per camera, linking its sub-report."""
    from heikkila_cli import quality

    L = [f"# heikkila report: {run_dir}", "", "| camera | status | views | f ± σ | RMS px | report |",
         "|---|---|---|---|---|---|"]
    for name, sub, run, rep in index:
        fin = run.final
        f = "—" if fin is None else fmt_pm(fin.raw["intrinsics"].get("f_mm"), (fin.raw.get("std") or {}).get("f_mm"))
        rms = "—" if fin is None else _g((fin.raw.get("residuals") or {}).get("rms_px"), ".4f")
        v = rep.numbers.get("views")
        views = "—" if not v else f"{v['found']}/{v['total']}"
        entry = _truth_for(run) or {}
        reasons = entry.get("ill_determined")
        if reasons is None:
            reasons = quality.ill_reasons(fin.raw if fin is not None else None, run.cross_validation)
        status = entry.get("status") or quality.status(fin is None, reasons)
        if fin is not None and f != "—":
            f += " " + quality.units(fin.raw.get("camera"))["f_mm"]
        L.append(f"| {name} | {status} | {views} | {f} | {rms} | [{sub}/report.md]({sub}/report.md) |")
    return "\n".join(L) + "\n"

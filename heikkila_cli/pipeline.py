"""The config-file workflow behind ``heikkila run`` and ``heikkila verify``.

A pipeline config names, per camera, the camera and target configs, the images (globs or a
list file) or point tables, the options of each step and where the artefacts go. ``run``
executes detect (or import-points) → calibrate → correct-bias → fit-inverse (→ undistort)
by calling the subcommands in-process, and skips a step whose inputs (by content hash),
options and tool version are unchanged since it last wrote its outputs.

Config (paths are relative to the config file)::

    output_dir: ../runs/demo
    defaults:                  # step options shared by all cameras (optional)
      calibrate: {radial_terms: 2}
    cameras:
      - name: demo
        camera: cameras/mv5mp.yaml
        target: targets/circles_11x8.yaml
        images: ["../sample_data/planar/*.png"]   # or image_list: FILE, or point_tables: [...]
        truth: ../sample_data/planar/truth.json   # optional: compare with ground truth
        detect: {seeds: seeds.yaml}           # optional: rough id → pixel seeds (3-D targets)
        calibrate: {fix: [], radial_terms: 2, reject_outliers: null}
        correct_bias: {model: centroid, mode: recursive, iterations: 1}
        fit_inverse: {grid: 40, margin: 0.1, refine: false}
        undistort: {points: [...]}                # optional
    verify: {parameter_sigma: 0.05, residual_px: 0.001, point_px: 0.001}

A single camera may also be given at the top level instead of under ``cameras``.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any, Callable

from heikkila_cli import __version__
from heikkila_cli.artefacts import atomic_write_text, load_data, point_records, sha256_file
from heikkila_cli.errors import InputError

STEP_KEYS = ("detect", "import_points", "calibrate", "correct_bias", "fit_inverse", "undistort")
STEP_OPTIONS: dict[str, dict[str, tuple]] = {
    # option: (types, validator description)
    "detect": {"jobs": (int,), "seeds": (str,)},
    "import_points": {"origin": (int,), "dot_radius_mm": (int, float)},
    "calibrate": {"fix": (list, str), "radial_terms": (int,), "reject_outliers": (int, float, type(None)), "max_iter": (int,)},
    "correct_bias": {"model": (str,), "mode": (str,), "iterations": (int,), "radius_mm": (int, float), "skip": (bool,)},
    "fit_inverse": {"grid": (int,), "margin": (int, float), "refine": (bool,), "seed": (int,), "skip": (bool,)},
    "undistort": {"points": (list,), "method": (str,)},
}
CHOICES = {
    ("correct_bias", "model"): ("centroid", "ellipse"),
    ("correct_bias", "mode"): ("recursive", "joint"),
    ("undistort", "method"): ("inverse", "exact", "hybrid"),
    ("import_points", "origin"): (0, 1),
}
CAMERA_KEYS = {"name", "camera", "target", "images", "image_list", "point_tables", "truth", *STEP_KEYS}
TOP_KEYS = {"output_dir", "defaults", "cameras", "verify", "description", *CAMERA_KEYS}
VERIFY_KEYS = {"parameter_sigma": 0.05, "residual_px": 0.001, "point_px": 0.001}
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass
class CameraJob:
    name: str
    camera: str
    target: str | None
    images: list[str]
    point_tables: list[str]
    truth: str | None
    options: dict[str, dict]
    out_dir: str


@dataclass
class PipelineConfig:
    path: str
    output_dir: str
    cameras: list[CameraJob]
    verify: dict[str, float]


def _fail(path: str, key: str, message: str):
    raise InputError(f"{key}: {message}", path)


def _resolve(base: str, p: str) -> str:
    """A config's path, made relative to the working directory when it lies below it, so
    that artefacts record the same paths in every clone of a repository."""
    full = os.path.normpath(p if os.path.isabs(p) else os.path.join(base, p))
    rel = os.path.relpath(full, os.getcwd())
    return full if rel.startswith("..") else rel


def _check_step_options(path: str, where: str, step: str, opts) -> dict:
    if opts is None:
        return {}
    if not isinstance(opts, dict):
        _fail(path, where, "expected a mapping of options")
    allowed = STEP_OPTIONS[step]
    for key, value in opts.items():
        if key not in allowed:
            _fail(path, f"{where}.{key}", f"unknown option (allowed: {', '.join(sorted(allowed))})")
        types = allowed[key]
        if isinstance(value, bool) and bool not in types:
            _fail(path, f"{where}.{key}", f"expected {'/'.join(t.__name__ for t in types)}, got a boolean")
        if not isinstance(value, types):
            _fail(path, f"{where}.{key}", f"expected {'/'.join(t.__name__ for t in types)}, got {type(value).__name__}")
        choice = CHOICES.get((step, key))
        if choice and value not in choice:
            _fail(path, f"{where}.{key}", f"expected one of {', '.join(map(str, choice))}, got {value!r}")
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value != value:
            _fail(path, f"{where}.{key}", "not a number")
    return dict(opts)


def _string_list(path: str, key: str, value) -> list[str]:
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        _fail(path, key, "expected a path or a non-empty list of paths")
    return list(value)


def _expand_images(path: str, key: str, base: str, patterns: list[str]) -> list[str]:
    out: list[str] = []
    for pat in patterns:
        full = _resolve(base, pat)
        if os.path.isdir(full):
            matches = sorted(os.path.join(full, f) for f in os.listdir(full) if f.lower().endswith(IMAGE_EXTS))
        elif any(c in pat for c in "*?["):
            matches = sorted(glob.glob(full))
        else:
            matches = [full]
        if not matches:
            _fail(path, key, f"{pat!r} matches no file")
        out.extend(matches)
    return out


def load_pipeline_config(path: str, output_dir: str | None = None) -> PipelineConfig:
    """Read and validate a pipeline config; every error names the key and the file.

    ``output_dir`` (relative to the working directory) replaces the config's own."""
    data = load_data(path)
    if not isinstance(data, dict):
        raise InputError("a pipeline config must be a mapping", path)
    base = os.path.dirname(os.path.abspath(path))
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        _fail(path, unknown[0], "unknown key")
    out_dir = data.get("output_dir")
    if output_dir is None and (not isinstance(out_dir, str) or not out_dir):
        _fail(path, "output_dir", "missing or not a path")
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        _fail(path, "defaults", "expected a mapping of step options")
    for k in defaults:
        if k not in STEP_KEYS:
            _fail(path, f"defaults.{k}", f"unknown step (one of {', '.join(STEP_KEYS)})")
    if "cameras" in data:
        if any(k in data for k in CAMERA_KEYS):
            bad = next(k for k in CAMERA_KEYS if k in data)
            _fail(path, bad, "give cameras either under 'cameras' or at the top level, not both")
        entries = data["cameras"]
        if not isinstance(entries, list) or not entries:
            _fail(path, "cameras", "expected a non-empty list")
        prefix = "cameras"
    else:
        entries = [{k: v for k, v in data.items() if k in CAMERA_KEYS}]
        prefix = None
    jobs = []
    names = set()
    for i, entry in enumerate(entries):
        where = f"{prefix}[{i}]" if prefix else ""
        pre = f"{where}." if where else ""
        if not isinstance(entry, dict):
            _fail(path, where or "cameras", "expected a mapping")
        unknown = sorted(set(entry) - CAMERA_KEYS)
        if unknown:
            _fail(path, f"{pre}{unknown[0]}", "unknown key")
        default_name = os.path.splitext(os.path.basename(path))[0] if not prefix else None
        name = entry.get("name", default_name)
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            _fail(path, f"{pre}name", "missing or not a simple name")
        if name in names:
            _fail(path, f"{pre}name", f"duplicate camera name {name!r}")
        names.add(name)
        cam = entry.get("camera")
        if not isinstance(cam, str):
            _fail(path, f"{pre}camera", "missing (path of a camera config)")
        cam = _resolve(base, cam)
        if not os.path.isfile(cam):
            _fail(path, f"{pre}camera", f"no such file {cam}")
        sources = [k for k in ("images", "image_list", "point_tables") if k in entry]
        if len(sources) != 1:
            _fail(path, f"{pre}images", "give exactly one of images, image_list, point_tables")
        images: list[str] = []
        tables: list[str] = []
        if "images" in entry:
            images = _expand_images(path, f"{pre}images", base, _string_list(path, f"{pre}images", entry["images"]))
        elif "image_list" in entry:
            lf = _resolve(base, _string_list(path, f"{pre}image_list", entry["image_list"])[0])
            if not os.path.isfile(lf):
                _fail(path, f"{pre}image_list", f"no such file {lf}")
            lines = [l.strip() for l in open(lf, encoding="utf-8") if l.strip() and not l.startswith("#")]
            images = [_resolve(os.path.dirname(lf), l) for l in lines]
            if not images:
                _fail(path, f"{pre}image_list", "lists no image")
        else:
            tables = _expand_images(path, f"{pre}point_tables", base, _string_list(path, f"{pre}point_tables", entry["point_tables"]))
        target = entry.get("target")
        if images:
            if not isinstance(target, str):
                _fail(path, f"{pre}target", "missing (path of a target config; needed to detect images)")
        if target is not None:
            if not isinstance(target, str):
                _fail(path, f"{pre}target", "expected a path")
            target = _resolve(base, target)
            if not os.path.isfile(target):
                _fail(path, f"{pre}target", f"no such file {target}")
        truth = entry.get("truth")
        if truth is not None:
            if not isinstance(truth, str):
                _fail(path, f"{pre}truth", "expected a path")
            truth = _resolve(base, truth)
        options = {}
        for step in STEP_KEYS:
            merged = dict(_check_step_options(path, f"defaults.{step}", step, defaults.get(step)))
            merged.update(_check_step_options(path, f"{pre}{step}", step, entry.get(step)))
            options[step] = merged
        if options["detect"].get("seeds"):
            seeds = _resolve(base, options["detect"]["seeds"])
            if not os.path.isfile(seeds):
                _fail(path, f"{pre}detect.seeds", f"no such file {seeds}")
            options["detect"]["seeds"] = seeds
        jobs.append(CameraJob(name, cam, target, images, tables, truth, options, ""))
    out_root = _resolve(os.getcwd(), output_dir) if output_dir is not None else _resolve(base, out_dir)
    for j in jobs:
        j.out_dir = out_root if len(jobs) == 1 and prefix is None else os.path.join(out_root, j.name)
    ver = data.get("verify") or {}
    if not isinstance(ver, dict):
        _fail(path, "verify", "expected a mapping of tolerances")
    tol = dict(VERIFY_KEYS)
    for k, v in ver.items():
        if k not in VERIFY_KEYS:
            _fail(path, f"verify.{k}", f"unknown tolerance (allowed: {', '.join(VERIFY_KEYS)})")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
            _fail(path, f"verify.{k}", "expected a non-negative number")
        tol[k] = float(v)
    return PipelineConfig(path, out_root, jobs, tol)


# ---------------------------------------------------------------------------- execution


@dataclass
class Step:
    name: str
    args: list[str]  # subcommand and its arguments
    inputs: list[str]
    outputs: list[str]
    options: dict


def plan(job: CameraJob) -> list[Step]:
    """The steps for one camera, in order, with their command lines."""
    d = job.out_dir
    o = job.options
    obs = os.path.join(d, "observations.json")
    steps: list[Step] = []
    if job.images:
        args = ["detect", "--target", job.target, "--camera", job.camera, *job.images, "-o", obs, "-q"]
        jobs = o["detect"].get("jobs")
        if jobs:
            args += ["--jobs", str(jobs)]
        inputs = [job.target, job.camera, *job.images]
        if o["detect"].get("seeds"):
            args += ["--seeds", o["detect"]["seeds"]]
            inputs.append(o["detect"]["seeds"])
        steps.append(Step("detect", args, inputs, [obs], {}))
    else:
        args = ["import-points", "--camera", job.camera, *job.point_tables, "-o", obs, "-q"]
        ip = o["import_points"]
        if "origin" in ip:
            args += ["--origin", str(ip["origin"])]
        if "dot_radius_mm" in ip:
            args += ["--dot-radius", repr(float(ip["dot_radius_mm"]))]
        steps.append(Step("import_points", args, [job.camera, *job.point_tables], [obs], ip))
    cal = o["calibrate"]
    cam_lm = os.path.join(d, "camera_lm.json")
    args = ["calibrate", obs, "-o", cam_lm, "-q"]
    fix = cal.get("fix") or []
    for f in [fix] if isinstance(fix, str) else fix:
        args += ["--fix", str(f)]
    if "radial_terms" in cal:
        args += ["--radial-terms", str(cal["radial_terms"])]
    if cal.get("reject_outliers") is not None:
        args += ["--reject-outliers", repr(float(cal["reject_outliers"]))]
    if "max_iter" in cal:
        args += ["--max-iter", str(cal["max_iter"])]
    steps.append(Step("calibrate", args, [obs], [cam_lm], cal))
    camera = cam_lm
    cb = o["correct_bias"]
    if not cb.get("skip"):
        cam_b = os.path.join(d, "camera.json")
        obs_c = os.path.join(d, "observations_corrected.json")
        args = ["correct-bias", obs, cam_lm, "-o", cam_b, "--corrected-observations", obs_c, "-q"]
        for key, flag in (("model", "--model"), ("mode", "--mode"), ("iterations", "--iterations")):
            if key in cb:
                args += [flag, str(cb[key])]
        if "radius_mm" in cb:
            args += ["--radius", repr(float(cb["radius_mm"]))]
        steps.append(Step("correct_bias", args, [obs, cam_lm], [cam_b, obs_c], cb))
        camera = cam_b
    fi = o["fit_inverse"]
    if not fi.get("skip"):
        inv = os.path.join(d, "inverse.json")
        args = ["fit-inverse", camera, "-o", inv, "-q"]
        for key, flag in (("grid", "--grid"), ("margin", "--margin"), ("seed", "--seed")):
            if key in fi:
                args += [flag, str(fi[key])]
        if fi.get("refine"):
            args.append("--refine")
        steps.append(Step("fit_inverse", args, [camera], [inv], fi))
    return steps


def step_key(step: Step) -> str:
    """Content hash of what a step's result depends on: tool version, command, inputs."""
    h = hashlib.sha256()
    args = list(step.args)
    if "--jobs" in args:  # the number of worker processes does not change any output
        i = args.index("--jobs")
        del args[i : i + 2]
    record = {
        "tool": __version__,
        "step": step.name,
        # the command line with input paths replaced by their content hashes
        "args": [("sha256:" + sha256_file(a)) if a in step.inputs and os.path.isfile(a) else a for a in args],
    }
    h.update(json.dumps(record, sort_keys=True).encode())
    return h.hexdigest()


STATE_FILE = ".heikkila-state.json"


def _load_state(out_dir: str) -> dict:
    p = os.path.join(out_dir, STATE_FILE)
    try:
        with open(p, encoding="utf-8") as fh:
            data = json.load(fh)
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _save_state(out_dir: str, state: dict) -> None:
    atomic_write_text(os.path.join(out_dir, STATE_FILE), json.dumps(state, indent=1, sort_keys=True) + "\n")


@dataclass
class StepOutcome:
    name: str
    status: str  # "ran" | "cached" | "failed"
    seconds: float = 0.0
    error: str | None = None


@dataclass
class CameraOutcome:
    name: str
    out_dir: str
    steps: list[StepOutcome] = field(default_factory=list)
    error: str | None = None
    exit_code: int = 0


def run_camera(job: CameraJob, invoke: Callable[[list[str]], None], force: bool = False) -> CameraOutcome:
    """Run (or reuse) each step of one camera. ``invoke(args)`` runs one subcommand and raises
    on failure. Stops at the first failing step."""
    import time

    from heikkila_cli.errors import HeikkilaError

    os.makedirs(job.out_dir, exist_ok=True)
    state = _load_state(job.out_dir)
    outcome = CameraOutcome(job.name, job.out_dir)
    for step in plan(job):
        key = step_key(step)
        prev = state.get(step.name)
        if (
            not force
            and prev
            and prev.get("key") == key
            and all(os.path.isfile(p) and sha256_file(p) == prev.get("outputs", {}).get(os.path.basename(p)) for p in step.outputs)
        ):
            outcome.steps.append(StepOutcome(step.name, "cached"))
            continue
        t0 = time.perf_counter()
        try:
            invoke(step.args)
        except HeikkilaError as exc:
            outcome.steps.append(StepOutcome(step.name, "failed", time.perf_counter() - t0, str(exc)))
            outcome.error = f"{step.name}: {exc}"
            outcome.exit_code = exc.exit_code
            state.pop(step.name, None)
            _save_state(job.out_dir, state)
            return outcome
        state[step.name] = {"key": key, "outputs": {os.path.basename(p): sha256_file(p) for p in step.outputs}}
        _save_state(job.out_dir, state)
        outcome.steps.append(StepOutcome(step.name, "ran", time.perf_counter() - t0))
    return outcome


def camera_summary(job: CameraJob) -> dict[str, Any]:
    """Key numbers of a camera's artefacts (and errors against the truth, when given)."""
    from heikkila_cli.artefacts import load_data as _load

    out: dict[str, Any] = {"name": job.name, "out_dir": job.out_dir}
    for label, fname in (("two_step", "camera_lm.json"), ("final", "camera.json")):
        p = os.path.join(job.out_dir, fname)
        if os.path.isfile(p):
            cam = _load(p)
            out[label] = {
                "steps": cam.get("steps"),
                "intrinsics": cam.get("intrinsics"),
                "std": cam.get("std"),
                "rms_px": (cam.get("residuals") or {}).get("rms_px"),
                "views": len((cam.get("residuals") or {}).get("per_view") or []),
            }
    if "final" not in out and "two_step" in out:
        out["final"] = out["two_step"]
    inv = os.path.join(job.out_dir, "inverse.json")
    if os.path.isfile(inv):
        d = _load(inv)
        out["inverse"] = {"residuals": d.get("residuals")}
    obs = os.path.join(job.out_dir, "observations.json")
    if os.path.isfile(obs):
        d = _load(obs)
        views = d.get("views") or []
        out["views_found"] = sum(1 for v in views if v.get("status") == "ok")
        out["views_total"] = len(views)
    if job.truth and os.path.isfile(job.truth) and "final" in out:
        truth = _truth_intrinsics(job.truth)
        if truth:
            fin = out["final"]["intrinsics"]
            out["truth"] = {"intrinsics": truth}
            out["errors"] = {
                "f_rel": (fin["f_mm"] - truth["f_mm"]) / truth["f_mm"],
                "u0_px": fin["u0"] - truth["u0"],
                "v0_px": fin["v0"] - truth["v0"],
            }
    return out


def _truth_intrinsics(path: str) -> dict | None:
    d = load_data(path)
    if not isinstance(d, dict):
        return None
    if isinstance(d.get("intrinsics"), dict):
        return d["intrinsics"]
    views = d.get("views")
    if isinstance(views, list) and views and isinstance(views[0], dict) and isinstance(views[0].get("intrinsics"), dict):
        return views[0]["intrinsics"]
    return None


# ---------------------------------------------------------------------------- verify


@dataclass
class Difference:
    camera: str
    artefact: str
    item: str
    stored: Any
    new: Any
    measure: str  # how far apart, in words (e.g. "0.8 σ")
    ok: bool


def _num(x) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def compare_cameras(name: str, label: str, old: dict, new: dict, tol: dict) -> list[Difference]:
    """Intrinsics within ``parameter_sigma`` of their stored σ (fixed ones equal), RMS within
    ``residual_px``."""
    out = []
    oi, ni, os_ = old.get("intrinsics") or {}, new.get("intrinsics") or {}, old.get("std") or {}
    for key in sorted(set(oi) | set(ni), key=lambda k: list(oi).index(k) if k in oi else 99):
        a, b = _num(oi.get(key)), _num(ni.get(key))
        if a is None or b is None:
            out.append(Difference(name, label, key, oi.get(key), ni.get(key), "missing", False))
            continue
        s = _num(os_.get(key))
        if s is None or s == 0:
            ok = abs(a - b) <= 1e-12 * max(1.0, abs(a))
            out.append(Difference(name, label, key, a, b, "fixed" if ok else f"changed by {b - a:.3g}", ok))
        else:
            d = abs(b - a) / s
            out.append(Difference(name, label, key, a, b, f"{d:.3g} σ", d <= tol["parameter_sigma"]))
    ra = _num((old.get("residuals") or {}).get("rms_px"))
    rb = _num((new.get("residuals") or {}).get("rms_px"))
    if ra is not None or rb is not None:
        ok = ra is not None and rb is not None and abs(ra - rb) <= tol["residual_px"]
        out.append(Difference(name, label, "rms_px", ra, rb, "missing" if ra is None or rb is None else f"{abs(rb - ra):.3g} px", ok))
    return out


def compare_observations(name: str, old: dict, new: dict, tol: dict) -> list[Difference]:
    """Same views (status), same point ids, image points within ``point_px``."""
    out = []
    ov = {v.get("name"): v for v in old.get("views") or []}
    nv = {v.get("name"): v for v in new.get("views") or []}
    for vname in sorted(set(ov) | set(nv)):
        a, b = ov.get(vname), nv.get(vname)
        if a is None or b is None:
            out.append(Difference(name, "observations", f"view {vname}", a is not None, b is not None, "view missing", False))
            continue
        if a.get("status") != b.get("status"):
            out.append(Difference(name, "observations", f"view {vname}", a.get("status"), b.get("status"), "status changed", False))
            continue
        pa = {p["id"]: p["image"] for p in point_records(a.get("points"))}
        pb = {p["id"]: p["image"] for p in point_records(b.get("points"))}
        if set(pa) != set(pb):
            out.append(Difference(name, "observations", f"view {vname} ids", len(pa), len(pb), "point ids differ", False))
            continue
        worst = max((max(abs(pa[i][0] - pb[i][0]), abs(pa[i][1] - pb[i][1])) for i in pa), default=0.0)
        if worst > tol["point_px"]:
            out.append(Difference(name, "observations", f"view {vname}", "", "", f"points moved by up to {worst:.3g} px", False))
    if not out:
        out.append(Difference(name, "observations", "all points", len(ov), len(nv), "identical within tolerance", True))
    return out


def compare_inverse(name: str, old: dict, new: dict, tol: dict) -> list[Difference]:
    out = []
    for group in ("tie_points", "random_points", "random_distorted_points"):
        a = _num(((old.get("residuals") or {}).get(group) or {}).get("max_px"))
        b = _num(((new.get("residuals") or {}).get(group) or {}).get("max_px"))
        if a is None and b is None:
            continue
        ok = a is not None and b is not None and abs(a - b) <= tol["residual_px"]
        out.append(Difference(name, "inverse", f"{group} max_px", a, b, "missing" if not ok and (a is None or b is None) else f"{abs((b or 0) - (a or 0)):.3g} px", ok))
    return out


ARTEFACTS = (
    ("observations.json", "observations"),
    ("camera_lm.json", "camera"),
    ("camera.json", "camera"),
    ("inverse.json", "inverse"),
)


def compare_dirs(name: str, stored_dir: str, new_dir: str, tol: dict) -> list[Difference]:
    out: list[Difference] = []
    for fname, kind in ARTEFACTS:
        a_p, b_p = os.path.join(stored_dir, fname), os.path.join(new_dir, fname)
        if not os.path.isfile(a_p) and not os.path.isfile(b_p):
            continue
        if not os.path.isfile(a_p):
            out.append(Difference(name, fname, "file", "absent", "present", "not stored", False))
            continue
        if not os.path.isfile(b_p):
            out.append(Difference(name, fname, "file", "present", "absent", "not recomputed", False))
            continue
        a, b = load_data(a_p), load_data(b_p)
        if kind == "observations":
            out += compare_observations(name, a, b, tol)
        elif kind == "camera":
            out += compare_cameras(name, fname, a, b, tol)
        else:
            out += compare_inverse(name, a, b, tol)
    return out

"""``heikkila run``: the whole pipeline from one config file."""

from __future__ import annotations

import os

import click

from heikkila_cli.cli.options import jobs_option, quiet_option, stderr_console

DEFAULT_CONFIG = os.path.join("configs", "demo.yaml")


def _run_one(job, force):
    from heikkila_cli.pipeline import camera_summary, run_camera

    outcome = run_camera(job, force=force, notify=lambda step, result: print_warnings(job.name, result))
    return outcome, camera_summary(job)


def print_warnings(camera: str, result) -> None:
    """The warnings of a step's new artefacts (what its command prints with -q), each line
    naming the camera."""
    from heikkila_cli.cli.options import WarningsOnlyConsole
    from heikkila_cli.cli.summary import print_step_warnings

    if result.status == "ran":
        print_step_warnings(WarningsOnlyConsole(prefix=f"camera {camera}: "), result.name, result.outputs)


@click.command(
    "run",
    epilog="""\b
Examples:
  heikkila run                         # configs/demo.yaml on sample_data/
  heikkila run configs/demo.yaml --force
  heikkila run batch.yaml --jobs 4     # several cameras in parallel
""",
)
@click.argument("config", required=False, metavar="[CONFIG.yaml]")
@click.option("--force", is_flag=True, help="Recompute every step even if its inputs are unchanged.")
@click.option("--output-dir", "output_dir", default=None, metavar="DIR", help="Write here instead of the config's output_dir.")
@click.option("--strict", is_flag=True, help="Exit 1 when a camera is ill-determined (see its advice), not only when one failed.")
@jobs_option
@quiet_option
def command(config, force, output_dir, jobs, quiet, strict):
    """Run detect (or import-points) → calibrate → correct-bias → fit-inverse for every
    camera of a pipeline config, writing all artefacts, summary.json and a summary table.

    A step whose inputs (by content), options and tool version are unchanged since it wrote
    its outputs is not run again. With several cameras each goes to its own sub-directory,
    they run in parallel (--jobs), and one failing camera does not stop the others; a failed
    step's artefacts and those after it are removed, and summary.json says the camera
    failed. Exit status: 0 every camera succeeded, 1 one or more failed (each named once on
    stderr), 2 a config that does not validate or an input the run would overwrite (before
    any work, naming the key or both files).

    A camera whose estimate the data hardly determine (principal point outside the image
    or its σ above 5 % of the image size, an ill-conditioned problem, or — with a
    `cross_validate:` key in the config — halves that differ by more than 3× their σ) has
    the status `ill-determined` with advice, in the table, summary.json and the report;
    with --strict that makes the exit status 1.
    """
    from heikkila_cli import quality
    from heikkila_cli.artefacts import dumps, atomic_write_text, header
    from heikkila_cli.cli.options import default_jobs
    from heikkila_cli.errors import InputError
    from heikkila_cli.pipeline import load_pipeline_config

    if config is None:
        config = DEFAULT_CONFIG
        if not os.path.isfile(config):
            raise InputError("no config given and configs/demo.yaml not found here (run from the repository root)")
    cfg = load_pipeline_config(config, output_dir)
    check_run_files(cfg)
    try:
        os.makedirs(cfg.output_dir, exist_ok=True)
    except OSError as exc:
        raise InputError(f"output directory: cannot create: {exc.strerror or exc}", cfg.output_dir) from None
    from heikkila_cli.pipeline import sweep_stale_temporaries

    sweep_stale_temporaries(cfg.output_dir, ["summary.json"])
    n_workers = min(default_jobs(jobs), len(cfg.cameras))
    results = []
    if n_workers <= 1:
        for job in cfg.cameras:
            results.append(_run_one(job, force))
    else:
        from heikkila_cli.processes import process_pool

        for job in cfg.cameras:  # parallel cameras: keep each camera's detection serial
            job.options["detect"].setdefault("jobs", 1)
        with process_pool(n_workers) as pool:
            results = list(pool.map(_run_one, cfg.cameras, [force] * len(cfg.cameras)))
    failed = [o for o, _ in results if o.error]
    summary = header("heikkila/summary")
    summary["config"] = config
    summary["cameras"] = [
        dict(s, status=quality.status(bool(o.error), s.get("ill_determined") or []), error=o.error,
             steps=[{"step": x.name, "status": x.status} for x in o.steps])
        for o, s in results
    ]
    summary["failed"] = len(failed)
    summary["ill_determined"] = sum(1 for c in summary["cameras"] if c["status"] == quality.ILL)
    os.makedirs(cfg.output_dir, exist_ok=True)
    atomic_write_text(os.path.join(cfg.output_dir, "summary.json"), dumps(summary))
    console = stderr_console(quiet)
    if console is not None:
        from heikkila_cli.cli.summary import print_run_summary

        print_run_summary(console, summary)
    if failed:
        for o in failed:
            click.echo(f"heikkila: camera {o.name} failed: {o.error}", err=True)
        raise SystemExit(1)
    if strict and summary["ill_determined"]:
        for c in summary["cameras"]:
            if c["status"] == quality.ILL:
                click.echo(f"heikkila: camera {c['name']} is ill-determined (--strict): {c['ill_determined'][0]['why']}", err=True)
        raise SystemExit(1)


def check_run_files(cfg) -> None:
    """Before any work: the output directory can be made, and no artefact of any camera
    (nor summary.json) would overwrite one of the run's inputs (exit 2 naming both)."""
    from heikkila_cli.errors import InputError
    from heikkila_cli.pipeline import job_files

    d = cfg.output_dir
    probe = d
    while probe and not os.path.exists(probe):
        probe = os.path.dirname(probe)
    probe = probe or "."
    if not os.path.isdir(probe):
        raise InputError("output directory: exists and is not a directory", probe if probe != d else d)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError("output directory is not writable", probe)
    inputs = [(cfg.path, "config")]
    outputs = [(os.path.join(d, "summary.json"), "summary")]
    for job in cfg.cameras:
        ins, outs = job_files(job)
        inputs += ins
        outputs += [(p, f"camera {job.name}:") for p in outs]
    _check_overwrites(inputs, outputs)


def _check_overwrites(inputs, outputs) -> None:
    """Outputs against inputs by file identity (device and inode; resolved path for files
    that do not exist yet)."""
    from heikkila_cli.artefacts import check_path_name, file_identity
    from heikkila_cli.errors import InputError

    for p, _ in inputs:
        check_path_name(p)
    by_id = {}
    for p, what in inputs:
        by_id.setdefault(file_identity(p), (p, what))
    for p, what in outputs:
        hit = by_id.get(file_identity(p))
        if hit is not None:
            raise InputError(f"the run would overwrite its input {hit[0]} ({hit[1]}) with an artefact; "
                             "move the input or choose another output_dir", p)

"""``heikkila run``: the whole pipeline from one config file."""

from __future__ import annotations

import os

import click

from heikkila_cli.cli.options import jobs_option, quiet_option, stderr_console

DEFAULT_CONFIG = os.path.join("configs", "demo.yaml")


def invoke_subcommand(args: list[str]) -> None:
    """Run one subcommand in this process; errors surface as HeikkilaError."""
    from heikkila_cli.cli.main import cli
    from heikkila_cli.errors import InputError

    try:
        cli.main(args=args, prog_name="heikkila", standalone_mode=False)
    except click.ClickException as exc:
        raise InputError(f"heikkila {args[0]}: {exc.format_message()}") from None


def _run_one(job, force):
    from heikkila_cli.pipeline import camera_summary, run_camera

    outcome = run_camera(job, invoke_subcommand, force=force)
    return outcome, camera_summary(job)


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
    they run in parallel (--jobs), and one failing camera does not stop the others: the
    exit status is the number of cameras that failed (0 when all succeeded). A config that
    does not validate stops everything with exit status 2 and a message naming the key.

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
    n_workers = min(default_jobs(jobs), len(cfg.cameras))
    results = []
    if n_workers <= 1:
        for job in cfg.cameras:
            results.append(_run_one(job, force))
    else:
        from concurrent.futures import ProcessPoolExecutor

        for job in cfg.cameras:  # parallel cameras: keep each camera's detection serial
            job.options["detect"].setdefault("jobs", 1)
        with ProcessPoolExecutor(max_workers=n_workers) as pool:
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
        raise SystemExit(min(len(failed), 125))
    if strict and summary["ill_determined"]:
        for c in summary["cameras"]:
            if c["status"] == quality.ILL:
                click.echo(f"heikkila: camera {c['name']} is ill-determined (--strict): {c['ill_determined'][0]['why']}", err=True)
        raise SystemExit(1)

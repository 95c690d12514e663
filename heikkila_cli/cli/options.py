"""Option decorators and small helpers shared by the subcommands."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import click

output_option = click.option(
    "-o",
    "--output",
    "output",
    required=True,
    metavar="FILE",
    help="Artefact to write: YAML for .yaml/.yml, JSON otherwise; '-' is stdout.",
)
quiet_option = click.option("-q", "--quiet", is_flag=True, help="No progress or summary on stderr.")
jobs_option = click.option(
    "-j",
    "--jobs",
    type=click.IntRange(min=1),
    default=None,
    metavar="N",
    help="Worker processes (default: all cores).",
)


def default_jobs(jobs: int | None) -> int:
    return jobs if jobs else max(1, os.cpu_count() or 1)


def stderr_console(quiet: bool):
    """A rich console on stderr, or None when quiet."""
    if quiet:
        return None
    from rich.console import Console

    console = Console(stderr=True, highlight=False)
    if not console.is_terminal:
        console = Console(stderr=True, highlight=False, width=110)
    return console


@contextmanager
def progress_bar(description: str, total: int, quiet: bool):
    """A rich progress bar on stderr; silent when quiet or stderr is not a terminal.

    Yields a function ``advance(n=1)``.
    """
    if quiet or not sys.stderr.isatty() or total <= 1:
        yield lambda n=1: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from rich.console import Console

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as prog:
        task = prog.add_task(description, total=total)
        yield lambda n=1: prog.advance(task, n)


def check_output_path(path: str) -> None:
    """Fail early (exit 2) when an output path cannot be written, before any work."""
    from heikkila_cli.errors import InputError

    if path == "-":
        return
    if os.path.isdir(path):
        raise InputError("is a directory, expected an output file name", path)
    parent = os.path.dirname(path) or "."
    if not os.path.isdir(parent):
        raise InputError("output directory does not exist", path)
    if not os.access(parent, os.W_OK):
        raise InputError("output directory is not writable", path)

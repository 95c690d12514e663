"""Worker processes that die with their parent and never leave a temporary file.

Every process pool of the tool comes from :func:`process_pool`. Its workers

* ask the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) for SIGTERM when the parent dies, even
  by SIGKILL, and also watch the parent's pid from a thread (other systems, and the moment
  between fork and prctl): a worker whose parent is gone removes its temporary files and
  exits at once, so it cannot go on writing artefacts or hold the caller's stdout/stderr;
* on SIGINT/SIGTERM remove their own temporary files and exit (the handler of
  :mod:`heikkila_cli.cli.main`, inherited), and the parent waits for them to do so before
  it exits (:func:`stop_children`);
* never print numpy's RuntimeWarnings.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

WATCH_INTERVAL_S = 0.2


def default_jobs(jobs: int | None) -> int:
    """Worker processes for ``--jobs`` (None: one per core)."""
    return jobs if jobs else max(1, os.cpu_count() or 1)


IMAGES_PER_WORKER = 16  # a detection worker's start-up (a new interpreter, numpy, OpenCV, scipy) pays from here


def detect_workers(jobs: int | None, n_images: int) -> int:
    """Worker processes for detecting ``n_images``: ``--jobs`` when given; by default one per
    core but at most one per ``IMAGES_PER_WORKER`` images, since a worker's start-up costs
    about as much as detecting a dozen small images (a 12-image batch runs faster alone)."""
    if jobs:
        return max(1, min(jobs, n_images))
    return max(1, min(default_jobs(None), n_images // IMAGES_PER_WORKER))

CHILD_GRACE_S = 5.0


def _die_quietly(code: int = 143) -> None:
    art = sys.modules.get("heikkila_cli.artefacts")
    if art is not None:
        art.remove_temporaries()
    os._exit(code)


def _set_parent_death_signal() -> None:
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the watchdog alone
        pass


def _watch_parent(parent_pid: int) -> None:
    while True:
        if os.getppid() != parent_pid:
            _die_quietly()
        time.sleep(WATCH_INTERVAL_S)


def worker_setup(parent_pid: int, initializer=None, initargs=()) -> None:
    """Runs first in every worker process (the pool's initializer)."""
    _set_parent_death_signal()
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        _die_quietly()
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="heikkila-parent-watch").start()
    quiet_numeric_warnings()
    if initializer is not None:
        initializer(*initargs)


def quiet_numeric_warnings() -> None:
    """numpy's RuntimeWarnings (overflow, invalid value …) never reach stderr: the code
    checks the results itself and says what matters in one line of its own."""
    import warnings

    warnings.simplefilter("ignore", RuntimeWarning)


def process_pool(max_workers: int, initializer=None, initargs=()):
    """A ``ProcessPoolExecutor`` whose workers follow the rules above."""
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=max_workers, initializer=worker_setup,
                               initargs=(os.getpid(), initializer, tuple(initargs)))


def stop_children(grace_s: float = CHILD_GRACE_S) -> None:
    """SIGTERM every child process, give them ``grace_s`` to remove their temporary files
    and exit, then SIGKILL what is left (called from the parent's signal handler)."""
    mp = sys.modules.get("multiprocessing")
    if mp is None:
        return
    try:
        children = list(mp.active_children())
    except Exception:  # noqa: BLE001 - best effort while exiting
        return
    for c in children:
        try:
            os.kill(c.pid, signal.SIGTERM)
        except (OSError, TypeError):
            pass
    deadline = time.monotonic() + grace_s
    for c in children:
        try:
            while c.is_alive() and time.monotonic() < deadline:
                time.sleep(0.01)
            if c.is_alive():
                c.kill()
        except Exception:  # noqa: BLE001
            pass

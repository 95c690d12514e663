"""``heikkila run`` on a Dask cluster (``--scheduler ADDRESS``, ``--cluster local:N``).

The work units are one camera's pipeline (:func:`camera_task`: :func:`pipeline.compute_camera`
on a worker, nothing written there) and, within it, detect per image (:func:`measure_image`,
submitted by the camera's task from its worker, so a camera of 500 images spreads too). The
client prepares each camera's directory and step cache, submits its task, and commits the
step results that come back through :func:`pipeline.commit_result` — the one safe write path
of a local run — so the cache, ``verify``, ``summary.json`` and the artefacts' bytes are
those of a local run.

Workers read the inputs by path (a shared file system; a relative path is taken relative to
the client's working directory, which workers are told) or, with ``ship``, get every input's
bytes from the client (scattered once per distinct content).

Failures: a worker that dies is Dask's business (the scheduler runs its tasks elsewhere, up
to ``distributed.scheduler.allowed-failures`` times); as nothing is written before a
camera's results are back, a death leaves nothing half-written. A step that fails
(a :class:`~heikkila_cli.errors.HeikkilaError`) is a result like any other, not a task
error, so it is not retried: the camera fails once, named, and the others go on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import threading
import uuid
from dataclasses import dataclass
from typing import Callable

from heikkila_cli import __version__
from heikkila_cli.errors import HeikkilaError, InputError

MISSING = "need the optional package 'distributed': pip install 'heikkila-cli[dask]'"
CANCEL_TIMEOUT_S = 3.0
CLOSE_TIMEOUT_S = 30.0  # closing the client and a local cluster once the work is done (slow under load)


class StepError(HeikkilaError):
    """A step's error as it crosses the wire: its one-line text and exit code (an
    exception's own pickling keeps only its first argument, losing the path it names)."""

    def __init__(self, text: str, exit_code: int = 1):
        super().__init__(text)
        self.exit_code = exit_code

    def __reduce__(self):
        return (StepError, (self.message, self.exit_code))


@dataclass
class CameraDone:
    """What the client learns of one finished camera."""

    index: int
    outcome: object  # pipeline.CameraOutcome
    summary: dict
    worker: str | None  # the worker that ran it (None: it never came back)
    seconds: float  # compute time on the worker (sum of the steps)


LOCAL_WORKERS_PER_CORE = 4  # more worker processes than this per core only add memory and start-up time


def max_local_workers() -> int:
    return LOCAL_WORKERS_PER_CORE * (os.cpu_count() or 1)


def parse_cluster(spec: str) -> int:
    """``local:N`` → N, at most :func:`max_local_workers` (exit 2 otherwise)."""
    kind, _, n = spec.partition(":")
    if kind != "local" or not n.isdigit() or int(n) < 1:
        raise InputError(f"--cluster: expected local:N (N worker processes on this machine), got {spec!r}")
    if int(n) > max_local_workers():
        raise InputError(f"--cluster: local:{int(n)} is more than {max_local_workers()} worker processes "
                         f"({LOCAL_WORKERS_PER_CORE} per core of this machine's {os.cpu_count() or 1}): the limit")
    return int(n)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(f"--scheduler/--cluster {MISSING}") from None
    return distributed


@contextlib.contextmanager
def session(scheduler: str | None = None, local: int | None = None):
    """A client of a running scheduler, or of a new LocalCluster of ``local`` worker
    processes (one thread each: the pipeline is CPU-bound Python) on the loopback
    interface, closed (with the cluster it started) on leaving."""
    import logging

    distributed = _distributed()
    cluster = None
    if local is not None:
        cluster = distributed.LocalCluster(n_workers=local, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=None,
                                           silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
    else:
        try:
            client = distributed.Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler: cannot connect to {scheduler}: {exc}") from None
        except ValueError as exc:
            raise InputError(f"--scheduler: {exc} (expected tcp://HOST:PORT)") from None
    import asyncio

    timeouts = (TimeoutError, asyncio.TimeoutError)  # distinct classes before Python 3.11
    wait = CANCEL_TIMEOUT_S  # an interrupt or an error: close quickly
    try:
        yield client
        wait = CLOSE_TIMEOUT_S
    finally:  # a close that times out is not the run's failure: its results are in (workers die with us)
        try:
            client.close(timeout=wait)
        except timeouts:
            pass
        finally:
            if cluster is not None:
                try:
                    cluster.close(timeout=wait)
                except timeouts:
                    pass


def check_workers(client) -> None:
    """Every worker present runs this version of the tool (the cache key and the artefacts'
    bytes depend on it); a worker without it fails here, before any work (exit 2)."""
    try:
        versions = client.run(_worker_version)
    except Exception as exc:  # noqa: BLE001 - whatever the worker raised, one line
        raise InputError(f"a worker cannot run heikkila: {type(exc).__name__}: {exc}") from None
    bad = {w: v for w, v in versions.items() if v != __version__}
    if bad:
        w, v = next(iter(bad.items()))
        raise InputError(f"worker {w} runs heikkila {v}, this client {__version__}: install the same version")


def _worker_version() -> str:
    from heikkila_cli import __version__ as v

    return v


# ---------------------------------------------------------------------------- worker side


def _readers(cwd: str, shipped: dict | None):
    """``read(path)`` and ``images(path)`` on a worker: the client's bytes (``shipped``), or
    the file at the path as the client sees it (relative to its working directory ``cwd``),
    any error naming the path as the client gave it."""
    from heikkila_cli.pipeline import read_input

    if shipped is not None:
        def read(path: str) -> bytes:
            value = shipped.get(path)
            if isinstance(value, Exception):
                raise value
            if value is None:
                raise InputError("not shipped to this worker", path)
            return value

        def images(path: str) -> bytes | None:
            value = shipped.get(path)
            return value if isinstance(value, bytes) else None

        return read, images

    def read(path: str) -> bytes:
        full = os.path.join(cwd, path)
        try:
            return read_input(full)
        except HeikkilaError as exc:
            if exc.path == full:
                exc.path = path
            raise

    return read, lambda path: None


def measure_image(plan, i: int, data: bytes | None, cwd: str) -> dict:
    """Detect image ``i`` of a detect plan (``data``: its bytes, None: read the file, found
    relative to ``cwd``); the result names the image as the plan does."""
    from heikkila_cli.processes import quiet_numeric_warnings
    from heikkila_cli.steps import detect

    quiet_numeric_warnings()
    path = plan.paths[i]
    if data is None and not os.path.isabs(path):
        plan = dataclasses.replace(plan, paths=[*plan.paths[:i], os.path.join(cwd, path), *plan.paths[i + 1:]])
    result = detect.measure(plan, i, data)
    result["path"] = path
    return result


def _measure_all(plan, images, cwd: str) -> list[dict]:
    """Detect's images as one task each, submitted from this worker (it waits outside the
    worker's thread pool meanwhile); a single image is measured here."""
    n = len(plan.paths)
    data = [images(p) for p in plan.paths]
    if n < 2:
        return [measure_image(plan, i, data[i], cwd) for i in range(n)]
    from distributed import worker_client

    with worker_client() as c:
        plan_f = c.scatter(plan, hash=False)
        data_f = c.scatter(data, hash=False) if any(d is not None for d in data) else [None] * n
        futures = [c.submit(measure_image, plan_f, i, data_f[i], cwd, pure=False,
                            key=f"heikkila-image-{uuid.uuid4().hex}-{i}") for i in range(n)]
        return c.gather(futures)


def camera_task(job, state: dict, stored: dict, force: bool, cwd: str, shipped: dict | None,
                version: str):
    """One camera's pipeline on a worker: its step results (nothing written) and the
    worker's name."""
    from distributed import get_worker

    from heikkila_cli.pipeline import compute_camera
    from heikkila_cli.processes import quiet_numeric_warnings

    if version != __version__:
        raise RuntimeError(f"this worker runs heikkila {__version__}, the client {version}")
    quiet_numeric_warnings()
    read, images = _readers(cwd, shipped)
    results = compute_camera(job, state, stored, read, images, force=force,
                             measure_all=lambda plan, imgs: _measure_all(plan, imgs, cwd))
    for r in results:
        if r.error is not None:
            r.error = StepError(str(r.error), getattr(r.error, "exit_code", 1))
    return results, str(get_worker().name)


# ---------------------------------------------------------------------------- client side


def _ship(client, job, stored: dict) -> dict:
    """Every input of a camera's steps, and its existing artefacts (what a cached step's
    successors read), as scattered futures (the same content once) or the read error."""
    from heikkila_cli.pipeline import plan, read_input

    steps = plan(job)
    paths = sorted({p for s in steps for p in s.input_paths} | set(stored))
    data, out = {}, {}
    for p in paths:
        try:
            data[p] = read_input(p)
        except HeikkilaError as exc:
            out[p] = StepError(str(exc), exc.exit_code)
    if data:  # straight to the workers (not through the scheduler) unless the client says otherwise
        direct = True if client.direct_to_workers is None else client.direct_to_workers
        out.update(client.scatter(data, hash=True, direct=direct))
    return out


def run_cameras(client, jobs: list, force: bool = False, ship: bool = False,
                notify: Callable | None = None, on_camera: Callable[[CameraDone], None] | None = None,
                window: int | None = None) -> list[tuple]:
    """Run every camera on the client's cluster; returns ``(outcome, summary)`` per camera,
    in the jobs' order, as a local run does. ``notify(job, step, result)`` sees each step
    result as it is committed, ``on_camera`` each finished camera. At most ``window``
    cameras are in flight (default: twice the cluster's threads), so a batch of thousands
    neither floods the scheduler nor, with ``ship``, the workers' memory."""
    from distributed import as_completed

    from heikkila_cli.pipeline import CameraOutcome, camera_summary, commit_result, plan, prepare_dir, stored_digests

    cwd = os.getcwd()
    if window is None:
        window = max(4, 2 * sum(client.nthreads().values()))
    results: list = [None] * len(jobs)
    pending: dict = {}
    queue = iter(enumerate(jobs))
    ac = as_completed()

    def submit_next() -> bool:
        item = next(queue, None)
        if item is None:
            return False
        i, job = item
        state = prepare_dir(job)
        stored = stored_digests(job)
        shipped = _ship(client, job, stored) if ship else None
        fut = client.submit(camera_task, job, state, stored, force, cwd, shipped, __version__,
                            key=f"heikkila-camera-{job.name}-{uuid.uuid4().hex}", pure=False)
        pending[fut] = (i, job, state, shipped)
        ac.add(fut)
        return True

    def on_signal(signum, frame):  # Ctrl-C, SIGTERM: cancel what is in flight, then the usual exit
        canceller = threading.Thread(target=lambda: client.cancel(list(pending), force=True), daemon=True)
        canceller.start()
        canceller.join(CANCEL_TIMEOUT_S)
        handler = previous.get(signum)
        if callable(handler):
            handler(signum, frame)
        raise KeyboardInterrupt

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            previous[s] = signal.signal(s, on_signal)
    try:
        for _ in range(window):
            if not submit_next():
                break
        for fut in ac:
            i, job, state, shipped = pending.pop(fut)
            outcome = CameraOutcome(job.name, job.out_dir)
            worker, seconds = None, 0.0
            try:
                step_results, worker = fut.result()
            except Exception as exc:  # noqa: BLE001 - the camera fails, the batch goes on
                outcome.error = _task_error(exc)
                outcome.exit_code = 1
            else:
                steps = plan(job)
                for step, result in zip(steps, step_results):
                    commit_result(job, state, step, result, steps, outcome)
                    if notify is not None:
                        notify(job, step, result)
                    if result.status == "failed":  # (a write error here: the later results are not written)
                        break
                seconds = sum(r.seconds for r in step_results)
            del shipped, fut
            results[i] = (outcome, camera_summary(job))
            if on_camera is not None:
                on_camera(CameraDone(i, outcome, results[i][1], worker, seconds))
            submit_next()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return results


def _task_error(exc: BaseException) -> str:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return f"the workers running it died too often ({exc})"
    return f"internal error {type(exc).__name__}: {exc}"

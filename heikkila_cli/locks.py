"""One ``run`` at a time per output directory.

A run holds an exclusive ``flock`` on a lock file (``.heikkila-lock``, holding its pid) in
its output directory and in each camera's directory for the whole run, before it sweeps
stale temporaries or writes anything. A second run into the same directory does not wait:
it refuses at once (exit 2) naming the holder's pid, so it can never remove or replace the
first run's temporary files. The kernel drops the lock when its holder dies, even by
SIGKILL; the file itself is removed when the run ends (or by the signal handler), and one a
SIGKILL left is simply locked again by the next run.
"""

from __future__ import annotations

import contextlib
import os

from heikkila_cli.errors import InputError

LOCK_FILE = ".heikkila-lock"

# locks this process holds: (lock file, fd, pid of the process that took it)
_HELD: list[tuple[str, int, int]] = []


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "pid unknown"


def _acquire(directory: str) -> tuple[str, int]:
    import fcntl

    path = os.path.join(directory, LOCK_FILE)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError as exc:
            raise InputError(f"output directory: cannot create the lock file: {exc.strerror or exc}", path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _holder(fd)
            os.close(fd)
            raise InputError(f"output directory is in use by another heikkila run ({holder}); wait for it to end "
                             "or choose another output directory", directory) from None
        # the previous holder may have removed the file between our open and our lock: then
        # the lock is on a file nobody else will open; take the one at the path again
        try:
            same = os.path.samestat(os.stat(path), os.fstat(fd))
        except OSError:
            same = False
        if not same:
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        return path, fd


@contextlib.contextmanager
def locked(directories):
    """Hold the lock of every directory (made when missing) for the ``with`` block; exit 2
    naming the holder when another run has one of them."""
    taken: list[tuple[str, int, int]] = []
    try:
        for d in sorted({os.path.realpath(d) for d in directories}):
            try:
                os.makedirs(d, exist_ok=True)
            except OSError as exc:
                raise InputError(f"output directory: cannot create: {exc.strerror or exc}", d) from None
            path, fd = _acquire(d)
            entry = (path, fd, os.getpid())
            taken.append(entry)
            _HELD.append(entry)
        yield
    finally:
        for entry in reversed(taken):
            _release(entry)
            with contextlib.suppress(ValueError):
                _HELD.remove(entry)


def _release(entry: tuple[str, int, int]) -> None:
    path, fd, pid = entry
    if pid != os.getpid():  # a forked worker's copy: the parent releases it
        return
    with contextlib.suppress(OSError):
        os.unlink(path)  # while still holding it (see _acquire)
    with contextlib.suppress(OSError):
        os.close(fd)


def release_all() -> None:
    """Remove the lock files this process holds (the signal handler: the kernel drops the
    locks themselves at exit)."""
    for entry in list(_HELD):
        _release(entry)
    _HELD.clear()

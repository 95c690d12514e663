"""``python tests/hooked_cli.py ARGS``: the command line with its write path instrumented,
for tests that need a run held, or failing, at one particular write (a test helper: the
tool itself has no such hooks).

Every artefact reaches its place by ``os.replace(temporary, target)``; the hooks act on the
targets whose path ends with the given pattern (fnmatch, matched against ``*/PATTERN``):

* ``HOOK_STOP_AT=PATTERN``: the process stops itself (SIGSTOP) once, just before the first
  such rename, its temporary file complete on disk;
* ``HOOK_FAIL_AT=PATTERN``: every such write fails with ENOSPC, as on a full disk;
* ``HOOK_EXIT_DELAY_S=SECONDS``: ``os._exit`` (how the signal handler ends the process)
  waits first, as a loaded machine may keep a handler from running on: what the other
  threads do meanwhile must leave nothing behind.

Worker processes (forked) inherit the hooks.
"""

import errno
import fnmatch
import os
import signal
import sys

_replace = os.replace
_stopped = []


def _hooked_replace(src, dst, *args, **kwargs):
    target = os.fspath(dst)
    stop, fail = os.environ.get("HOOK_STOP_AT"), os.environ.get("HOOK_FAIL_AT")
    if stop and not _stopped and fnmatch.fnmatch(target, "*/" + stop):
        _stopped.append(target)
        os.kill(os.getpid(), signal.SIGSTOP)
    if fail and fnmatch.fnmatch(target, "*/" + fail):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return _replace(src, dst, *args, **kwargs)


os.replace = _hooked_replace

_exit = os._exit


def _delayed_exit(code):
    import time

    time.sleep(float(os.environ.get("HOOK_EXIT_DELAY_S") or 0))
    _exit(code)


os._exit = _delayed_exit

if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from heikkila_cli.cli.main import main

    sys.argv[0] = "heikkila"
    main()

"""Helpers for driving the command line in tests."""

from __future__ import annotations

import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_cli(*args, input=None, cwd=None, env=None):
    """Run ``python -m heikkila_cli ARGS`` in a subprocess; returns CompletedProcess (text)."""
    e = dict(os.environ)
    e["PYTHONPATH"] = REPO + os.pathsep + e.get("PYTHONPATH", "")
    e.pop("HEIKKILA_DEBUG", None)
    if env:
        e.update(env)
    return subprocess.run(
        [sys.executable, "-m", "heikkila_cli", *map(str, args)],
        input=input, capture_output=True, text=True, cwd=cwd or REPO, env=e, timeout=600,
    )


def assert_clean_failure(proc, code, *fragments):
    """Exit ``code``, one line on stderr naming what is wrong, no traceback."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in err, err
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1, err
    for frag in fragments:
        assert frag in err, (frag, err)


def assert_verify_catches(cfg, out, stored, tampers, cwd=None):
    """``verify`` of ``cfg`` fails (exit 1, DRIFT, the file named) against a copy of the run
    directory ``out`` in which one JSON file was edited, for each of ``tampers``
    ({what: (file name, function editing its parsed JSON in place)})."""
    import json
    import shutil

    for what, (fname, fn) in tampers.items():
        shutil.rmtree(stored, ignore_errors=True)
        shutil.copytree(out, stored)
        d = json.loads((stored / fname).read_text())
        fn(d)
        (stored / fname).write_text(json.dumps(d))
        p = run_cli("verify", cfg, "--against", stored, "-q", cwd=cwd)
        assert p.returncode == 1, (what, p.stdout, p.stderr)
        assert "DRIFT" in p.stdout and fname in p.stderr, what


def snapshot(directory):
    """{name: bytes} of every file in a directory (to prove nothing was written)."""
    out = {}
    for root, _, files in os.walk(directory):
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, directory)] = fh.read()
    return out

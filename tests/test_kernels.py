"""The compiled kernels: they work without a writable cache directory, and `--help` does
not load them (nor numpy)."""

from __future__ import annotations

import glob
import os
import subprocess
import sys

from cli_util import REPO

SNIPPET = """
import numpy as np
from heikkila_cli.model import inverse as inv
from heikkila_cli.model.camera import Sensor
s = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")
p = np.array([1.0039, 8.3431, 367.6093, 305.8503, -3.186e-3, 4.755e-5, 0.0, -3.275e-5, -1.565e-5])
u, v, ok, _ = inv.undistort_pixels(np.array([10.0, 700.0]), np.array([20.0, 500.0]), p, s, "exact")
print(repr(float(u[0])), repr(float(v[1])), bool(ok.all()))
"""


def _python(code, env=None):
    e = dict(os.environ)
    e["PYTHONPATH"] = REPO + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env or {})
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=600)


def test_unwritable_cache_falls_back_to_a_private_directory(tmp_path):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    ref = _python(SNIPPET)
    assert ref.returncode == 0, ref.stderr
    # the only locator numba may use points below a file: no cache location works
    env = {"NUMBA_CACHE_LOCATOR_CLASSES": "UserProvidedCacheLocator", "NUMBA_CACHE_DIR": str(blocker / "cache"),
           "TMPDIR": str(tmp_path)}
    p = _python(SNIPPET, env)
    assert p.returncode == 0, p.stderr
    assert p.stdout == ref.stdout and p.stdout.split()[2] == "True"
    assert glob.glob(str(tmp_path / "heikkila-numba-*" / "**" / "*.nbi"), recursive=True)


def test_help_loads_neither_numpy_nor_numba():
    code = ("import sys; from heikkila_cli.cli.main import cli\n"
            "try:\n    cli(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'numba', 'scipy', 'cv2') if m in sys.modules))")
    p = _python(code)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[]"

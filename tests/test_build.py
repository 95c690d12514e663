"""The kernels are compiled ahead of time (setup.py, Cython): nothing is compiled at run time,
nothing is written outside a command's outputs, and a command imports only what it uses
(issue 24)."""

from __future__ import annotations

import glob
import importlib
import importlib.machinery
import os
import re
import subprocess
import sys


from cli_util import REPO

PACKAGE = os.path.join(REPO, "heikkila_cli")
PYX = sorted(glob.glob(os.path.join(PACKAGE, "**", "*.pyx"), recursive=True))


def _module(pyx: str) -> str:
    return os.path.relpath(pyx, REPO)[:-4].replace(os.sep, ".")


def test_the_hot_loops_are_compiled_extension_modules():
    """Each kernel module is an extension module built from its .pyx (no Python module of the
    same name beside it: no second, pure-Python path)."""
    names = {_module(p) for p in PYX}
    assert {"heikkila_cli.model._kernels", "heikkila_cli.detect._centroid", "heikkila_cli.detect._grid",
            "heikkila_cli.detect._candidates", "heikkila_cli._textkernels"} <= names
    for pyx in PYX:
        mod = importlib.import_module(_module(pyx))
        assert mod.__file__.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)), mod.__file__
        assert not os.path.exists(pyx[:-4] + ".py"), pyx


def test_no_jit_compiler_is_a_dependency_or_imported():
    with open(os.path.join(REPO, "pyproject.toml"), encoding="utf-8") as fh:
        text = fh.read()
    deps = re.search(r"^dependencies = \[(.*?)^\]", text, re.S | re.M).group(1)
    assert "numpy" in deps and not re.search(r"numba|llvmlite", deps, re.I)
    assert re.search(r'requires = \[[^]]*"Cython', text)
    hits = []
    for path in glob.glob(os.path.join(PACKAGE, "**", "*.py*"), recursive=True):
        if path.endswith((".py", ".pyx", ".pxd")):
            with open(path, encoding="utf-8") as fh:
                if re.search(r"^\s*(import|from)\s+(numba|llvmlite)\b", fh.read(), re.M):
                    hits.append(path)
    assert hits == []


def _modules_after(args, tmp_path) -> set:
    """The modules a command has imported when it ends (run in a fresh interpreter)."""
    code = ("import sys, atexit\n"
            "atexit.register(lambda: print('MODULES', ' '.join(sorted(sys.modules)), file=sys.__stderr__))\n"
            "from heikkila_cli.cli.main import main\n"
            f"sys.argv = ['heikkila'] + {list(map(str, args))!r}\n"
            "main()\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                       env=dict(os.environ, PYTHONPATH=REPO))
    assert p.returncode == 0, p.stderr
    line = next(ln for ln in p.stderr.splitlines() if ln.startswith("MODULES "))
    return set(line.split()[1:])


def test_point_undistortion_imports_neither_scipy_nor_opencv(cube_artefacts, tmp_path):
    mods = _modules_after(["undistort", cube_artefacts / "cam.json", "--points", cube_artefacts / "pts.csv",
                           "-o", tmp_path / "out.csv", "-q"], tmp_path)
    assert "heikkila_cli.model._kernels" in mods  # the test sees the kernels being used
    assert not {m for m in mods if m.split(".")[0] in ("scipy", "cv2", "numba", "matplotlib", "rich")}


def test_a_one_view_calibration_imports_no_scipy_linalg(cube_artefacts, tmp_path):
    mods = _modules_after(["calibrate", cube_artefacts / "obs.json", "-o", tmp_path / "cam.json", "-q"], tmp_path)
    assert "heikkila_cli.model._kernels" in mods
    assert not {m for m in mods if m.split(".")[0] in ("numba", "cv2", "matplotlib")
                or m.startswith(("scipy.linalg", "scipy.optimize", "scipy.spatial"))}


def _state(root) -> dict:
    out = {}
    for d, dirs, files in os.walk(root):
        for name in dirs + files:
            st = os.lstat(os.path.join(d, name))
            out[os.path.join(d, name)] = (st.st_size, st.st_mtime_ns)
    return out


def test_commands_write_nothing_outside_their_outputs(cube_artefacts, tmp_path):
    """With HOME and TMPDIR empty directories of their own and bytecode writing off (Python's
    own, not ours), detect, calibrate, fit-inverse and undistort leave HOME, TMPDIR, the
    package and the working directory as they were: no kernel cache, no config, no stray file.
    Run as the unprivileged user nobody where we are root (a read-only install's user)."""
    home, tmp, out, cwd = (tmp_path / n for n in ("home", "tmp", "out", "cwd"))
    for d in (home, tmp, out, cwd):
        d.mkdir()
        d.chmod(0o777)
    os.chmod(tmp_path, 0o755)
    inputs = tmp_path / "in"
    inputs.mkdir()
    for name in ("obs.json", "cam.json", "pts.csv"):
        (inputs / name).write_bytes((cube_artefacts / name).read_bytes())
    planar = os.path.join(REPO, "sample_data", "planar")
    commands = [
        ["detect", "--target", os.path.join(REPO, "configs", "targets", "circles_11x8.yaml"), "--camera",
         os.path.join(REPO, "configs", "cameras", "sony.yaml"), os.path.join(planar, "view_000.png"),
         os.path.join(planar, "view_001.png"), "-o", out / "det.json", "-q"],
        ["calibrate", inputs / "obs.json", "-o", out / "cam.json", "-q"],
        ["fit-inverse", inputs / "cam.json", "-o", out / "inv.json", "-q"],
        ["undistort", inputs / "cam.json", "--points", inputs / "pts.csv", "-o", out / "u.csv", "-q"],
    ]
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": REPO, "HOME": str(home),
           "TMPDIR": str(tmp), "PYTHONDONTWRITEBYTECODE": "1"}
    prefix = []
    if hasattr(os, "geteuid") and os.geteuid() == 0 and os.path.exists("/usr/sbin/runuser"):
        prefix = ["/usr/sbin/runuser", "-u", "nobody", "--"]
        probe = subprocess.run(prefix + [sys.executable, "-c", "import heikkila_cli.model._kernels"],
                               capture_output=True, env=env, cwd=cwd)
        if probe.returncode != 0:  # the source tree is not readable by nobody here
            prefix = []
    watched = [home, tmp, cwd, inputs, PACKAGE]
    before = {str(r): _state(r) for r in watched}
    for args in commands:
        p = subprocess.run(prefix + [sys.executable, "-m", "heikkila_cli", *map(str, args)], capture_output=True,
                           text=True, env=env, cwd=cwd, timeout=600)
        assert p.returncode == 0, (args[0], p.stderr)
    assert sorted(os.listdir(out)) == ["cam.json", "det.json", "inv.json", "u.csv"]
    for r in watched:
        after = _state(r)
        assert after == before[str(r)], sorted(set(after) ^ set(before[str(r)]))[:5]


def test_commands_run_one_blas_thread_unless_told_otherwise(tmp_path):
    """The CLI sets OPENBLAS_NUM_THREADS=1 before numpy loads (OpenBLAS's idle threads cost a
    process ~0.1 s of CPU), and keeps a value the user set."""
    code = ("import os, sys\nfrom heikkila_cli.cli.main import main\n"
            "sys.argv = ['heikkila', '--version']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "import numpy\nprint('BLAS', os.environ.get('OPENBLAS_NUM_THREADS'))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env["PYTHONPATH"] = REPO
    got = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, cwd=tmp_path)
           for e in (env, dict(env, OPENBLAS_NUM_THREADS="2"))]
    assert [p.stdout.split()[-1] for p in got] == ["1", "2"], [p.stderr for p in got]

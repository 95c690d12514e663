"""A new user's install, timed: a fresh virtual environment, ``pip install .`` of a clean copy
of the repository (``git archive HEAD``: no build left in the work tree), then what issue 24
asks of it.

* the install's wall time (downloads from the package index included, so it depends on the
  network and pip's cache; the compile of the kernels is part of it) and what it installed:
  numba and llvmlite must not be there;
* ``heikkila run`` on the demo, the first run into an empty directory against a second
  ``heikkila run --force``: CPU of each (user + system), whole processes;
* a read-only install: site-packages made read-only and the commands run as the unprivileged
  user ``nobody`` (where this machine has it and we are root) with an unwritable HOME and an
  empty TMPDIR: first and second call of ``heikkila run`` (into a directory of its own), and
  every file outside the output directory that changed (none may);
* ``pip wheel .`` and the wheel installed into another venv with no compiler (``CC=false``):
  the demo runs from it;
* the sdist (``python -m build --sdist``): it carries every kernel source (.pyx, .pxd, .h)
  and no generated C, and a wheel built from it holds every compiled module.

Run: python benchmarks/install.py [--keep DIR]   (takes a few minutes)
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import startup  # noqa: E402  (its whole-process timer)


def sh(args, **kw) -> subprocess.CompletedProcess:
    p = subprocess.run(args, capture_output=True, text=True, **kw)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, args))}: exit {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
    return p


def cpu_run(args, env=None, cwd=None, user=None) -> tuple[float, float]:
    """(wall, CPU) of one whole process (as ``user`` through runuser where given)."""
    return startup._run(["runuser", "-u", user, "--", *args] if user else args, cwd=cwd, env=env)


def tree_state(root) -> dict:
    """{path: (size, mtime_ns)} of every file and directory under root."""
    out = {}
    for d, dirs, files in os.walk(root):
        for name in dirs + files:
            p = os.path.join(d, name)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            out[p] = (st.st_size, st.st_mtime_ns)
    return out


def changed(before: dict, after: dict) -> list[str]:
    return sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p))


def venv(path) -> tuple[str, dict]:
    sh([sys.executable, "-m", "venv", path])
    py = os.path.join(path, "bin", "python")
    sh([py, "-m", "pip", "install", "--quiet", "--upgrade", "pip"])
    env = dict(os.environ, PATH=os.path.join(path, "bin") + os.pathsep + os.environ.get("PATH", ""))
    env.pop("PYTHONPATH", None)
    return py, env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", help="work in this directory and keep it (default: a temporary one)")
    args = ap.parse_args()
    work = args.keep or tempfile.mkdtemp(prefix="heikkila-install-")
    os.makedirs(work, exist_ok=True)
    os.chmod(work, 0o755)
    src = os.path.join(work, "src")
    os.makedirs(src, exist_ok=True)
    archive = subprocess.run(["git", "-C", REPO, "archive", "HEAD"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", src], input=archive, check=True)
    head = sh(["git", "-C", REPO, "log", "-1", "--format=%h %cd", "--date=short"]).stdout.strip()
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; commit {head}; {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}; Python {sys.version.split()[0]}")

    py, env = venv(os.path.join(work, "venv"))
    t = time.perf_counter()
    sh([py, "-m", "pip", "install", "--quiet", "."], cwd=src, env=env)
    t_install = time.perf_counter() - t
    listed = sh([py, "-m", "pip", "list", "--format=freeze"], env=env).stdout.lower()
    jit = [n for n in ("numba", "llvmlite") if f"\n{n}==" in "\n" + listed]
    print(f"pip install . (fresh venv, downloads included): {t_install:.1f} s; numba/llvmlite installed: "
          f"{', '.join(jit) or 'no'}")

    demo = os.path.join(work, "demo")
    heikkila = os.path.join(work, "venv", "bin", "heikkila")
    first = cpu_run([heikkila, "run", "--output-dir", demo, "-q"], env=env, cwd=src)
    again = cpu_run([heikkila, "run", "--force", "--output-dir", demo, "-q"], env=env, cwd=src)
    print(f"heikkila run, first after install: wall {first[0]:.2f} s, CPU {first[1]:.2f} s; run --force: wall "
          f"{again[0]:.2f} s, CPU {again[1]:.2f} s; first - second CPU {first[1] - again[1]:+.2f} s")

    # a read-only install, an unprivileged user, an unwritable HOME, an empty TMPDIR
    site = sh([py, "-c", "import heikkila_cli, os; print(os.path.dirname(os.path.dirname(heikkila_cli.__file__)))"],
              env=env).stdout.strip()
    user = "nobody" if os.geteuid() == 0 and shutil.which("runuser") else None
    if user and subprocess.run(["runuser", "-u", user, "--", py, "-c", "import heikkila_cli"], env=env,
                               capture_output=True).returncode != 0:
        user = None  # nobody cannot run this interpreter (e.g. pyenv under /root): as ourselves
    home, tmp, out = (os.path.join(work, n) for n in ("home", "tmp", "ro-out"))
    for d in (home, tmp, out):
        os.makedirs(d, exist_ok=True)
    sh(["chmod", "-R", "a-w", site, home])
    os.chmod(tmp, 0o1777)
    os.chmod(out, 0o777)
    ro_env = dict(env, HOME=home, TMPDIR=tmp)
    watch = [site, home, tmp, src]
    before = {r: tree_state(r) for r in watch}
    try:
        a = cpu_run([heikkila, "run", "--output-dir", os.path.join(out, "a"), "-q"], env=ro_env, cwd=src, user=user)
        b = cpu_run([heikkila, "run", "--output-dir", os.path.join(out, "b"), "-q"], env=ro_env, cwd=src, user=user)
    finally:
        sh(["chmod", "-R", "u+w", site, home])
    written = [p for r in watch for p in changed(before[r], tree_state(r))]
    print(f"read-only install ({'as ' + user if user else 'as this user'}, HOME unwritable, empty TMPDIR): first "
          f"heikkila run CPU {a[1]:.2f} s (wall {a[0]:.2f} s), second {b[1]:.2f} s (wall {b[0]:.2f} s); files "
          f"written outside the output directory: {len(written)}" + (f" {written[:5]}" if written else ""))

    # a wheel, installed where there is no compiler
    wheels = os.path.join(work, "wheels")
    t = time.perf_counter()
    sh([py, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", wheels, "."], cwd=src, env=env)
    t_wheel = time.perf_counter() - t
    whl = [f for f in os.listdir(wheels) if f.endswith(".whl")]
    py2, env2 = venv(os.path.join(work, "venv-wheel"))
    env2.update(CC="false", CXX="false", LDSHARED="false")
    sh([py2, "-m", "pip", "install", "--quiet", os.path.join(wheels, whl[0])], env=env2)
    w = cpu_run([os.path.join(work, "venv-wheel", "bin", "heikkila"), "run", "--output-dir",
                 os.path.join(work, "demo-wheel"), "-q"], env=env2, cwd=src)
    print(f"pip wheel .: {t_wheel:.1f} s, {whl[0]}; installed with CC=false into a fresh venv: heikkila run "
          f"CPU {w[1]:.2f} s")

    # the sdist carries the kernels' sources, and a wheel built from it all compiled modules
    import tarfile
    import zipfile

    sh([py, "-m", "pip", "install", "--quiet", "build"], env=env)
    sdist_dir = os.path.join(work, "sdist")
    sh([py, "-m", "build", "--sdist", "--outdir", sdist_dir, "."], cwd=src, env=env)
    tgz = os.path.join(sdist_dir, os.listdir(sdist_dir)[0])
    names = tarfile.open(tgz).getnames()
    pyx = sorted(n.split("/", 1)[1] for n in names if n.endswith(".pyx"))
    want = sorted(os.path.relpath(os.path.join(d, f), src) for d, _, fs in os.walk(os.path.join(src, "heikkila_cli"))
                  for f in fs if f.endswith(".pyx"))
    generated = [n for n in names if n.endswith((".c", ".so"))]
    sh([py, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", os.path.join(work, "wheels-sdist"), tgz], env=env)
    whl2 = os.path.join(work, "wheels-sdist", os.listdir(os.path.join(work, "wheels-sdist"))[0])
    so = [n for n in zipfile.ZipFile(whl2).namelist() if n.endswith(".so")]
    print(f"sdist {os.path.basename(tgz)}: {len(pyx)} .pyx (all of the tree's {len(want)}: {pyx == want}), "
          f"{len(generated)} generated .c/.so; the wheel built from it has {len(so)} compiled modules")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

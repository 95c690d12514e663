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


def test_plain_table_fast_path_reads_and_writes_as_the_general_path(tmp_path):
    """A plain CSV takes the compiled path; the same table with a comment line takes the
    line-by-line path; both give the same numbers and the same output rows."""
    import numpy as np

    from heikkila_cli.pointtables import _FastRows, format_uv_table as format_point_table, read_uv_table as read_point_table

    rng = np.random.default_rng(2)
    u, v = rng.uniform(-0.5, 767.5, 500), rng.uniform(-0.5, 575.5, 500)
    cells = [repr(float(x)) for x in u[:200]] + [f"{x:.12g}" for x in u[200:400]] + [f"{x:.3e}" for x in u[400:]]
    u = np.array([float(c) for c in cells])
    body = "".join(f"p{i},{c},{float(y)!r},ä\n" for i, (c, y) in enumerate(zip(cells, v)))
    plain, other = tmp_path / "plain.csv", tmp_path / "other.csv"
    plain.write_text("name,u,v,note\n" + body)
    other.write_text("# a comment\nname,u,v,note\n" + body)
    a, b = read_point_table(str(plain)), read_point_table(str(other))
    assert isinstance(a[2], _FastRows) and not isinstance(b[2], _FastRows)
    np.testing.assert_array_equal(a[5], u)
    np.testing.assert_array_equal(a[5], b[5])
    np.testing.assert_array_equal(a[6], b[6])
    uc, vc = a[5] * 1.5 - 0.0, np.where(np.arange(500) % 7 == 0, np.nan, a[6] / 3.0)
    assert format_point_table(*a[:5], uc, vc) == format_point_table(*b[:5], uc, vc)
    assert format_point_table(*a[:5], uc, vc).splitlines()[8] == f"p7,{uc[7]:.15g},nan,ä"


def test_decimal_fast_path_is_exact_or_declines():
    import numpy as np

    from heikkila_cli._textkernels import parse_floats

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1e4, 1e4, 3000), 10.0 ** rng.uniform(-30, 30, 3000)])
    good = [repr(float(a)) for a in x] + [f"{a:.15g}" for a in x] + ["-0", "0.000123", "1E-3", "+4.5", ".5", "5.", "007"]
    bad = ["nan", "inf", "1e", "--1", "1.2.3", "", "0x10", "1e99999", "12345678901234567890"]
    texts = good + bad
    data = "\n".join(texts).encode()
    ends = np.cumsum([len(t) + 1 for t in texts]) - 1
    spans = np.stack([ends - [len(t) for t in texts], ends], axis=1).astype(np.int64)
    out, exact = np.zeros(len(texts)), np.zeros(len(texts), dtype=bool)
    parse_floats(np.frombuffer(data, dtype=np.uint8), spans, out, exact)
    assert exact[:len(good)].mean() > 0.5 and not exact[len(good):].any()
    for t, y, e in zip(good, out, exact):
        assert not e or (y == float(t) and np.signbit(y) == np.signbit(float(t))), t


def test_compiled_g15_formatting_is_printf():
    """The compiled %.15g (artefact arrays, point tables) against C's printf via Python,
    halves and powers of ten included; magnitudes it does not handle go to printf."""
    import numpy as np

    from heikkila_cli.numtext import format_g15

    rng = np.random.default_rng(4)
    x = np.concatenate([rng.uniform(-1e4, 1e4, 5000), 10.0 ** rng.uniform(-8, 15, 5000) * rng.choice([-1, 1], 5000),
                        np.arange(-500, 500) * 0.5, np.arange(1, 3000) * 2.0 ** -10, 10.0 ** np.arange(-8, 15),
                        [999999999999999.5, 99999999999999.95, 0.1 + 0.2, 1 + 2.0 ** -52, -0.0, np.nan, np.inf]])
    ref = [("%.15g" % (v + 0.0)) if np.isfinite(v) else "null" for v in x]
    assert format_g15(x, nan="null") == ref
    wide = np.r_[1e20, 3e-12, x[:100]]
    assert format_g15(wide) == ["%.15g" % v if np.isfinite(v) else "nan" for v in wide + 0.0]


def test_point_table_plain_fast_path_equals_line_by_line(monkeypatch):
    import numpy as np

    from heikkila_cli import pointtables

    rng = np.random.default_rng(5)
    n = rng.normal(size=(50, 3))
    rows = np.column_stack([rng.uniform(-50, 50, (50, 3)), rng.uniform(0, 767, (50, 2)), n])
    text = "\n".join((", " if i % 3 else " ").join(repr(float(x)) for x in r) for i, r in enumerate(rows)) + "\n"
    assert pointtables._parse_plain(text) is not None
    fast = pointtables.parse_point_table(text, "t.txt")
    monkeypatch.setattr(pointtables, "_parse_plain", lambda t: None)
    slow = pointtables.parse_point_table(text, "t.txt")
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.linalg.norm(fast[2], axis=1), 1.0, rtol=1e-15)

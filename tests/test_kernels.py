"""The compiled kernels: the camera model's need no JIT cache, and `--help` does not load
them (nor numpy)."""

from __future__ import annotations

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


def test_many_arrays_json_is_printf_per_value():
    """``numtext.json_lists`` (all of an artefact's arrays in one compiled pass) against
    Python's own formatting of each value: %.15g with -0 as 0, null, integers as str."""
    import json

    import numpy as np

    from heikkila_cli.numtext import json_lists

    rng = np.random.default_rng(7)
    arrays = [rng.normal(size=(40, 2)), np.arange(-5, 90), rng.normal(size=3) * 1e-9,
              10.0 ** rng.uniform(-12, 20, 200) * rng.choice([-1, 1], 200),
              np.array([0.0, -0.0, np.nan, -np.inf, 1e-8, 999999999999999.5, 1e15, 2.0 ** 60]),
              np.array([2**60, -3, 10**15, 10**15 - 1, 0]), np.zeros((0, 3)), np.zeros(0, dtype=np.int64),
              np.array([[1, 2], [3, 4]], dtype=np.uint8)]

    def one(v, integer):
        if integer:
            return str(int(v))
        return "%.15g" % (v + 0.0) if np.isfinite(v) else "null"

    for a, text in zip(arrays, json_lists(arrays)):
        items = [one(v, a.dtype.kind in "iu") for v in a.ravel().tolist()]
        if a.ndim == 2:
            k = a.shape[1]
            ref = "[" + ",".join("[" + ",".join(items[i:i + k]) + "]" for i in range(0, len(items), k)) + "]"
        else:
            ref = "[" + ",".join(items) + "]"
        assert text == ref
        json.loads(text)


def _lm_scene():
    import numpy as np
    from synthetic import SONY, TABLE1, planar_views

    views, poses = planar_views(TABLE1, n_views=3, noise=0.05, seed=2)
    P = np.array([np.concatenate(p) for p in poses]) + 1e-3  # off the minimum: e is not 0
    return views, P, TABLE1.copy(), SONY


def test_lm_blocks_are_the_normal_equations_of_the_model():
    """The fused residual + normal-equation pass of LM against JᵀJ and Jᵀe of a Jacobian
    by central differences of eqs 1–6 (``camera.project``), dense over intrinsics and poses."""
    import numpy as np

    from heikkila_cli.model import kernels
    from heikkila_cli.model.camera import project

    views, P, p, sensor = _lm_scene()
    free = np.array([0, 1, 2, 3, 4, 5, 7, 8], dtype=np.int64)
    X = np.concatenate([v.object for v in views])
    obs = np.concatenate([v.image for v in views])
    bounds = np.cumsum([0] + [v.n for v in views]).astype(np.int64)
    m, V = free.size, len(views)

    def residuals(x):
        q = p.copy()
        q[free] = x[:m]
        return np.concatenate([(project(v.object, x[m + 6 * k:m + 6 * k + 3], x[m + 6 * k + 3:m + 6 * k + 6], q, sensor)
                                - v.image).ravel() for k, v in enumerate(views)])

    x0 = np.concatenate([p[free], P.ravel()])
    J = np.empty((2 * len(X), x0.size))
    for c in range(x0.size):
        h = 1e-6 * max(abs(x0[c]), 1e-2)
        xp, xm = x0.copy(), x0.copy()
        xp[c] += h
        xm[c] -= h
        J[:, c] = (residuals(xp) - residuals(xm)) / (2 * h)
    e0 = residuals(x0)
    e = np.empty((len(X), 2))
    Av, B, C = np.empty((V, m, m)), np.empty((V, m, 6)), np.empty((V, 6, 6))
    gv, g_e = np.empty((V, m)), np.empty((V, 6))
    z = kernels.lm_blocks(X, obs, bounds, P, p, sensor.Du, sensor.Dv, free, True, e, Av, B, C, gv, g_e)
    assert z > 0
    A, g_i = np.empty((m, m)), np.empty(m)
    kernels.view_sums(Av, gv, A, g_i)
    np.testing.assert_allclose(e.ravel(), e0, rtol=0, atol=1e-9)
    H, g = J.T @ J, J.T @ e0
    scale = np.sqrt(np.outer(np.diag(H), np.diag(H)))
    # central differences are good to ~1e-8 relative here; a wrong term is off by O(1)
    np.testing.assert_allclose(A / scale[:m, :m], H[:m, :m] / scale[:m, :m], rtol=0, atol=1e-6)
    np.testing.assert_allclose(g_i, g[:m], rtol=1e-5, atol=1e-6 * np.abs(g[:m]).max())
    for k in range(V):
        s = slice(m + 6 * k, m + 6 * k + 6)
        np.testing.assert_allclose(B[k] / scale[:m, s], H[:m, s] / scale[:m, s], rtol=0, atol=1e-6)
        np.testing.assert_allclose(C[k] / scale[s, s], H[s, s] / scale[s, s], rtol=0, atol=1e-6)
        np.testing.assert_allclose(g_e[k], g[s], rtol=1e-5, atol=1e-6 * np.abs(g[s]).max())


def test_lm_pass_in_parts_on_threads_gives_the_bits_of_one_part(monkeypatch):
    """LM's compiled pass over views cut into three parts on threads: the same residuals,
    parameters, covariance and poses, bit for bit, as one part (each view writes its own
    blocks, added in view order afterwards); and the parts are really used."""
    import numpy as np
    from synthetic import SONY, TABLE1, planar_views

    from heikkila_cli.model import estimate as E
    from heikkila_cli.model import kernels

    views, _ = planar_views(TABLE1, n_views=30, noise=0.05, seed=4)
    n_pts = sum(v.n for v in views)
    real = kernels.lm_blocks
    calls = []

    def spy(X, obs, starts, *rest):
        calls.append(starts.size - 1)
        return real(X, obs, starts, *rest)

    monkeypatch.setattr(kernels, "lm_blocks", spy)
    results = {}
    for parts in (1, 3):
        monkeypatch.setattr(E, "cores", lambda parts=parts: parts)
        monkeypatch.setattr(E, "LM_PART_POINTS", n_pts // parts // 2 if parts > 1 else n_pts + 1)
        calls.clear()
        r = E.calibrate(views, SONY, fixed={"k3"}).result
        results[parts] = (r.params, r.cov, r.std, np.array([np.concatenate(p) for p in r.poses]),
                          np.concatenate(r.residuals))
        assert (max(calls) == len(views)) == (parts == 1) and (min(calls) < 15) == (parts == 3), calls
    for a, b in zip(results[1], results[3]):
        assert a.tobytes() == b.tobytes()


def test_schur_step_solves_the_damped_normal_equations():
    """The Schur-complement step (kernels.schur_step/schur_back) against a dense solve of
    (JᵀJ + λ·D)·δ = −Jᵀe assembled from the same blocks."""
    import numpy as np

    from heikkila_cli.model.estimate import _solve

    rng = np.random.default_rng(3)
    m, V = 5, 4
    J = rng.normal(size=(200, m + 6 * V))
    view = np.repeat(np.arange(V), 50)
    for k in range(V):  # each row sees the intrinsics and its own view's pose only
        J[view != k, m + 6 * k:m + 6 * k + 6] = 0.0
    e = rng.normal(size=200)
    H, g = J.T @ J, J.T @ e
    A = H[:m, :m].copy()
    B = np.stack([H[:m, m + 6 * k:m + 6 * k + 6] for k in range(V)])
    C = np.stack([H[m + 6 * k:m + 6 * k + 6, m + 6 * k:m + 6 * k + 6] for k in range(V)])
    g_i, g_e = g[:m].copy(), g[m:].reshape(V, 6).copy()
    lam = 0.3
    d = np.diag(H) * rng.uniform(1.0, 2.0, H.shape[0])
    di, de = _solve(A, B, C, g_i, g_e, lam, d[:m], d[m:].reshape(V, 6))
    ref = np.linalg.solve(H + lam * np.diag(d), -g)
    np.testing.assert_allclose(np.concatenate([di, de.ravel()]), ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())


def _observations_text(rng, mutate=None):
    import json

    import numpy as np

    def num(x):
        return rng.choice([repr(float(x)), f"{x:.6e}", f"{x:.4E}", f"{x:.15g}"])

    views = []
    for k in range(4):
        n = 30 if k != 2 else 5  # view 2: columns too short for the compiled scan
        ids = list(range(n))
        obj = [[int(i % 6) * 20, float(i // 6) * 20.0, 0] for i in ids]
        img = rng.uniform(0, 700, (n, 2))
        nrm = [[0, 0, -1.0]] * n
        pts = {"id": "IDS", "object": obj, "image": "IMG", "normal": nrm}
        if k == 3:
            pts["weight"] = [1.5] * (n - 1) + [2]  # an extra column
        v = {"name": f"v[{k}], \\\"quoted\\\" [1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17]", "status": "ok", "points": pts,
             "info": {"long": list(range(20)) + [0.5], "nested": [[[1, 2]] * 20]}}
        text = json.dumps(v)
        text = text.replace('"IDS"', "[" + ",".join(map(str, ids)) + "]")
        text = text.replace('"IMG"', "[" + ",".join("[" + num(a) + " , " + num(b) + "]" for a, b in img) + "]")
        views.append(text)
    head = {"kind": "heikkila/observations", "schema_version": 2, "inputs": [],
            "camera": {"name": "c", "image_size": [768, 576], "sensor_size_mm": [6.2031, 4.6515]},
            "target": {"type": "symmetric-circle-grid"}}
    text = json.dumps(head)[:-1] + ', "views": [\n' + ",\n".join(views) + "]}"
    return mutate(text) if mutate else text


def test_observations_compiled_columns_read_as_the_json_parser(tmp_path, monkeypatch):
    """load_observations' compiled column scan against the plain path (the standard JSON
    parser, element checks): the same arrays and fields, the same errors."""
    import numpy as np
    import pytest

    from heikkila_cli import artefacts
    from heikkila_cli.errors import InputError

    rng = np.random.default_rng(11)
    mutations = [None,
                 lambda t: t.replace('"id": [0,1,2', '"id": [0,1.0,2', 1),
                 lambda t: t.replace('"id": [0,1,2', '"id": [0,9007199254740993,2', 1),
                 lambda t: t.replace('"id": [0,1,2', '"id": [0,0,2', 1),
                 lambda t: t.replace("[0, 0, -1.0]", "[0, 0, 1e400]", 1),
                 lambda t: t.replace("[0, 0, -1.0]", "[0, 0, 0]", 1),
                 lambda t: t.replace('"status": "ok"', '"status": "ok", "status": "ok"', 1),
                 lambda t: t.replace("[20, 0.0, 0]", "[20, 0.0]", 1),
                 lambda t: t.replace(" , ", " ,, ", 1)]
    for i, mutate in enumerate(mutations):
        path = tmp_path / f"obs{i}.json"
        path.write_text(_observations_text(rng, mutate))
        results = []
        for fast in (True, False):
            if not fast:
                monkeypatch.setattr(artefacts, "_json_with_columns", lambda text, p, raw=None: None)
            try:
                o = artefacts.load_observations(str(path))
                results.append([(v.name, v.ids, v.object, v.image, v.normal, v.extra, v.info) for v in o.views])
            except InputError as exc:
                results.append(str(exc))
            monkeypatch.undo()
        fast, slow = results
        if isinstance(slow, str) or isinstance(fast, str):
            assert fast == slow, i
            continue
        assert i == 0
        assert artefacts._json_with_columns(path.read_text(), str(path)) is not None
        for a, b in zip(fast, slow):
            assert a[0] == b[0] and a[6] == b[6] and a[5].keys() == b[5].keys()
            for x, y in zip(a[1:5], b[1:5]):
                assert x.dtype == y.dtype
                np.testing.assert_array_equal(x, y)
            for key in a[5]:
                np.testing.assert_array_equal(a[5][key], b[5][key])
        with pytest.raises(AssertionError):  # the comparison can fail: a changed value shows
            np.testing.assert_array_equal(fast[0][3], slow[0][3] + 1e-12)

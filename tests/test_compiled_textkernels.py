"""The compiled text kernels (heikkila_cli/_textkernels.pyx) against their plain-Python
reference (tests/oracles/textkernels.py, the numba source run as Python), exactly: same
return values, same bytes, same bits; and format_g15 / parse_floats against Python's own
``'%.15g' %`` and ``float()`` (what their docstrings promise)."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import textkernels as ref

from heikkila_cli import _textkernels as tk


def _buf(text: bytes) -> np.ndarray:
    return np.frombuffer(text, dtype=np.uint8)  # read-only, as the callers pass it


def _spans(texts: list[bytes]):
    data = b"\n".join(texts)
    ends = np.cumsum([len(t) + 1 for t in texts]) - 1
    return data, np.stack([ends - [len(t) for t in texts], ends], axis=1).astype(np.int64)


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float).view(np.uint64)


# ----------------------------------------------------------------------------- scan, assemble

TABLES = [
    b"1,2,3\n4,5,6\n",
    b"1,2,3\n4,5,6",                      # no final newline
    b"1,2,3\r\n4,5,6\r\n",                # CRLF: the \r stays in the last field
    b"1,2,3\n4,5\n7,8,9\n",               # a short row
    b"1,2,3\n4,5,6,7\n",                  # a long row
    b",,\n,,\n",                          # empty fields
    b"a,b,c",                             # one row, no newline
    b"1\t2\t3\n4\t5\t6\n",                # another delimiter than the one scanned for
    b"x,1.5,-2e3,y\nz,.5,7.,w\n",
]


@pytest.mark.parametrize("body", TABLES)
@pytest.mark.parametrize("nf, ia, ib", [(3, 0, 2), (3, 1, 2), (4, 1, 2), (3, 0, 1)])
def test_scan_equals_reference(body, nf, ia, ib):
    n = body.count(b"\n") + (not body.endswith(b"\n"))
    got = [np.zeros((n, 2), dtype=np.int64), np.zeros((n, 4), dtype=np.int64)]
    want = [a.copy() for a in got]
    r1 = tk.scan(_buf(body), ord(","), nf, ia, ib, *got)
    r2 = ref.scan(_buf(body), ord(","), nf, ia, ib, *want)
    assert r1 == r2
    if r1 >= 0:  # on a bad row both stop part way; the arrays are not used
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
    assert (r1 == tk.Scan.WRONG_FIELD_COUNT) == (r2 == -1)


def test_scan_then_assemble_equals_reference():
    rng = np.random.default_rng(3)
    rows_text = [b",".join(b"%d" % rng.integers(0, 10 ** rng.integers(0, 6)) for _ in range(4)) for _ in range(60)]
    body = b"\n".join(rows_text)  # no final newline
    n = len(rows_text)
    rows, fields = np.zeros((n, 2), dtype=np.int64), np.zeros((n, 4), dtype=np.int64)
    assert tk.scan(_buf(body), ord(","), 4, 1, 3, rows, fields) == n
    ta, tb = (("\n".join("%.15g" % v for v in rng.normal(size=n) * 10.0 ** k) + "\n").encode() for k in (0, 5))
    offs = []
    for t in (ta, tb):
        o = np.zeros(n + 1, dtype=np.int64)
        o[1:] = np.flatnonzero(_buf(t) == 10) + 1
        offs.append(o)
    out1, out2 = np.zeros(len(body) + 1 + len(ta) + len(tb), np.uint8), np.zeros(len(body) + 1 + len(ta) + len(tb), np.uint8)
    u1 = tk.assemble(_buf(body), rows, fields, _buf(ta), offs[0], _buf(tb), offs[1], out1)
    u2 = ref.assemble(_buf(body), rows, fields, _buf(ta), offs[0], _buf(tb), offs[1], out2)
    assert u1 == u2 and out1.tobytes() == out2.tobytes()
    lines = out1[:u1].tobytes().decode().splitlines()
    assert lines[7].split(",")[1] == ta.decode().splitlines()[7]


# ----------------------------------------------------------------------------- parse_floats

EDGE_TEXTS = [b"0", b"-0", b"+0", b"0.0", b"-0.0", b"1", b"-1", b"007", b".5", b"5.", b"-.5", b"1e0", b"1E-3",
              b"+4.5", b"1e22", b"1e23", b"1e-22", b"1e-23", b"9007199254740991", b"9007199254740992",
              b"9007199254740993", b"123456789012345678", b"1234567890123456789", b"0.000000000000000000001",
              b"100000000000000000000000", b"1.7976931348623157e308", b"5e-324", b"2.2250738585072014e-308",
              b"nan", b"inf", b"-inf", b"1e", b"1e+", b"--1", b"1.2.3", b"", b"0x10", b"1e99999", b"1e0000000001",
              b".", b"-", b"e5", b" 1", b"1 ", b"1_0", b"1d5", b"4.35", b"0.1", b"0.3", b"3.0e-5", b"-2.5E+10"]


def _random_decimals(rng, n):
    out = []
    for _ in range(n):
        nd = int(rng.integers(1, 18))
        digits = "".join(str(d) for d in rng.integers(0, 10, nd))
        point = int(rng.integers(0, nd + 1))
        s = digits[:point] + "." + digits[point:] if rng.random() < 0.7 else digits
        if rng.random() < 0.5:
            s += "e%d" % rng.integers(-30, 31)
        if rng.random() < 0.5:
            s = "-" + s
        out.append(s.encode())
    return out


def _parse(kernel, texts):
    data, spans = _spans(texts)
    out = np.full(len(texts), 12345.0)
    exact = np.zeros(len(texts), dtype=bool)
    kernel(_buf(data), spans, out, exact)
    return out, exact


def test_parse_floats_equals_reference_and_float():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1e4, 1e4, 600), 10.0 ** rng.uniform(-30, 30, 600)])
    texts = (EDGE_TEXTS + [repr(float(a)).encode() for a in x] + [b"%.15g" % a for a in x]
             + [b"%.17g" % a for a in x[:200]] + _random_decimals(rng, 1500))
    out1, exact1 = _parse(tk.parse_floats, texts)
    out2, exact2 = _parse(ref.parse_floats, texts)
    np.testing.assert_array_equal(exact1, exact2)
    np.testing.assert_array_equal(_bits(out1), _bits(out2))  # the untouched 12345.0 included
    assert exact1.mean() > 0.5
    for t, y, e in zip(texts, out1.tolist(), exact1.tolist()):
        if e:  # Clinger's fast path is correctly rounded: float() to the bit, sign of zero too
            assert np.float64(y).view(np.uint64) == np.float64(float(t)).view(np.uint64), t
        else:
            assert y == 12345.0
    bad = [b"nan", b"inf", b"1e", b"--1", b"1.2.3", b"", b"0x10", b"1e99999", b".", b"e5", b" 1", b"1234567890123456789"]
    assert not _parse(tk.parse_floats, bad)[1].any()


# ----------------------------------------------------------------------------- format_g15

def _fmt(kernel, x, nan=b"nan"):
    x = np.ascontiguousarray(x, dtype=float)
    out = np.zeros(x.size * (25 + len(nan)), dtype=np.uint8)
    offsets = np.full(x.size + 1, -7, dtype=np.int64)
    ok = kernel(x, _buf(nan), out, offsets)
    return bool(ok), out.tobytes(), offsets


def _g15_values(rng):
    mags = 10.0 ** rng.uniform(-8, 15, 4000) * rng.choice([-1, 1], 4000)
    bits = rng.integers(0, 2 ** 52, 3000, dtype=np.uint64) | (rng.integers(1023 - 26, 1023 + 49, 3000).astype(np.uint64) << 52)
    ties = [float(f"{d}.5") * 10.0 ** -k for k in range(0, 3) for d in rng.integers(10 ** 13, 10 ** 14, 30)]
    ties += [float(d) + 0.5 for d in rng.integers(10 ** 14, 10 ** 15 // 2, 50)]  # x.5 at the 16th digit
    ties += [(2 * float(d) + 1) * 2.0 ** -s for s in range(1, 12) for d in rng.integers(1, 2 ** 40, 20)]
    powers = [s * 10.0 ** k for k in range(-8, 15) for s in (1.0, np.nextafter(1.0, 0), np.nextafter(1.0, 2))]
    decimals = [float(t) for t in _random_decimals(rng, 3000)]
    decimals = [d for d in decimals if d == 0 or 1e-8 <= abs(d) < 1e15]
    edge = [0.0, -0.0, 1e-8, np.nextafter(1e-8, 1), 999999999999997.5, 99999999999999.95, 999999999999996.5,
            0.1 + 0.2, 1 + 2.0 ** -52, 0.5, 2.5, 1e14, 1e14 + 0.5, 123456789012345.5,
            123456789012344.5, 0.000123456789012345, 9.999999999999995e-5, 9.9999999999999995e-5, 1e-5, 1e-4]
    x = np.concatenate([mags, bits.view(np.float64) * rng.choice([-1, 1], 3000), ties, powers, decimals, edge])
    a = np.abs(x)
    return x[(a == 0) | ((a >= 1e-8) & (a < 1e15))]  # the range it promises (powers: 1e-8 × (1 − 2⁻⁵³) is not)


def test_format_g15_equals_reference_and_printf():
    rng = np.random.default_rng(11)
    x = _g15_values(rng)
    got, want = _fmt(tk.format_g15, x), _fmt(ref.format_g15, x)
    assert got[0] and want[0]
    assert got[1] == want[1]
    np.testing.assert_array_equal(got[2], want[2])
    texts = got[1][:got[2][-1]].decode().split("\n")[:-1]
    assert texts == ["%.15g" % (v + 0.0) for v in x.tolist()]  # C's printf, -0 as 0
    for t, v in zip(texts, x.tolist()):
        assert float(t) == float("%.15g" % v)  # the 15-digit decimal nearest to v reads back
        if len(repr(v).lstrip("-").replace(".", "").replace("e", "").lstrip("0")) <= 15 and "e" not in repr(v):
            assert float(t) == v  # a value with at most 15 significant digits round-trips


def test_format_g15_nonfinite_and_refusals_equal_reference():
    fin = np.array([1.5, -0.0, np.nan, -np.inf, np.inf, 2.0 ** -26, 1e-8])
    for nan in (b"nan", b"null", b""):
        got, want = _fmt(tk.format_g15, fin, nan), _fmt(ref.format_g15, fin, nan)
        assert got == want[:2] + (got[2],) and got[0]
        np.testing.assert_array_equal(got[2], want[2])
        assert got[1][:got[2][-1]].decode().split("\n")[:-1] == ["1.5", "0", nan.decode(), nan.decode(), nan.decode(),
                                                                 "%.15g" % 2.0 ** -26, "1e-08"]
    # outside [1e-8, 1e15), or within 2 below 1e15 (log10 rounds to 15, or 15 digits round up
    # to 1e15): False, stopping at that value (offsets written up to it)
    for bad in (999999999999998.0, 999999999999999.4, 999999999999999.5, np.nextafter(1e15, 0), -999999999999999.9, 1e15, -1e15, 1e300, np.nextafter(1e-8, 0), 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308):
        x = np.array([3.25, -7.0, bad, 1.0])
        got, want = _fmt(tk.format_g15, x), _fmt(ref.format_g15, x)
        assert got[0] is False and want[0] is False
        assert got[1] == want[1]
        np.testing.assert_array_equal(got[2], want[2])
        assert got[2].tolist()[3:] == [-7, -7]


def test_format_g15_random_bit_patterns_one_by_one_equal_reference():
    rng = np.random.default_rng(5)
    x = rng.integers(0, 2 ** 64, 3000, dtype=np.uint64).view(np.float64)
    for v in x[:3000]:
        one = np.array([v])
        got, want = _fmt(tk.format_g15, one), _fmt(ref.format_g15, one)
        assert got[0] == want[0] and got[1] == want[1], v
        np.testing.assert_array_equal(got[2], want[2])
        if got[0] and np.isfinite(v):
            assert got[1][:got[2][1] - 1].decode() == "%.15g" % (v + 0.0)


def test_two_product_is_exact():
    from fractions import Fraction

    rng = np.random.default_rng(2)
    for a, b in zip(10.0 ** rng.uniform(-8, 15, 300), 10.0 ** rng.integers(0, 23, 300).astype(float)):
        p, err = tk._two_product(float(a), float(b))
        assert (p, err) == tuple(map(float, ref._two_product(float(a), float(b))))
        assert Fraction(p) + Fraction(err) == Fraction(float(a)) * Fraction(float(b))


# ----------------------------------------------------------------------------- JSON arrays

JSONS = [
    b'{"a": [1, 2, 3, 4.5, -6e7, 0, -0.0, 1E+2], "s": "[1, 2, 3, 4, 5]", "b": [[1, 2], [3, 4], [5, 6]]}',
    b'{"esc": "\\"[1,2,3,4,5,6]", "x": [1,2,3,4,5,6,7], "bad": [[1,2],[3]], "y": [ [ 1 , 2 ] , [ 3 , 4 ] ]}',
    b'[01, 2, 3, 4, 5]  [1., 2, 3, 4] [-, 1] [1e, 2] [1, 2, 3, 4,] [[1,2],[3,4],] [[1,2],3] [] [[]] [1,[2]]',
    b'{"v": [\n  1.25,\r\n\t-3,\n  7e-3\n], "w": [[1,2,3],[4,5,6],[7,8,9],[10,11,12]], "z": [1,2,3,4,5,6,7,8,9]',
    b'[1, 2, 3',  # cut off
    b'',
]


@pytest.mark.parametrize("text", JSONS)
@pytest.mark.parametrize("min_tokens", [0, 3, 5])
@pytest.mark.parametrize("room", [(1, 100), (100, 100), (100, 4)])
def test_numeric_arrays_equal_reference(text, min_tokens, room):
    n_arr, n_tok = room
    got = [np.full((n_arr, 6), -9, np.int64), np.full((n_tok, 2), -9, np.int64), np.zeros(n_tok, bool)]
    want = [a.copy() for a in got]
    r1 = tk.numeric_arrays(_buf(text), min_tokens, *got)
    r2 = ref.numeric_arrays(_buf(text), min_tokens, *want)
    assert r1 == r2
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)  # the scratch beyond the arrays used too


def test_numeric_arrays_finds_the_columns():
    text = b'{"p": [[1.5, 2], [3, 4e1]], "q": [5, 6, 7], "r": "[8, 9, 10]"}'
    arrays, tokens, is_int = np.zeros((4, 6), np.int64), np.zeros((20, 2), np.int64), np.zeros(20, bool)
    assert tk.numeric_arrays(_buf(text), 3, arrays, tokens, is_int) == 2
    A = tk.ARRAY
    assert arrays[0, A["rows"]] == 2 and arrays[0, A["width"]] == 2 and arrays[1, A["rows"]] == 0
    assert text[arrays[1, A["start"]]:arrays[1, A["end"]]] == b"[5, 6, 7]"
    assert [text[s:e] for s, e in tokens[:7]] == [b"1.5", b"2", b"3", b"4e1", b"5", b"6", b"7"]
    assert is_int[:7].tolist() == [False, True, True, False, True, True, True]
    assert tk.numeric_arrays(_buf(text), 3, arrays[:1], tokens, is_int) == tk.Arrays.TABLES_FULL


def test_json_lists_equal_reference():
    rng = np.random.default_rng(8)
    x = np.concatenate([rng.normal(size=50) * 10.0 ** rng.integers(-5, 10, 50), [0.0, np.nan, -1.0]])
    ok, text, offsets = _fmt(tk.format_g15, x, b"null")
    assert ok
    text = _buf(text[:offsets[-1]])
    count = np.array([10, 0, 12, 31, 0], np.int64)
    first = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    width = np.array([0, 3, 3, 1, 0], np.int64)
    outs = []
    for kernel in (tk.json_lists, ref.json_lists):
        out, bounds = np.zeros(offsets[-1] + 2 * x.size + 30, np.uint8), np.zeros(count.size + 1, np.int64)
        kernel(text, offsets, first, count, width, out, bounds)
        outs.append((out.tobytes(), bounds.tolist()))
    assert outs[0] == outs[1]
    import json
    joined, b = outs[0][0].decode(), outs[0][1]
    lists = [json.loads(joined[b[k]:b[k + 1]].replace("null", "NaN")) for k in range(count.size)]
    assert lists[1] == [] and len(lists[2]) == 4 and lists[3][0] == [float("%.15g" % x[22])]


@pytest.mark.parametrize("text", JSONS)
@pytest.mark.parametrize("room", [3, 4, 7, 100])
def test_numeric_arrays_from_in_pieces_equal_the_reference_whole(text, room):
    """numeric_arrays_from, resumed with a token table of ``room`` rows (doubled when an array
    does not fit an empty one), finds the arrays and tokens the reference's numeric_arrays
    finds in one call over the whole text."""
    A = tk.ARRAY
    want = [np.zeros((100, 6), np.int64), np.zeros((200, 2), np.int64), np.zeros(200, bool)]
    n_want = ref.numeric_arrays(_buf(text), 3, *want)
    got_arrays, got_tokens, got_int = [], [], []
    start, resume = 0, np.zeros(1, np.int64)
    while True:
        arrays, tokens, is_int = np.zeros((100, 6), np.int64), np.zeros((room, 2), np.int64), np.zeros(room, np.uint8)
        r = tk.numeric_arrays_from(_buf(text), 3, arrays, tokens, is_int, start, resume)
        found = r if r >= 0 else -2 - r
        for a in arrays[:found]:
            got_arrays.append([a[A["start"]], a[A["end"]], a[A["rows"]], a[A["width"]], a[A["used"]]])
            first = a[A["first"]]
            got_tokens += tokens[first:first + a[A["used"]]].tolist()
            got_int += is_int[first:first + a[A["used"]]].astype(bool).tolist()
        if r >= 0:
            break
        if found == 0:
            room *= 2
        start = int(resume[0])
    exp = want[0][:n_want]
    assert got_arrays == [[a[A["start"]], a[A["end"]], a[A["rows"]], a[A["width"]], a[A["used"]]] for a in exp]
    n_tok = int(sum(a[A["used"]] for a in exp))
    assert got_tokens == want[1][:n_tok].tolist() and got_int == want[2][:n_tok].tolist()

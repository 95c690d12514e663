"""Build of the compiled kernels: every ``heikkila_cli/**/*.pyx`` becomes an extension module
of the same dotted name, compiled ahead of time by ``pip install .`` / ``pip wheel .`` (no JIT
at run time).

Compiler directives are the same for every module (bounds and wrap-around checks off, C
division, no fast-math): IEEE arithmetic in source order, so results do not depend on the
compiler's choices. ``-ffp-contract=off`` keeps GCC and Clang from fusing a·b + c into one
rounding where the target has FMA instructions.  ``-fno-math-errno`` (sqrt need not set errno:
GCC then inlines it as one instruction, vectorizable; the kernels never read errno) and
``-fno-trapping-math`` (code may assume FP operations do not trap, so GCC if-converts and
vectorizes branch-free selects; only FP exception flags, never a value, depend on it) change
no result.  Nothing assumes a CPU beyond the x86-64 baseline: the AVX2 loops of
``heikkila_cli/model/_undistort_simd.h`` are chosen at run time (its ``depends`` entry makes
it part of the sdist and rebuilds the module when it changes).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from Cython.Build import cythonize
from setuptools import Extension, setup

HERE = Path(__file__).resolve().parent
DIRECTIVES = {
    "language_level": 3,
    "boundscheck": False,
    "wraparound": False,
    "initializedcheck": False,
    "cdivision": True,
    "nonecheck": False,
    "embedsignature": True,
}


def _extensions() -> list[Extension]:
    if sys.platform == "win32":
        args = ["/O2", "/fp:precise"]
    else:
        args = ["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno", "-fno-trapping-math"]
    found = []
    for pyx in sorted(HERE.glob("heikkila_cli/**/*.pyx")):
        rel = pyx.relative_to(HERE)
        name = ".".join(rel.with_suffix("").parts)
        headers = sorted(str(h.relative_to(HERE)).replace(os.sep, "/") for h in pyx.parent.glob("*.h"))
        found.append(Extension(name, [str(rel).replace(os.sep, "/")], extra_compile_args=args, depends=headers))
    return found


setup(ext_modules=cythonize(_extensions(), compiler_directives=DIRECTIVES, quiet=True))

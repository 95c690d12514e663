"""The numerical core: pure numpy/scipy, no file I/O, no printing.

Modules: ``camera`` (eqs 1–6 and Jacobians), ``rotation`` (eq 1), ``dlt`` (step 1),
``estimate`` (step 2), ``circles`` (step 3), ``inverse`` (step 4).
"""

from heikkila_cli.model.camera import (  # noqa: F401
    PARAM_NAMES,
    Intrinsics,
    Sensor,
    distort,
    pixels_to_metric,
    project,
    projection_jacobian,
)

"""heikkila: camera calibration with circular-dot targets.

The numerical core lives in :mod:`heikkila_cli.model` (pure numpy/scipy, no I/O);
the command line in :mod:`heikkila_cli.cli`.
"""

__version__ = "0.1.0"

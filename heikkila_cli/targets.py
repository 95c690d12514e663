"""Target definitions: circle grids with OpenCV's point ordering and object coordinates.

A target config (``configs/targets/*.yaml``)::

    type: asymmetric-circle-grid   # or symmetric-circle-grid
    rows: 11                       # OpenCV's patternSize is (cols, rows)
    cols: 4
    spacing_mm: 20.0               # OpenCV's "square size" for that grid type
    dot_radius_mm: 5.0
    polarity: dark-on-light        # or light-on-dark

Object points follow OpenCV's calibration sample: point ``id = i·cols + j`` (row i, column j)
lies at (j·s, i·s, 0) on a symmetric grid and at ((2j + i mod 2)·s, i·s, 0) on an asymmetric
one; Z = 0 and the surface normal is (0, 0, 1) for every point. With these, ``id`` is the
index of the point in the list ``cv2.findCirclesGrid`` returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heikkila_cli.errors import InputError

GRID_TYPES = ("symmetric-circle-grid", "asymmetric-circle-grid")
POLARITIES = ("dark-on-light", "light-on-dark")
_KEYS = {"name", "type", "rows", "cols", "spacing_mm", "dot_radius_mm", "polarity", "description"}


@dataclass(frozen=True)
class CircleGrid:
    type: str
    rows: int
    cols: int
    spacing_mm: float
    dot_radius_mm: float
    polarity: str = "dark-on-light"
    name: str = ""

    @property
    def n_points(self) -> int:
        return self.rows * self.cols

    @property
    def asymmetric(self) -> bool:
        return self.type == "asymmetric-circle-grid"

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV's patternSize: (points per row, rows)."""
        return (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """(N, 3) object coordinates in mm, in OpenCV's order (id = row·cols + col)."""
        i, j = np.divmod(np.arange(self.n_points), self.cols)
        x = (2 * j + (i % 2)) * self.spacing_mm if self.asymmetric else j * self.spacing_mm
        return np.stack([x.astype(float), i.astype(float) * self.spacing_mm, np.zeros(self.n_points)], axis=1)

    def normals(self) -> np.ndarray:
        """(N, 3) unit surface normals: (0, 0, 1) for a planar grid."""
        out = np.zeros((self.n_points, 3))
        out[:, 2] = 1.0
        return out

    def ids(self) -> np.ndarray:
        return np.arange(self.n_points)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "type": self.type,
            "rows": self.rows,
            "cols": self.cols,
            "spacing_mm": self.spacing_mm,
            "dot_radius_mm": self.dot_radius_mm,
            "polarity": self.polarity,
        }


def target_from_dict(d: dict, path: str) -> CircleGrid:
    if not isinstance(d, dict):
        raise InputError("a target definition must be a mapping", path)
    unknown = sorted(set(d) - _KEYS)
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in target definition", path)
    ttype = d.get("type")
    if ttype not in GRID_TYPES:
        raise InputError(f"type: expected one of {', '.join(GRID_TYPES)}, got {ttype!r}", path)
    vals = {}
    for key in ("rows", "cols"):
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 2 or v > 1000:
            raise InputError(f"{key}: expected a whole number from 2 to 1000, got {v!r}", path)
        vals[key] = v
    for key in ("spacing_mm", "dot_radius_mm"):
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0 or v > 1e6:
            raise InputError(f"{key}: expected a positive number, got {v!r}", path)
        vals[key] = float(v)
    pitch = vals["spacing_mm"] if ttype == "symmetric-circle-grid" else vals["spacing_mm"] * np.sqrt(2.0)
    if 2 * vals["dot_radius_mm"] >= pitch:
        raise InputError(
            f"dot_radius_mm: dots of radius {vals['dot_radius_mm']} mm overlap at this spacing", path
        )
    polarity = d.get("polarity", "dark-on-light")
    if polarity not in POLARITIES:
        raise InputError(f"polarity: expected one of {', '.join(POLARITIES)}, got {polarity!r}", path)
    name = d.get("name", "")
    return CircleGrid(ttype, vals["rows"], vals["cols"], vals["spacing_mm"], vals["dot_radius_mm"], polarity, str(name))

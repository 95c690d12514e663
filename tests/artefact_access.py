"""Reading artefact sections in tests whatever their layout: a list of per-item mappings or a
mapping of columns (one array per field), so that the tests survive a change of layout."""

from __future__ import annotations

import numpy as np


def records(section, keys):
    """Rows of a section written either as a list of mappings or as a mapping of columns
    (a column may itself be a mapping of columns, e.g. ``std: {rvec: [...], position: [...]}``)."""
    if isinstance(section, dict):
        n = len(section[keys[0]])

        def cell(col, i):
            return {k: v[i] for k, v in col.items()} if isinstance(col, dict) else col[i]

        return [{k: cell(section[k], i) for k in keys if k in section} for i in range(n)]
    return [{k: row[k] for k in keys if k in row} for row in section]


def extrinsics(raw):
    """{view: {position, angles_deg, rvec, camera_centre_mm, std_rvec, std_position}}."""
    out = {}
    ext = raw["extrinsics"]
    rows = records(ext, ["view", "position", "angles_deg", "rvec", "camera_centre_mm", "std"])
    for r in rows:
        d = {k: np.asarray(r[k], float) for k in ("position", "angles_deg", "rvec", "camera_centre_mm")}
        std = r.get("std")
        if std is not None:
            d["std_rvec"], d["std_position"] = np.asarray(std["rvec"], float), np.asarray(std["position"], float)
        out[r["view"]] = d
    return out


def residual_points(raw):
    """{(view, id): residual (2,)} from the residuals section: one mapping per point, one
    mapping of columns, per-view columns keyed by view name, or a list of per-view columns."""
    pts = raw["residuals"]["points"]
    if isinstance(pts, dict) and "view" not in pts:  # {view: {id: [...], residual: [...]}}
        return {(v, int(i)): np.asarray(r, float) for v, col in pts.items() for i, r in zip(col["id"], col["residual"])}
    out = {}
    for p in records(pts, ["view", "id", "residual"]):
        if isinstance(p["id"], list):  # one row per view, with columns
            out.update({(p["view"], int(i)): np.asarray(r, float) for i, r in zip(p["id"], p["residual"])})
        else:
            out[(p["view"], int(p["id"]))] = np.asarray(p["residual"], float)
    return out


def point_rows(points):
    """An observations view's points as one mapping per point, whether written as a list of
    mappings or as columns (one array per field)."""
    if isinstance(points, dict):
        return records(points, ["id"] + [k for k in points if k != "id"])
    return list(points)

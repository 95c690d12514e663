"""Point tables (one per view) → an observations artefact, as a function."""

from __future__ import annotations

import os

from heikkila_cli.steps import Source
from heikkila_cli.steps.options import ImportPointsOptions


def import_points(camera: Source, tables: list[Source], opts: ImportPointsOptions = ImportPointsOptions(),
                  names: tuple[str, ...] = ()) -> dict:
    """The ``heikkila/observations`` artefact of point tables X Y Z u v [nx ny nz]."""
    import numpy as np

    from heikkila_cli.artefacts import Observations, View, observations_to_dict
    from heikkila_cli.errors import InputError
    from heikkila_cli.pointtables import parse_point_table

    sensor = camera.sensor()
    if names and len(names) != len(tables):
        raise InputError(f"{len(names)} --name options for {len(tables)} tables")
    views = []
    inputs = [camera.record()]
    seen = set()
    for i, table in enumerate(tables):
        obj, img, normals = parse_point_table(table.text(), table.path)
        if opts.origin == 1:
            img = img - 1.0
        name = names[i] if names else os.path.splitext(os.path.basename(table.path))[0]
        if name in seen:
            raise InputError(f"two views named {name!r} (use --name)", table.path)
        seen.add(name)
        info = {}
        if normals is None and np.all(obj[:, 2] == 0.0):
            normals = np.tile([0.0, 0.0, 1.0], (len(obj), 1))
            info["normals"] = "assumed (0, 0, 1): planar table without normal columns"
        rec = table.record()
        inputs.append(rec)
        views.append(View(name=name, ids=np.arange(len(obj)), object=obj, image=img, normal=normals, source=rec,
                          info=info))
    target = {"type": "point-table"}
    if opts.dot_radius_mm is not None:
        target["dot_radius_mm"] = float(opts.dot_radius_mm)
    obs = Observations(sensor=sensor, target=target, views=views, inputs=inputs,
                       info={"pixel_origin_of_source": int(opts.origin)})
    return observations_to_dict(obs)

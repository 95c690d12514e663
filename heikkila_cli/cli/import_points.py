"""``heikkila import-points``: point tables → an observations artefact."""

from __future__ import annotations

import os

import click

from heikkila_cli.cli.options import FiniteFloat, check_files, output_option, quiet_option


@click.command(
    "import-points",
    epilog="""\b
Examples:
  heikkila import-points --camera configs/cameras/sony.yaml \\
      --dot-radius 5 sample_data/cube/view.txt -o obs.json
  heikkila import-points --camera cam.yaml --origin 1 data/*.csv -o obs.yaml
""",
)
@click.option("--camera", "camera_path", required=True, metavar="CAMERA.yaml", help="Camera config (image and chip size).")
@click.argument("tables", nargs=-1, required=True, metavar="TABLE...")
@output_option
@click.option(
    "--origin",
    type=click.Choice(["0", "1"]),
    default="0",
    show_default=True,
    help="Pixel origin of the tables: 0 = centre of the top-left pixel is (0, 0) (OpenCV, ours); "
    "1 = it is (1, 1) (Matlab). 1 subtracts one from u and v.",
)
@click.option("--dot-radius", type=FiniteFloat(min=0, max=1e4, min_open=True), default=None, metavar="MM", help="Radius of the circular control points (for step 3).")
@click.option("--name", "names", multiple=True, metavar="NAME", help="View name per table (default: the file name without extension).")
@quiet_option
def command(camera_path, tables, output, origin, dot_radius, names, quiet):
    """Read point tables (one file per view) into an observations artefact.

    Each row is X Y Z u v, or X Y Z u v nx ny nz with the surface normal at the point
    (needed by step 3); white space or commas separate the columns, '#' starts a comment,
    and one header line is allowed. Point ids are the row numbers (0-based). A table whose
    points all have Z = 0 and no normal columns gets the normal (0, 0, 1).
    """
    import numpy as np

    from heikkila_cli.artefacts import Observations, View, input_record, load_camera_config, observations_to_dict, read_text, write_artefact
    from heikkila_cli.errors import InputError
    from heikkila_cli.pointtables import parse_point_table

    check_files([camera_path, *tables], [(output, "-o")])
    sensor = load_camera_config(camera_path)
    if names and len(names) != len(tables):
        raise InputError(f"{len(names)} --name options for {len(tables)} tables")
    views = []
    inputs = [input_record(camera_path)]
    seen = set()
    for i, path in enumerate(tables):
        text = read_text(path)
        obj, img, normals = parse_point_table(text, path)
        if origin == "1":
            img = img - 1.0
        name = names[i] if names else os.path.splitext(os.path.basename(path))[0]
        if name in seen:
            raise InputError(f"two views named {name!r} (use --name)", path)
        seen.add(name)
        info = {}
        if normals is None and np.all(obj[:, 2] == 0.0):
            normals = np.tile([0.0, 0.0, 1.0], (len(obj), 1))
            info["normals"] = "assumed (0, 0, 1): planar table without normal columns"
        rec = input_record(path)
        inputs.append(rec)
        views.append(View(name=name, ids=np.arange(len(obj)), object=obj, image=img, normal=normals, source=rec, info=info))
    target = {"type": "point-table"}
    if dot_radius is not None:
        target["dot_radius_mm"] = float(dot_radius)
    obs = Observations(sensor=sensor, target=target, views=views, inputs=inputs, info={"pixel_origin_of_source": int(origin)})
    write_artefact(output, observations_to_dict(obs))
    if not quiet:
        click.echo(f"{len(views)} views, {sum(v.n for v in views)} points → {output}", err=True)

"""``heikkila export``: camera artefact → OpenCV FileStorage YAML or ROS camera_info YAML.

The conversion is exact, for any D_u ≠ D_v and s_u: our model distorts the metric image
point ũ = f·x/z, OpenCV's the normalised point x' = x/z = ũ/f, both isotropically before
the (anisotropic) scaling to pixels.  Substituting ũ = f·x', r² = f²·r'² into eqs 4–6:

    u = D_u·s_u·f·[x'(1 + k1 f² r'² + k2 f⁴ r'⁴ + k3 f⁶ r'⁶) + 2 (p1 f) x'y' + (p2 f)(r'² + 2x'²)] + u0

which is OpenCV's model with fx = f·D_u·s_u, fy = f·D_v, cx = u0, cy = v0 and
distortion (k1·f², k2·f⁴, p1·f, p2·f, k3·f⁶).  Both use pixel centres at integer
coordinates with (0, 0) at the top-left pixel.
"""

from __future__ import annotations

import click

from heikkila_cli.cli.options import output_option, quiet_option


def opencv_parameters(params, sensor):
    """(camera_matrix (3, 3), distortion (5,) in OpenCV's order k1, k2, p1, p2, k3)."""
    import numpy as np

    from heikkila_cli.model.camera import IDX

    p = np.asarray(params, float)
    f = p[IDX["f"]]
    K = np.array([[f * sensor.Du * p[IDX["s_u"]], 0.0, p[IDX["u0"]]],
                  [0.0, f * sensor.Dv, p[IDX["v0"]]],
                  [0.0, 0.0, 1.0]])
    d = np.array([p[IDX["k1"]] * f**2, p[IDX["k2"]] * f**4, p[IDX["p1"]] * f, p[IDX["p2"]] * f,
                  p[IDX["k3"]] * f**6])
    return K, d


def opencv_yaml(K, d, sensor, note: str, fmt: str = ".yaml") -> str:
    """cv2.FileStorage text; ``fmt`` ``.yaml``, ``.json`` or ``.xml`` chooses its syntax."""
    import cv2

    fs = cv2.FileStorage(fmt, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", int(sensor.width))
    fs.write("image_height", int(sensor.height))
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", d.reshape(1, 5))
    if fmt != ".json":  # FileStorage JSON has no comments
        fs.writeComment(note)
    return fs.releaseAndGetString()


def ros_yaml(K, d, sensor, name: str, note: str, as_json: bool = False) -> str:
    import yaml

    from heikkila_cli.artefacts import canonical

    P = [K[0, 0], 0.0, K[0, 2], 0.0, 0.0, K[1, 1], K[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
    data = {
        "image_width": int(sensor.width),
        "image_height": int(sensor.height),
        "camera_name": name or "camera",
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.ravel()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": d},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P},
    }
    if as_json:  # JSON is YAML too: ROS reads it
        import json

        return json.dumps(canonical(data), indent=1) + "\n"
    text = yaml.safe_dump(canonical(data), sort_keys=False, default_flow_style=None, width=100)
    return f"# {note}\n" + text


@click.command("export")
@click.argument("camera", metavar="CAMERA")
@click.option("--format", "fmt", type=click.Choice(["opencv", "ros"]), required=True,
              help="opencv: cv2.FileStorage (YAML; JSON for -o *.json, XML for *.xml); ros: camera_info YAML (JSON for *.json), plumb_bob.")
@output_option
@quiet_option
def command(camera, fmt, output, quiet):
    """Export a camera artefact for OpenCV or ROS.

    The conversion is exact (see the module notes): fx = f·D_u·s_u, fy = f·D_v,
    cx = u0, cy = v0, distortion [k1·f², k2·f⁴, p1·f, p2·f, k3·f⁶].

    \b
    Examples:
      heikkila export camera.json --format opencv -o camera_opencv.yaml
      heikkila export camera.json --format ros -o camera_info.yaml
      python -c "import cv2; fs = cv2.FileStorage('camera_opencv.yaml', 0); print(fs.getNode('camera_matrix').mat())"
    """
    from heikkila_cli.artefacts import atomic_write_text, load_camera
    import os

    from heikkila_cli.cli.options import check_files
    from heikkila_cli.errors import InputError

    check_files([camera], [(output, "-o")])
    cam = load_camera(camera)
    K, d = opencv_parameters(cam.params, cam.sensor)
    note = f"exported by heikkila from {camera}"
    ext = os.path.splitext(output)[1].lower() if output != "-" else ".yaml"
    syntax = {".json": ".json", ".xml": ".xml"}.get(ext, ".yaml")
    if fmt == "ros" and syntax == ".xml":
        raise InputError("a ROS camera_info file is YAML (or JSON); use .yaml or .json", output)
    if fmt == "opencv":
        text = opencv_yaml(K, d, cam.sensor, note, syntax)
    else:
        text = ros_yaml(K, d, cam.sensor, cam.sensor.name, note, as_json=syntax == ".json")
    atomic_write_text(output, text)

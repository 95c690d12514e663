"""``heikkila import``: an OpenCV calibration file → camera artefact (the inverse of export).

With a camera config (sensor size known): f = fy/D_v, s_u = fx/(f·D_u), k1 = K1/f²,
k2 = K2/f⁴, k3 = K3/f⁶, p1 = P1/f, p2 = P2/f.  Without one the sensor size is taken as
the image size in "mm", so D_u = D_v = 1, f is in pixels (f = fy, s_u = fx/fy) and the
distortion coefficients are per pixel; the artefact says so under ``units``.
"""

from __future__ import annotations

import click

from heikkila_cli.cli.options import output_option, quiet_option

_K_KEYS = ("camera_matrix", "cameraMatrix", "K")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")


def read_opencv_file(path: str):
    """(K (3, 3), dist (n,), image size (w, h) or None) from an OpenCV FileStorage YAML/XML/JSON
    file or a ROS camera_info YAML."""
    import cv2
    import numpy as np

    from heikkila_cli.artefacts import read_text
    from heikkila_cli.errors import InputError

    text = read_text(path)
    if not text.strip():
        raise InputError("file is empty", path)
    ext = ".xml" if text.lstrip().startswith("<") else (".json" if text.lstrip().startswith("{") else ".yaml")
    try:
        fs = cv2.FileStorage(text if ext != ".yaml" or text.startswith("%YAML") else "%YAML:1.0\n" + text,
                             cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError):  # a parse error surfaces as either
        fs = None
    if fs is None or not fs.isOpened():
        raise InputError("not an OpenCV calibration file (cv2.FileStorage cannot parse it)", path)

    def matrix(keys, what):
        for k in keys:
            node = fs.getNode(k)
            if node.empty() or node.isNone():
                continue
            if node.isMap():  # ROS: {rows, cols, data}
                data = node.getNode("data")
                vals = [data.at(i).real() for i in range(data.size())] if data.isSeq() else []
                rows = int(node.getNode("rows").real()) if not node.getNode("rows").empty() else 1
                arr = np.array(vals, float)
                return arr.reshape(rows, -1) if arr.size and arr.size % max(rows, 1) == 0 else arr
            if node.isSeq():
                return np.array([node.at(i).real() for i in range(node.size())], float)
            m = node.mat()
            if m is not None:
                return np.asarray(m, float)
        raise InputError(f"missing {what} (one of: {', '.join(keys)})", path)

    model = fs.getNode("distortion_model")
    if not model.empty() and not model.isNone():
        name = model.string() if model.isString() else str(model.real())
        if name.strip() not in ("plumb_bob", ""):
            raise InputError(f"distortion_model {name!r} is not supported: only plumb_bob (k1, k2, p1, p2, k3), "
                             "the model heikkila calibrates, can be imported exactly", path)
    K = matrix(_K_KEYS, "camera matrix")
    d = matrix(_D_KEYS, "distortion coefficients").ravel()
    size = None
    wn, hn = fs.getNode("image_width"), fs.getNode("image_height")
    if not wn.empty() and not hn.empty():
        size = (wn.real(), hn.real())
    else:
        for k in ("image_size", "imageSize"):
            n = fs.getNode(k)
            if not n.empty() and n.isSeq() and n.size() == 2:
                size = (n.at(0).real(), n.at(1).real())
                break
    fs.release()
    if K.shape != (3, 3) and K.size == 9:
        K = K.reshape(3, 3)
    if K.shape != (3, 3):
        raise InputError(f"camera matrix must be 3×3 (got {K.size} numbers)", path)
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(d)):
        raise InputError("camera matrix or distortion contains non-finite numbers", path)
    if size is not None:
        if any(x != round(x) or x <= 0 for x in size):
            raise InputError("image size must be two positive whole numbers", path)
        size = (int(size[0]), int(size[1]))
    return K, d, size


def camera_from_opencv(K, d, sensor):
    """Intrinsic vector (PARAM_NAMES order) for an OpenCV K and distortion on ``sensor``.

    Raises ValueError naming what cannot be represented exactly."""
    import numpy as np

    from heikkila_cli.model.camera import N_INTRINSICS, IDX

    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    if not (fx > 0 and fy > 0):
        raise ValueError("fx and fy must be positive")
    if abs(skew) > 1e-12 * fx or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError("camera matrix has skew or is not [[fx,0,cx],[0,fy,cy],[0,0,1]]: not representable")
    if d.size not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"distortion must have 4, 5, 8, 12 or 14 coefficients (got {d.size})")
    dd = np.zeros(5)
    dd[: min(5, d.size)] = d[:5]
    if d.size > 5 and np.any(d[5:] != 0):
        raise ValueError("rational (k4–k6), thin-prism or tilt coefficients are not zero: not representable")
    f = fy / sensor.Dv
    p = np.zeros(N_INTRINSICS)
    p[IDX["f"]] = f
    p[IDX["s_u"]] = fx / (f * sensor.Du)
    p[IDX["u0"]], p[IDX["v0"]] = cx, cy
    p[IDX["k1"]] = dd[0] / f**2
    p[IDX["k2"]] = dd[1] / f**4
    p[IDX["p1"]] = dd[2] / f
    p[IDX["p2"]] = dd[3] / f
    p[IDX["k3"]] = dd[4] / f**6
    return p


@click.command("import")
@click.argument("opencv_file", metavar="OPENCV_FILE")
@click.option("--camera", "camera_config", metavar="CONFIG",
              help="Camera config (image_size, sensor_size_mm): gives D_u, D_v and f in mm.")
@output_option
@quiet_option
def command(opencv_file, camera_config, output, quiet):
    """Import an OpenCV (or ROS camera_info) calibration as a camera artefact.

    Reads camera_matrix, distortion_coefficients (k1, k2, p1, p2[, k3]) and the image
    size (image_width/image_height, or from --camera).  Without --camera the sensor size
    is unknown: D_u = D_v = 1, f is in pixels, and the artefact says so.

    \b
    Examples:
      heikkila import calib.yaml -o camera.json
      heikkila import calib.yaml --camera configs/cameras/sony.yaml -o camera.json
      heikkila fit-inverse camera.json -o inverse.json
    """
    from heikkila_cli.artefacts import camera_to_dict, input_record, load_camera_config, write_artefact
    from heikkila_cli.cli.options import check_files
    from heikkila_cli.errors import InputError
    from heikkila_cli.model.camera import Sensor

    check_files([opencv_file, camera_config], [(output, "-o")])
    K, d, size = read_opencv_file(opencv_file)
    inputs = [input_record(opencv_file)]
    units = None
    if camera_config:
        sensor = load_camera_config(camera_config)
        inputs.append(input_record(camera_config))
        if size is not None and tuple(size) != tuple(sensor.image_size):
            raise InputError(f"image size {size[0]}×{size[1]} differs from the camera config's "
                             f"{sensor.image_size[0]}×{sensor.image_size[1]}", opencv_file)
    else:
        if size is None:
            raise InputError("no image size (image_width/image_height); give --camera CONFIG", opencv_file)
        sensor = Sensor(size, (float(size[0]), float(size[1])), None, "opencv")
        units = {
            "sensor_size_known": False,
            "note": "sensor size unknown: D_u = D_v = 1 px/mm, so f_mm is in pixels, k1 in px^-2, "
                    "k2 in px^-4, k3 in px^-6, p1 and p2 in px^-1",
        }
    try:
        params = camera_from_opencv(K, d, sensor)
    except ValueError as exc:
        raise InputError(str(exc), opencv_file) from None
    sections = {"imported": {"from": "opencv", "camera_matrix": K, "distortion_coefficients": d}}
    if units:
        sections["units"] = units
    write_artefact(output, camera_to_dict(sensor, params, steps=["import-opencv"], inputs=inputs, **sections))

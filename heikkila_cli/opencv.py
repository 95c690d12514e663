"""The one mapping between our camera model and OpenCV's (and ROS camera_info's plumb_bob).

The conversion is exact, for any D_u ≠ D_v and s_u: our model distorts the metric image
point ũ = f·x/z, OpenCV's the normalised point x' = x/z = ũ/f, both isotropically before
the (anisotropic) scaling to pixels.  Substituting ũ = f·x', r² = f²·r'² into eqs 4–6:

    u = D_u·s_u·f·[x'(1 + k1 f² r'² + k2 f⁴ r'⁴ + k3 f⁶ r'⁶) + 2 (p1 f) x'y' + (p2 f)(r'² + 2x'²)] + u0

which is OpenCV's model with fx = f·D_u·s_u, fy = f·D_v, cx = u0, cy = v0 and
distortion (k1·f², k2·f⁴, p1·f, p2·f, k3·f⁶).  Both use pixel centres at integer
coordinates with (0, 0) at the top-left pixel.

The way back (:func:`camera_from_opencv`): with the sensor size known, f = fy/D_v,
s_u = fx/(f·D_u), k1 = K1/f², k2 = K2/f⁴, k3 = K3/f⁶, p1 = P1/f, p2 = P2/f; without it the
sensor size is taken as the image size in "mm", so D_u = D_v = 1 and f is in pixels.
"""

from __future__ import annotations

_K_KEYS = ("camera_matrix", "cameraMatrix", "K")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")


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


def comment_text(note: str) -> str:
    """A note made one printable line (a path may hold a newline or other control
    characters: they are written escaped, as Python writes them)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in note)


def opencv_yaml(K, d, sensor, note: str, fmt: str = ".yaml") -> str:
    """cv2.FileStorage text; ``fmt`` ``.yaml``, ``.json`` or ``.xml`` chooses its syntax."""
    import cv2

    note = comment_text(note)
    if fmt == ".xml":  # an XML comment may not hold "--"
        note = note.replace("--", "-\\x2d")

    fs = cv2.FileStorage(fmt, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", int(sensor.width))
    fs.write("image_height", int(sensor.height))
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", d.reshape(1, 5))
    if fmt != ".json":  # FileStorage JSON has no comments
        fs.writeComment(note)
    return fs.releaseAndGetString()


def ros_yaml(K, d, sensor, name: str, note: str, as_json: bool = False) -> str:
    from heikkila_cli.artefacts import canonical, yaml_text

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
    text = yaml_text(canonical(data), allow_unicode=False)
    return f"# {comment_text(note)}\n" + text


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

"""Image normalisation: any grey or colour, 8- or 16-bit (or float) array → float32 grey.

Grey levels are expressed on the 8-bit scale (0…255) whatever the input depth, so that
contrast and noise figures are comparable between 8- and 16-bit images.
"""

from __future__ import annotations

import cv2
import numpy as np


def decode(data: bytes) -> tuple[np.ndarray | None, str | None]:
    """(image, None) of an encoded image file's bytes (PNG, JPEG, TIFF, BMP; 8/16-bit, grey or
    colour, as stored), or (None, the reason): too many pixels by its header
    (:func:`heikkila_cli.imageheader.too_large`, checked before anything is allocated), empty,
    or not decodable. OpenCV's decoders stay silent: the reason is the caller's to report."""
    from heikkila_cli.imageheader import too_large

    if not data:
        return None, "empty file"
    large = too_large(data)
    if large is not None:
        return None, large
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:  # a decoder's own limit (OpenCV refuses some sizes by raising)
        img = None
    if img is None or img.size == 0:
        return None, "not a readable image (PNG, JPEG, TIFF or BMP), or truncated"
    return img, None


def to_grey(image: np.ndarray, keep_uint8: bool = False) -> np.ndarray:
    """(H, W) float32 grey image on the 0…255 scale.

    With ``keep_uint8`` an 8-bit single-channel image is returned as it is (uint8; the same
    grey levels, without the cost of a conversion).

    ``image``: (H, W), (H, W, 1), (H, W, 3) BGR or (H, W, 4) BGRA array of uint8, uint16,
    integer or float type (floats are taken as 0…1 when their maximum is ≤ 1, else as 0…255).
    Colour is converted with the Rec. 601 luma weights (as cv2.cvtColor); alpha is ignored.
    """
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if keep_uint8 and a.ndim == 2 and a.dtype == np.uint8 and a.size:
        return np.ascontiguousarray(a)
    if a.ndim == 3:
        if a.shape[2] not in (3, 4):
            raise ValueError(f"unsupported number of channels: {a.shape[2]}")
        grey = cv2.cvtColor(a[:, :, :3].astype(np.float32), cv2.COLOR_BGR2GRAY)  # float32 0.114·B + 0.587·G + 0.299·R
    elif a.ndim == 2:
        grey = a.astype(np.float32)
    else:
        raise ValueError(f"not an image: array of shape {a.shape}")
    if grey.size == 0:
        raise ValueError("empty image")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(grey)
    if a.dtype == np.uint16:
        return np.ascontiguousarray(grey * np.float32(255.0 / 65535.0))
    if np.issubdtype(a.dtype, np.integer):
        info = np.iinfo(a.dtype)
        lo, hi = float(info.min), float(info.max)
        return np.ascontiguousarray((grey - np.float32(lo)) * np.float32(255.0 / (hi - lo)))
    grey = np.nan_to_num(grey, nan=0.0, posinf=0.0, neginf=0.0)
    if float(grey.max(initial=0.0)) <= 1.0:
        grey = grey * np.float32(255.0)
    return np.ascontiguousarray(grey.astype(np.float32))


def noise_sigma(grey: np.ndarray) -> float:
    """Robust estimate of the pixel noise σ (grey levels) from horizontal neighbour differences."""
    step = max(1, grey.shape[0] // 64)
    sub = grey[::step].astype(np.float32)
    d = np.abs(sub[:, 1::2] - sub[:, 0:-1:2]).ravel()
    if d.size == 0:
        return 0.0
    return float(1.4826 * np.median(d) / np.sqrt(2.0))

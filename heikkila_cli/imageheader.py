"""An image file's pixel dimensions read from its header, before any decoding: so that an
image too large to decode (or of another size than the camera's) is refused without
allocating it. PNG, JPEG, TIFF and BMP; None for anything else (the decoder decides)."""

from __future__ import annotations

import struct

# an image with more pixels than this is refused before decoding (a 60000 × 60000 PNG would
# need 3.6 GB as 8-bit grey, more in colour); the largest camera sensors have ~0.2 Gpx
MAX_IMAGE_PIXELS = 1 << 28


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) in pixels from the header of PNG, JPEG, TIFF or BMP data, or None."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
            return struct.unpack(">II", data[16:24])
        if data[:2] == b"BM" and len(data) >= 26:
            w, h = struct.unpack("<ii", data[18:26])
            return abs(w), abs(h)
        if data[:2] == b"\xff\xd8":
            return _jpeg(data)
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff(data)
    except struct.error:
        return None
    return None


def _jpeg(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + length
    return None


def _tiff(data: bytes) -> tuple[int, int] | None:
    end = "<" if data[:2] == b"II" else ">"
    (ifd,) = struct.unpack(end + "I", data[4:8])
    (n,) = struct.unpack(end + "H", data[ifd:ifd + 2])
    found = {}
    for k in range(n):
        e = ifd + 2 + 12 * k
        tag, typ, _count = struct.unpack(end + "HHI", data[e:e + 8])
        if tag in (256, 257):
            fmt = {3: "H", 4: "I"}.get(typ)
            if fmt is None:
                return None
            (found[tag],) = struct.unpack(end + fmt, data[e + 8:e + 8 + struct.calcsize(fmt)])
    return (found[256], found[257]) if len(found) == 2 else None


def too_large(data: bytes) -> str | None:
    """The reason an image is refused before decoding (more than MAX_IMAGE_PIXELS), or None."""
    size = header_size(data)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        return (f"image is {size[0]} × {size[1]} px, more than the limit of {MAX_IMAGE_PIXELS} pixels "
                "(not decoded)")
    return None

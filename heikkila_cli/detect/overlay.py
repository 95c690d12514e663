"""Debug overlays: an image with the detections drawn on it (pure, returns an array)."""

from __future__ import annotations

import cv2
import numpy as np

# BGR colours, named in the legend
CANDIDATE = (200, 120, 60)
MEASURED = (0, 220, 0)
MARKER = (255, 0, 255)
DROPPED = (0, 0, 255)
ROWS = (0, 200, 255)


def draw_overlay(grey: np.ndarray, detection, target) -> np.ndarray:
    """(H, W, 3) uint8 BGR image: candidates in grey-blue, measured dots in green with their
    ellipse and id, marker dots ringed in magenta, the grid's row order as a polyline,
    dropped dots as red crosses, and a legend (with the view's status) in the image corner
    with the fewest dots."""
    g = np.clip(grey, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    scale = max(1.0, min(img.shape[:2]) / 600.0)
    thick = max(1, int(round(scale)))
    cand = detection.candidates
    if cand is not None:
        for c, r in zip(cand.centre, cand.radius):
            cv2.circle(img, (int(round(c[0])), int(round(c[1]))), max(1, int(round(r))), CANDIDATE, thick)
    markers = {int(i) for i, _ in getattr(target, "markers", ())}
    if detection.ids is not None and len(detection.ids):
        pts = {int(i): c for i, c in zip(detection.ids, detection.centre)}
        order = [pts[i] for i in sorted(pts)]
        poly = np.round(np.array(order)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [poly], False, ROWS, thick)
        for i, c, e in zip(detection.ids, detection.centre, detection.ellipse):
            centre = (int(round(c[0])), int(round(c[1])))
            if np.all(np.isfinite(e)):
                axes = (max(1, int(round(e[0]))), max(1, int(round(e[1]))))
                cv2.ellipse(img, centre, axes, float(e[2]), 0, 360, MEASURED, thick)
                if int(i) in markers:
                    grown = (axes[0] + 3 * thick, axes[1] + 3 * thick)
                    cv2.ellipse(img, centre, grown, float(e[2]), 0, 360, MARKER, 2 * thick)
            cv2.drawMarker(img, centre, MEASURED, cv2.MARKER_CROSS, int(6 * scale), thick)
            cv2.putText(img, str(int(i)), (centre[0] + int(4 * scale), centre[1] - int(4 * scale)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, MEASURED, thick, cv2.LINE_AA)
    dropped_at = getattr(detection, "dropped_at", None)
    if dropped_at is None and cand is not None and detection.dropped and getattr(detection, "index", None) is not None:
        dropped_at = [cand.centre[detection.index[i]] for i, _ in detection.dropped]
    if dropped_at is not None:
        for c in dropped_at:
            cv2.drawMarker(img, (int(round(c[0])), int(round(c[1]))), DROPPED, cv2.MARKER_TILTED_CROSS,
                           int(10 * scale), thick)
    _legend(img, detection, scale, thick, bool(markers))
    return img


def _legend(img, detection, scale, thick, has_markers) -> None:
    """A key to the colours and the view's status, on a dark box in an image corner."""
    n_drop = len(detection.dropped or [])
    if detection.found:
        status = f"found: {len(detection.ids)} dots" + (" (partial view)" if detection.info.get("partial") else "")
    else:
        status = f"not found: {detection.reason or ''}"
    lines = [(status[:90], (255, 255, 255)), ("candidate", CANDIDATE), ("measured dot, id", MEASURED)]
    if has_markers:
        lines.append(("marker dot", MARKER))
    lines.append((f"dropped ({n_drop})", DROPPED))
    fs = 0.4 * scale
    lh = int(14 * scale)
    width = max(cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, fs, thick)[0][0] for t, _ in lines) + int(30 * scale)
    h = lh * len(lines) + int(6 * scale)
    H, W = img.shape[:2]
    w1, h1 = min(width, W - 1), min(h, H - 1)
    # the image corner with the fewest measured dots (then candidates) under the box
    def under(pts, c):
        pts = np.asarray(pts, float).reshape(-1, 2)
        return int(np.count_nonzero((pts[:, 0] >= c[0]) & (pts[:, 0] < c[0] + w1) & (pts[:, 1] >= c[1])
                                    & (pts[:, 1] < c[1] + h1)))

    cand = detection.candidates.centre if detection.candidates is not None else np.zeros((0, 2))
    corners = [(0, 0), (W - w1, 0), (0, H - h1), (W - w1, H - h1)]
    x0, y0 = min(corners, key=lambda c: (under(detection.centre, c), under(cand, c)))
    img[y0:y0 + h1, x0:x0 + w1] = (img[y0:y0 + h1, x0:x0 + w1] * 0.35).astype(np.uint8)
    for k, (text, colour) in enumerate(lines):
        y = y0 + int(4 * scale) + lh * (k + 1) - int(3 * scale)
        if k:
            cv2.circle(img, (x0 + int(10 * scale), y - int(4 * scale)), int(4 * scale), colour, -1)
        cv2.putText(img, text, (x0 + (int(20 * scale) if k else int(4 * scale)), y), cv2.FONT_HERSHEY_SIMPLEX, fs,
                    colour, thick, cv2.LINE_AA)

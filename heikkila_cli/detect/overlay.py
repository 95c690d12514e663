"""Debug overlays: an image with the detections drawn on it (pure, returns an array)."""

from __future__ import annotations

import cv2
import numpy as np


def draw_overlay(grey: np.ndarray, detection, target) -> np.ndarray:
    """(H, W, 3) uint8 BGR image: candidates in grey-blue, measured dots in green with their
    ellipse and id, the grid's row order as a polyline, dropped dots in red."""
    g = np.clip(grey, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    scale = max(1.0, min(img.shape[:2]) / 600.0)
    thick = max(1, int(round(scale)))
    cand = detection.candidates
    if cand is not None:
        for c, r in zip(cand.centre, cand.radius):
            cv2.circle(img, (int(round(c[0])), int(round(c[1]))), max(1, int(round(r))), (200, 120, 60), thick)
    if detection.ids is not None and len(detection.ids):
        pts = {int(i): c for i, c in zip(detection.ids, detection.centre)}
        order = [pts[i] for i in sorted(pts)]
        poly = np.round(np.array(order)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [poly], False, (0, 200, 255), thick)
        for i, c, e in zip(detection.ids, detection.centre, detection.ellipse):
            centre = (int(round(c[0])), int(round(c[1])))
            if np.all(np.isfinite(e)):
                cv2.ellipse(img, centre, (max(1, int(round(e[0]))), max(1, int(round(e[1])))), float(e[2]),
                            0, 360, (0, 220, 0), thick)
            cv2.drawMarker(img, centre, (0, 220, 0), cv2.MARKER_CROSS, int(6 * scale), thick)
            cv2.putText(img, str(int(i)), (centre[0] + int(4 * scale), centre[1] - int(4 * scale)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, (0, 0, 255), thick, cv2.LINE_AA)
    dropped_at = getattr(detection, "dropped_at", None)
    if dropped_at is None and cand is not None and detection.dropped and getattr(detection, "index", None) is not None:
        dropped_at = [cand.centre[detection.index[i]] for i, _ in detection.dropped]
    if dropped_at is not None:
        for c in dropped_at:
            cv2.drawMarker(img, (int(round(c[0])), int(round(c[1]))), (0, 0, 255), cv2.MARKER_TILTED_CROSS,
                           int(10 * scale), thick)
    return img

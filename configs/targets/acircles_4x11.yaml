# OpenCV's asymmetric circle grid (patternSize (4, 11), CALIB_CB_ASYMMETRIC_GRID).
# spacing_mm is OpenCV's "square size": half the distance between neighbours in a row.
name: acircles_4x11
type: asymmetric-circle-grid
rows: 11
cols: 4
spacing_mm: 20.0
dot_radius_mm: 5.0
polarity: dark-on-light

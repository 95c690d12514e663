# A symmetric circle grid: 8 rows of 11 dots (OpenCV patternSize (11, 8)), 88 points.
name: circles_11x8
type: symmetric-circle-grid
rows: 8
cols: 11
spacing_mm: 20.0
dot_radius_mm: 5.0
polarity: dark-on-light

# Three faces of a 140 mm cube seen from outside (the corner x = y = z = 140 toward the
# camera), an 8 × 8 symmetric grid of dots on each (15 mm pitch, 4 mm radius): 192 points, ids
# 0–63 on "right", 64–127 on "front", 128–191 on "top". A single view calibrates a camera.
#
# Each face places a grid's OpenCV frame (x along a row, y down the columns, z into the face)
# by X = M(ω, φ, κ)·x + t (eq 1 rotation). The grids sit off-centre by different amounts
# (10, 10 / 22, 10 / 10, 22 mm from the faces' lower edges) so that the target has no
# rotational symmetry: with identical centred grids a 120° turn about the cube's diagonal
# would map it onto itself, and no image could tell the faces apart without seeds.
name: cube3_8x8
type: multi-grid
dot_radius_mm: 4.0
polarity: dark-on-light
faces:
  - name: right                    # x = 140, outward normal +x; y 10…115, z 10…115
    grid: {type: symmetric-circle-grid, rows: 8, cols: 8, spacing_mm: 15.0}
    rotation_deg: [-90, 0, 90]     # grid x → +y, grid y → −z (down), grid z → −x
    translation_mm: [140, 10, 115]
  - name: front                    # y = 140, outward normal +y; x 22…127, z 10…115
    grid: {type: symmetric-circle-grid, rows: 8, cols: 8, spacing_mm: 15.0}
    rotation_deg: [-90, 0, -180]   # grid x → −x, grid y → −z, grid z → −y
    translation_mm: [127, 140, 115]
  - name: top                      # z = 140, outward normal +z; x 10…115, y 22…127
    grid: {type: symmetric-circle-grid, rows: 8, cols: 8, spacing_mm: 15.0}
    rotation_deg: [-180, 0, 0]     # grid x → +x, grid y → −y, grid z → −z
    translation_mm: [10, 127, 140]

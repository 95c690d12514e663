# Two perpendicular faces of a 140 mm cube (the vertical edge x = y = 140 toward the camera),
# an 8 × 8 symmetric grid of dots on each (15 mm pitch, 4 mm radius): 128 points, ids 0–63 on
# "right", 64–127 on "front". The paper's Fig. 2 object is of this kind.
#
# Frames as in cube3_8x8.yaml. The grids sit off-centre by different amounts so that the
# 180° turn that swaps the two faces does not map the target onto itself.
name: cube2_8x8
type: multi-grid
dot_radius_mm: 4.0
polarity: dark-on-light
faces:
  - name: right                    # x = 140, outward normal +x; y 10…115, z 10…115
    grid: {type: symmetric-circle-grid, rows: 8, cols: 8, spacing_mm: 15.0}
    rotation_deg: [-90, 0, 90]
    translation_mm: [140, 10, 115]
  - name: front                    # y = 140, outward normal +y; x 22…127, z 20…125
    grid: {type: symmetric-circle-grid, rows: 8, cols: 8, spacing_mm: 15.0}
    rotation_deg: [-90, 0, -180]
    translation_mm: [127, 140, 125]

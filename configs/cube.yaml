# Single-view calibration from a 3-D target given as a point table (X Y Z u v nx ny nz).
output_dir: ../runs/cube
camera: cameras/sony.yaml
point_tables: ../sample_data/cube/cube_view.txt
truth: ../sample_data/cube/truth.json
import_points:
  dot_radius_mm: 3.0
correct_bias:
  model: centroid
  iterations: 2          # one view of a 3-D target: the two-step start is ~1 px off in u0

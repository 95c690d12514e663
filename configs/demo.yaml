# The demo pipeline: `heikkila run` (no argument) runs this on sample_data/.
# Paths are relative to this file.
description: >
  12 rendered views of an 11 x 8 dot grid seen by the paper's Table 1 camera ("sony"),
  with blur, noise, uneven illumination and lens distortion; ground truth in truth.json.
output_dir: ../runs/demo
camera: cameras/sony.yaml
target: targets/circles_11x8.yaml
images: ../sample_data/planar/*.png
truth: ../sample_data/planar/truth.json
calibrate:
  radial_terms: 2
correct_bias:
  model: centroid        # the area centroid of the distorted dot image: what detect measures
  iterations: 1
fit_inverse:
  grid: 40
  margin: 0.1
verify:
  parameter_sigma: 0.05  # parameters may drift by this many of their σ
  residual_px: 0.001
  point_px: 0.001

# A 2448 × 2048 px machine-vision camera (3.45 µm pixels: chip 8.4456 × 7.0656 mm) with a
# 12 mm lens and moderate barrel distortion (about 95 px at the image corners).
# Use with `heikkila synth --intrinsics` and configs/cameras/machine_vision_5mp.yaml.
name: large_12mm
s_u: 1.0
f_mm: 12.0
u0: 1227.3
v0: 1019.8
k1: -2.0e-3
k2: 1.0e-5
p1: 1.5e-5
p2: -2.0e-5

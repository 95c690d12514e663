# Intrinsics of the paper's Table 1 (Heikkilä & Silvén 1997), for the "sony" camera
# (768 × 576 px, chip 6.2031 × 4.6515 mm). Use with `heikkila synth --intrinsics`.
name: sony_table1
s_u: 1.0039
f_mm: 8.3431
u0: 367.6093
v0: 305.8503
k1: -3.186e-3
k2: 4.755e-5
p1: -3.275e-5
p2: -1.565e-5

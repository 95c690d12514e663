# The camera of the paper's Tables 1–2 ("sony" in the authors' toolbox).
name: sony
image_size: [768, 576]            # pixels: width, height
sensor_size_mm: [6.2031, 4.6515]  # effective CCD chip: width, height → D_u = 768/6.2031, D_v = 576/4.6515
nominal_focal_mm: 8.5

# A 5-megapixel machine-vision camera (2448 × 2048, 3.45 µm pixels) with a 12 mm lens.
name: mv5mp
image_size: [2448, 2048]
sensor_size_mm: [8.4456, 7.0656]
nominal_focal_mm: 12.0

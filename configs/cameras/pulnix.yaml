# The second camera of the authors' toolbox ("pulnix").
name: pulnix
image_size: [512, 512]
sensor_size_mm: [4.3569, 4.2496]
nominal_focal_mm: 16.0

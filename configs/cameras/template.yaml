# Camera config template. Copy, rename and fill in from the camera's data sheet.
name: my-camera                   # free text, carried into every artefact
image_size: [2448, 2048]          # pixels: width, height of the images you calibrate from
# Effective chip size in mm (width, height): D_u = width_px / width_mm and
# D_v = height_px / height_mm convert mm on the chip to pixels. The values need not be exact
# (an error in D_u is absorbed by s_u and f), but f is reported in mm only if they are right.
# If the chip size is unknown, give the image size in pixels here: then D_u = D_v = 1, and
# f comes out in pixels (the artefacts keep the key f_mm), k1, k2, k3 in px⁻², px⁻⁴, px⁻⁶ and
# p1, p2 in px⁻¹; tables, artefacts (their `units` section) and the report say so.
sensor_size_mm: [8.4456, 7.0656]  # e.g. 3.45 µm pixels
nominal_focal_mm: 12.0            # the lens's nominal focal length; seeds step 1 for nearly parallel views

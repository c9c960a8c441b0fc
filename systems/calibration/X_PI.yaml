# Ultrasound image I in the probe tip P: origin at the top-left pixel, +x along image columns
# (= the array, +x of P), +y down the image (= the beam, +z of P). Pixel spacing is a property
# of the image settings (depth 45 mm, 256 x 256 px), not of this rigid transform.
parent: "P"
child: "I"
date: "2026-12-12"
method: "design value (the 38.4 mm array, 128 x 0.3 mm, centred on the probe tip)"
residual_m: 0.0
num_points: 0
X_parent_child:
  translation: [-0.0192, 0.0, 0.0]
  rotation: !Rpy { deg: [90.0, 0.0, 0.0] }

# Probe tip P in the flange F (iiwa_link_7): design value of our adapter and linear_probe.sdf.
# A measured pivot calibration replaces it on hardware.
parent: "F"
child: "P"
date: "2026-12-12"
method: "design value (CAD of adapter + probe)"
residual_m: 0.0
num_points: 0
X_parent_child:
  translation: [0.0, 0.0, 0.145]
  rotation: !Rpy { deg: [0.0, 0.0, 0.0] }

# Camera C in the robot base B. In simulation the camera is mounted exactly here (about 1.05 m
# above the table, looking straight down at the patient's arm, image rows along the world x);
# on hardware `drake-us calibrate` writes the measured value.
parent: "B"
child: "C"
date: "2026-12-12"
method: "design value (simulated camera mount)"
residual_m: 0.0
num_points: 0
X_parent_child:
  translation: [0.55, 0.0, 1.05]
  rotation: !Rpy { deg: [180.0, 0.0, 90.0] }

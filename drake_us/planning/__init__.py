"""Motion planning: probe-pose paths, inverse kinematics, timing (toppra), the trajectory source."""

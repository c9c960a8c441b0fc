"""The iiwa + probe model that planning and control share (kinematics, limits, plant)."""

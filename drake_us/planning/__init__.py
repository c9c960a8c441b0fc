"""Motion planning: probe-pose paths, inverse kinematics, timing (toppra), the trajectory source.

- ``path``: ``PosesFromArray`` / ``PosesToArray`` ((N, 7) x,y,z,qw,qx,qy,qz <-> X_BP list),
  ``ValidatePath``, ``DensifyPath``, ``PlaceholderArmTopPath`` (test path over the placeholder).
- ``ik.PathIk``: warm-started, collision-aware IK of a whole path (no branch flips).
- ``timing.TimeJointPath``: toppra under joint velocity/acceleration and probe-speed limits.
- ``blending.CorrectionBlender``: ruckig jerk-limited blending of lateral corrections.
- ``scan_plan.PlanScan``: every phase planned and checked before anything moves.
- ``trajectory_source.ScanTrajectorySource``: the LeafSystem playing the plan back.
- ``command``: layout of the command vector (pose, twist, joint reference, force, phase).
"""

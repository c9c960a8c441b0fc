"""Control: the hybrid impedance/force controller and the safety supervisor (cores and systems).

- ``hybrid_impedance``: the control law (``HybridImpedanceLaw``, ``ImpedanceConfig``).
- ``controller_system.HybridImpedanceController``: the law as a discrete system (1 kHz).
- ``safety``: supervisor logic (``SafetyConfig``, ``CheckLimits``, modes and reasons).
- ``supervisor_system.SafetySupervisor``: between controller and robot; ``Interventions``.
- ``robot_model.MakeRobotModel``: the controllers' own arm-plus-probe plant.
- ``evaluation``: ``SimulateScan``, ``MeasureScan``, ``WriteForceLog``.
- ``commands``: ``drake-us scan``.
"""

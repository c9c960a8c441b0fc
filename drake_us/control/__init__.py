"""Control: the hybrid impedance/force controller and the safety supervisor (cores and systems).

- ``hybrid_impedance``: the control law (``HybridImpedanceLaw``, ``ImpedanceConfig``).
- ``controller_system.HybridImpedanceController``: the law as a discrete system (1 kHz).
- ``safety``: supervisor logic (``SafetyConfig``, ``CheckLimits``, modes and reasons).
- ``supervisor_system.SafetySupervisor``: between controller and robot; ``Interventions``.

The arm-plus-probe plant they compute with is ``drake_us.robot.model`` (planning shares it); running
a whole scan (``SimulateScan``, ``drake-us scan``) lives above the diagram, in ``drake_us.scan``.
"""

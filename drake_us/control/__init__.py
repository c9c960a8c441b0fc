"""Control: the hybrid impedance/force controller and the safety supervisor (cores and systems)."""

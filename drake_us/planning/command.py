"""Layout of the command vector the trajectory source sends to the controller and supervisor.

One vector port instead of six keeps the 1 kHz loop cheap. All quantities in world W = base B.
"""

from __future__ import annotations

import enum

import numpy as np

P_WPD = slice(0, 3)        # commanded probe-tip position, m
R_WPD = slice(3, 12)       # commanded probe-tip rotation matrix, row-major
V_WPD = slice(12, 18)      # commanded probe spatial velocity [w; v], rad/s and m/s
Q_REF = slice(18, 25)      # joint reference (IK solution) for the null-space posture, rad
TARGET_FORCE = 25          # beam-axis force target, N (0: no force regulation)
PHASE = 26                 # Phase value
SIZE = 27


class Phase(enum.IntEnum):
    """Phases of a scan, in order; RETRACT is the supervisor's (see drake_us.control.safety)."""

    APPROACH = 0
    DESCEND = 1
    SCAN = 2
    LIFTOFF = 3
    HOME = 4
    DONE = 5
    RETRACT = 6
    # Before a plan exists (the scan diagram looks, registers and plans inside the simulation):
    # the probe holds its home pose. Last, so that the values above never change.
    WAIT = 7


PHASE_NAMES = {p.value: p.name.lower() for p in Phase}


def PackCommand(out: np.ndarray, p_WPd, R_WPd, V_WPd, q_ref, target_force_N: float,
                phase: int) -> None:
    """Writes the fields into ``out`` (SIZE,) in place."""
    out[P_WPD] = p_WPd
    out[R_WPD] = np.asarray(R_WPd).reshape(9)
    out[V_WPD] = V_WPd
    out[Q_REF] = q_ref
    out[TARGET_FORCE] = target_force_N
    out[PHASE] = phase

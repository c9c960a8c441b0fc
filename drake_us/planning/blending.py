"""Jerk-limited blending of online path corrections (ruckig).

The centering system asks for lateral offsets of the probe (along the array, +x of P, and
across it, +y of P). A requested offset can jump (a new vessel estimate); the commanded offset
must not. :class:`CorrectionBlender` moves the commanded offset toward the request with ruckig's
time-optimal, jerk-limited profile, one control period at a time. It is stateless: the caller
keeps (position, velocity, acceleration) in its Context and passes them in.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import atexit
import dataclasses
import math
import weakref

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from drake_us.errors import DrakeUsError


@dataclasses.dataclass
class BlendingConfig:
    """Limits of the commanded lateral offset."""

    # Largest offset the correction may request from the planned path, m (requests are clipped).
    max_offset_m: float = 0.03
    # Speed limit of the offset, m/s.
    max_velocity_m_s: float = 0.01
    # Acceleration limit of the offset, m/s^2.
    max_acceleration_m_s2: float = 0.05
    # Jerk limit of the offset, m/s^3.
    max_jerk_m_s3: float = 0.5


# Blenders alive at interpreter exit (held by Drake systems) drop their ruckig objects first, so
# nanobind does not report them as leaked.
_LIVE_BLENDERS = weakref.WeakSet()


@atexit.register
def _ReleaseRuckig():
    for blender in list(_LIVE_BLENDERS):
        blender._otg = blender._input = blender._output = None


class CorrectionBlender:
    """One ruckig step of an ``ndof``-dimensional offset toward a (possibly jumping) target."""

    def __init__(self, config: BlendingConfig, period_s: float, ndof: int = 2):
        if not (config.max_velocity_m_s > 0 and config.max_acceleration_m_s2 > 0
                and config.max_jerk_m_s3 > 0 and config.max_offset_m >= 0 and period_s > 0):
            raise DrakeUsError("blending limits and the control period must be positive")
        self._config = config
        self._ndof = ndof
        self._otg = Ruckig(ndof, period_s)
        # Scratch only: every field is overwritten on every Step.
        self._input = InputParameter(ndof)
        self._output = OutputParameter(ndof)
        self._input.max_velocity = [config.max_velocity_m_s] * ndof
        self._input.max_acceleration = [config.max_acceleration_m_s2] * ndof
        self._input.max_jerk = [config.max_jerk_m_s3] * ndof
        self._input.target_velocity = [0.0] * ndof
        self._input.target_acceleration = [0.0] * ndof
        _LIVE_BLENDERS.add(self)

    def Step(self, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
             target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advances the offset by one period toward ``target`` (all (ndof,), metres-based).

        A non-finite target is ignored (the offset keeps heading to where it was going: zero
        velocity target at the current position), so a corrupt correction never moves the probe.
        """
        # Plain-float lists throughout: the trajectory source calls this every control tick while
        # a correction blends in, and numpy's reductions and clip on 2-vectors cost more than
        # ruckig's own step.
        limit = self._config.max_offset_m
        goal = np.asarray(target, dtype=float).tolist()
        if not all(map(math.isfinite, goal)):
            goal = np.asarray(position, dtype=float).tolist()
        inp = self._input
        inp.current_position = np.asarray(position, dtype=float).tolist()
        inp.current_velocity = np.asarray(velocity, dtype=float).tolist()
        inp.current_acceleration = np.asarray(acceleration, dtype=float).tolist()
        inp.target_position = [min(max(g, -limit), limit) for g in goal]
        result = self._otg.update(inp, self._output)
        if result not in (Result.Working, Result.Finished):
            # Should not happen with valid limits; hold still rather than guess.
            return (np.asarray(position, float).copy(), np.zeros(self._ndof), np.zeros(self._ndof))
        out = self._output
        return (np.array(out.new_position), np.array(out.new_velocity), np.array(out.new_acceleration))

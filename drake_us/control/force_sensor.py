"""A model of the iiwa's probe-force estimate, for simulation: noise, delay and bias.

The real iiwa has no force sensor at the probe: ``probe.wrench`` on hardware is its external
joint-torque estimate mapped through the probe Jacobian (``ProbeWrenchFromJointTorques``), which
is noisy (about 0.5-1 N at the probe), a few milliseconds late and biased by model error (a
payload mass or friction error shows as a constant force). In simulation ``probe.wrench`` is
Drake's contact result, exact and instantaneous; ``AddForceSensorModel`` puts the hardware's
errors back between it and the scan loop, so the controller, the trajectory source and the
supervisor see what they would see on the robot, while the logs keep the true contact force.

The model, per control tick k (period dt): ``F_seen[k] = F_true[k - d] + b + n[k]``, with
``d = round(delay_s / dt)`` ticks, ``b`` the constant force error in W, and ``n`` white Gaussian
noise on each force component in W (``noise_rms_N`` RMS); the torque part is only delayed. Built
from Drake's C++ primitives (no Python in the 1 kHz loop); the noise is a ``RandomSource`` whose
state lives in the Context, seeded by ``SeedForceSensorNoise``.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import math
import typing

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.primitives import (
    Adder, ConstantVectorSource, DiscreteTimeDelay, MatrixGain, RandomSource)

from drake_us.errors import DrakeUsError


@dataclasses.dataclass
class ForceSensorConfig:
    """The probe-force estimate the scan loop sees (simulation only)."""

    # False: the loop sees Drake's contact result itself (an ideal sensor; the other fields are
    # then unused). True: the joint-torque estimate's errors below are added.
    enabled: bool = False
    # White noise on each force component in W, N RMS per control tick (a real iiwa's estimate
    # is about 0.5-1 N at the probe).
    noise_rms_N: float = 0.5
    # Latency of the estimate, s, rounded to whole control periods.
    delay_s: float = 0.005
    # Constant force error on the probe in W, N (e.g. a payload mass error along gravity). With
    # the probe pointing down, +z_W reads as extra pressing force: [0, 0, 0.3] makes the
    # controller press 0.3 N less than it believes.
    bias_force_W_N: typing.List[float] = dataclasses.field(
        default_factory=lambda: [0.0, 0.0, 0.3])
    # Seed of the noise (the same seed gives the same noise sequence).
    seed: int = 0


def IiwaJointTorqueSensor() -> ForceSensorConfig:
    """The model of a real iiwa's estimate: 0.5 N RMS noise, 5 ms delay, 0.3 N bias."""
    return ForceSensorConfig(enabled=True)


def ValidateForceSensorConfig(config: ForceSensorConfig) -> None:
    bias = np.asarray(config.bias_force_W_N, float)
    if bias.shape != (3,) or not np.all(np.isfinite(bias)):
        raise DrakeUsError("the force sensor's bias_force_W_N needs 3 finite numbers (N)")
    if not (math.isfinite(config.noise_rms_N) and config.noise_rms_N >= 0):
        raise DrakeUsError("the force sensor's noise_rms_N must be a number >= 0")
    if not (math.isfinite(config.delay_s) and 0 <= config.delay_s <= 0.1):
        raise DrakeUsError("the force sensor's delay_s must lie in 0..0.1 s")


def AddForceSensorModel(builder, wrench_port, config: ForceSensorConfig, *, period_s: float):
    """Adds the model after ``wrench_port`` (6,) ``[tau; f]`` in W; returns (the sensed wrench's
    output port, the noise RandomSource for ``SeedForceSensorNoise``)."""
    ValidateForceSensorConfig(config)
    ticks = int(round(config.delay_s / period_s))
    adder = builder.AddSystem(Adder(3, 6))
    adder.set_name("force_sensor_sum")
    if ticks > 0:
        delay = builder.AddSystem(DiscreteTimeDelay(period_s, ticks, 6))
        delay.set_name("force_sensor_delay")
        builder.Connect(wrench_port, delay.get_input_port())
        builder.Connect(delay.get_output_port(), adder.get_input_port(0))
    else:
        builder.Connect(wrench_port, adder.get_input_port(0))
    bias = builder.AddSystem(ConstantVectorSource(
        np.concatenate([np.zeros(3), np.asarray(config.bias_force_W_N, float)])))
    bias.set_name("force_sensor_bias")
    builder.Connect(bias.get_output_port(), adder.get_input_port(1))
    noise = builder.AddSystem(RandomSource(RandomDistribution.kGaussian, 3, period_s))
    noise.set_name("force_sensor_noise")
    scale = builder.AddSystem(MatrixGain(np.vstack([np.zeros((3, 3)),
                                                    config.noise_rms_N * np.eye(3)])))
    builder.Connect(noise.get_output_port(), scale.get_input_port())
    builder.Connect(scale.get_output_port(), adder.get_input_port(2))
    return adder.get_output_port(), noise


def SeedForceSensorNoise(noise: RandomSource, root_context, seed: int) -> None:
    """Draws the noise source's state from ``seed`` (call before Simulator.Initialize)."""
    noise.SetRandomContext(noise.GetMyMutableContextFromRoot(root_context), RandomGenerator(seed))

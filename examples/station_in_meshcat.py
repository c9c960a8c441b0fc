"""Open the simulated scan station in Meshcat and sweep the iiwa's first joint.

    .venv/bin/python examples/station_in_meshcat.py [--scenario-name Sim] [--duration 10]

Open the printed URL in a browser. The same script drives the real robot only if you pick a
Hardware variant and a robot is listening on LCM: don't, unless you mean it.
"""

import argparse

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_us.paths import DEFAULT_SCENARIO_FILE
from drake_us.scenario import LoadScenario
from drake_us.station import MakeScanStation


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario-name", default="Sim")
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()

    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name=args.scenario_name)
    if scenario.iiwa_driver.control_mode == "torque_only":
        parser.error("this example commands joint positions: pick a position-mode variant (Sim)")
    meshcat = Meshcat()
    print(f"Meshcat: {meshcat.web_url()}")
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeScanStation(scenario, meshcat))

    # A slow sweep of joint 1 around the home pose, +-0.3 rad.
    home = np.asarray(scenario.home_position_rad)
    times = np.linspace(0.0, args.duration, 5)
    offsets = 0.3 * np.sin(2 * np.pi * times / args.duration)
    knots = np.array([home + np.r_[o, np.zeros(6)] for o in offsets]).T
    source = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.CubicShapePreserving(times, knots))
    )
    builder.Connect(source.get_output_port(), station.GetInputPort("iiwa.position"))
    diagram = builder.Build()

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.GetInputPort("iiwa.torque").FixValue(station.GetMyContextFromRoot(context), np.zeros(7))
    simulator.set_target_realtime_rate(1.0)
    simulator.AdvanceTo(args.duration)


if __name__ == "__main__":
    main()

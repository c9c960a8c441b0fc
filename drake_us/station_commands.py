"""``drake-us sim``: run the simulated scan station holding its home pose."""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.paths import DEFAULT_SCENARIO_FILE
from drake_us.scenario import LoadScenario

_log = logging.getLogger(__name__)


def Register(subparsers) -> None:
    parser = subparsers.add_parser(
        "sim",
        help="simulate the scan station (gravity-compensated iiwa holding its home pose)",
        description="Simulate the scan station: the iiwa holds its home pose above the table, "
        "gravity compensated by the driver. Hardware variants are refused.",
    )
    parser.add_argument("--scenario-file", default=str(DEFAULT_SCENARIO_FILE),
                        help="scenario YAML file (default: %(default)s)")
    parser.add_argument("--scenario-name", default="Sim", help="variant to run (default: Sim)")
    parser.add_argument("--duration", type=float, default=2.0,
                        help="simulated time to run, seconds (default: %(default)s)")
    parser.add_argument("--meshcat", action="store_true",
                        help="draw the station in Meshcat, print its URL, run at real time")
    parser.set_defaults(func=_RunSim)


def _RunSim(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise DrakeUsError("--duration must be a positive number of seconds")
    scenario = LoadScenario(filename=args.scenario_file, scenario_name=args.scenario_name)
    if scenario.hardware:
        raise DrakeUsError(
            f"scenario '{args.scenario_name}' drives the real robot; `drake-us sim` runs only "
            "simulated variants"
        )
    # Imported here so that `drake-us --help` and error paths stay fast.
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    from drake_us.station import MakeScanStation

    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    station = MakeScanStation(scenario, meshcat)
    simulator = Simulator(station)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    if meshcat is not None:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    home = np.asarray(scenario.home_position_rad)
    if station.HasInputPort("iiwa.position"):
        station.GetInputPort("iiwa.position").FixValue(context, home)
    if station.HasInputPort("iiwa.torque"):
        # The driver already compensates gravity: no feed-forward torque holds the pose.
        station.GetInputPort("iiwa.torque").FixValue(context, np.zeros(home.size))
    start = time.monotonic()
    simulator.AdvanceTo(args.duration)
    wall_s = time.monotonic() - start
    q = station.GetOutputPort("iiwa.position_measured").Eval(context)
    drift_rad = float(np.max(np.abs(q - home)))
    print(
        f"simulated {args.duration:.3f} s of '{args.scenario_name}' in {wall_s:.2f} s wall time; "
        f"max joint drift from home {drift_rad:.2e} rad",
        flush=True,
    )
    return 0

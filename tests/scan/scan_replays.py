"""A Meshcat replay of the scan station for the page tests (a helper module with a tree-unique name)."""

import numpy as np

from drake_us.paths import DEFAULT_SCENARIO_FILE


def RecordStationReplay(path, *, draw_patient: bool = True, seconds: float = 0.3):
    """replay.html of the SimScan station held at home for ``seconds`` (torque mode, zero torque
    on top of the driver's gravity compensation), with the scan's overlays; ``draw_patient=False``
    removes the arm from the scene before the page is written. Returns (path, meshcat, the
    ultrasound drawer)."""
    from pydrake.geometry import Meshcat
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.systems.analysis import Simulator

    from drake_us.scan import meshcat_scene, replay
    from drake_us.scenario import LoadScenario
    from drake_us.station import MakeScanStation

    meshcat = Meshcat()
    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="SimScan")
    station = MakeScanStation(scenario, meshcat, camera=False)
    simulator = Simulator(station)
    station.GetInputPort("iiwa.torque").FixValue(simulator.get_mutable_context(), np.zeros(7))
    meshcat_scene.SetScanView(meshcat)
    replay.StartReplayRecording(meshcat)
    rng = np.random.default_rng(0)
    meshcat_scene.DrawPointCloud(meshcat, rng.normal([0.6, -0.1, 0.08], [0.01, 0.1, 0.01], (3000, 3)))
    meshcat_scene.DrawPath(meshcat, np.array([[0.6, -0.25, 0.1], [0.6, -0.1, 0.1], [0.6, 0.05, 0.1]]))
    drawer = meshcat_scene.UltrasoundImageDrawer(meshcat, [0.15e-3, 0.176e-3], keyframe_period_s=0.1)
    trace = meshcat_scene.ExecutedPathTrace(meshcat, redraw_every=5)
    frame = rng.rayleigh(60.0, (256, 256)).clip(0, 255).astype(np.uint8)
    mask = np.zeros((256, 256), np.uint8)
    mask[100:130, 110:150] = 1
    for k in range(4):
        t = 0.1 * k
        simulator.AdvanceTo(t)
        X_WI = RigidTransform(RotationMatrix.MakeXRotation(np.pi / 2), [0.6, -0.2 + 0.05 * k, 0.1])
        drawer.Draw(t, frame, X_WI, mask)
        trace.Add(X_WI.translation())
    trace.Draw()
    simulator.AdvanceTo(max(seconds, simulator.get_context().get_time()))
    drawer.Finish(simulator.get_context().get_time())
    if not draw_patient:
        meshcat.Delete("/drake/illustration/patient")
    replay.WriteReplayHtml(meshcat, path, live_only_paths=(meshcat_scene.LIVE_ULTRASOUND_PATH,))
    return path, meshcat, drawer

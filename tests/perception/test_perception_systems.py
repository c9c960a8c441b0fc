import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from drake_us.perception.camera import FrameRecorder, RgbdFrame
from drake_us.perception.systems import (
    ArmPerception, CameraSource, ExtractTarget, SimulatedKeypoints)


def _X_BC():
    return RigidTransform(RollPitchYaw(np.pi, 0, np.pi / 2), [0.55, 0.0, 1.05])


def test_replay_diagram_gives_the_same_clouds_as_the_core(tmp_path, bent_arm):
    K = bent_arm.intrinsics
    X_BC = _X_BC()
    rec = FrameRecorder(tmp_path / "rec", K, X_BC=X_BC)
    rec.Write(RgbdFrame(color=np.zeros(bent_arm.depth_m.shape + (3,), np.uint8),
                        depth_m=bent_arm.depth_m, intrinsics=K))
    from drake_us.perception.camera import ReplaySource
    from drake_us.perception.keypoints import JointKeypoints
    from pydrake.common.value import AbstractValue
    from pydrake.systems.primitives import ConstantValueSource

    builder = DiagramBuilder()
    cam = builder.AddSystem(CameraSource(K, replay=ReplaySource(tmp_path / "rec")))
    kp = JointKeypoints(pixels=dict(bent_arm.joints_px), confidence={n: 1.0 for n in
                                                                     bent_arm.joints_px})
    joints = builder.AddSystem(ConstantValueSource(AbstractValue.Make(kp)))
    perc = builder.AddSystem(ArmPerception(K))
    builder.Connect(cam.GetOutputPort("depth_image"), perc.GetInputPort("depth_image"))
    builder.Connect(cam.GetOutputPort("X_BC"), perc.GetInputPort("X_BC"))
    builder.Connect(joints.get_output_port(), perc.GetInputPort("joints"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    target = perc.GetOutputPort("target").Eval(perc.GetMyContextFromRoot(ctx))
    # The recording stores whole millimetres; the core on the quantised frame agrees exactly.
    direct = ExtractTarget(ReplaySource(tmp_path / "rec").Frame(0).depth_m, K,
                           bent_arm.joints_px, X_BC)
    np.testing.assert_allclose(target.forearm.p_B, direct.forearm.p_B)
    np.testing.assert_allclose(target.upperarm.n_C, direct.upperarm.n_C)
    np.testing.assert_allclose(target.forearm.p_B,
                               target.forearm.p_C @ X_BC.rotation().matrix().T
                               + X_BC.translation())
    # Joints: halfway between the skin top and the table, near the true centres.
    for n, p_C in bent_arm.p_CJ.items():
        assert np.linalg.norm(X_BC.inverse() @ target.joints_B[n] - p_C) < 0.02


def test_simulated_keypoints_repeat_per_frame(bent_arm):
    X_BC = _X_BC()
    p_BJ = {n: X_BC @ p for n, p in bent_arm.p_CJ.items()}
    sys = SimulatedKeypoints(p_BJ, bent_arm.intrinsics, seed=5)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("X_BC").FixValue(ctx, X_BC)
    a = sys.GetOutputPort("joints").Eval(ctx).pixels["elbow"].copy()
    b = sys.GetOutputPort("joints").Eval(ctx).pixels["elbow"]
    np.testing.assert_allclose(a, b)
    assert np.linalg.norm(a - bent_arm.joints_px["elbow"]) < 10

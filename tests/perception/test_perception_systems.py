import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from drake_us.perception.camera import FrameRecorder, RgbdFrame
from drake_us.perception.systems import (
    ArmPerception, CameraSource, SimulatedKeypoints)


def _X_BC():
    return RigidTransform(RollPitchYaw(np.pi, 0, np.pi / 2), [0.55, 0.0, 1.05])


def _Pixels(p_C, K):
    """(N, 2) integer pixels (u, v) of camera-frame points (N, 3)."""
    u = np.round(K.fx * p_C[:, 0] / p_C[:, 2] + K.cx).astype(int)
    v = np.round(K.fy * p_C[:, 1] / p_C[:, 2] + K.cy).astype(int)
    return u, v


def test_replay_diagram_clouds_lie_on_the_true_segments(tmp_path, bent_arm):
    """ArmPerception on a replayed frame, checked against the renderer's truth (its labels, its
    noise-free depth and its joint centres), not against the core it calls."""
    from drake_us.perception.synthetic import (
        LABEL_FOREARM, LABEL_UPPERARM, RenderSyntheticArm, SyntheticArmScene)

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
    clean = RenderSyntheticArm(SyntheticArmScene(elbow_deg=140)).depth_m  # same scene, no noise
    p_CJ = bent_arm.p_CJ
    for seg, label, (a, b) in ((target.forearm, LABEL_FOREARM, ("elbow", "wrist")),
                               (target.upperarm, LABEL_UPPERARM, ("shoulder", "elbow"))):
        # Camera -> base through the calibration the recording carries.
        np.testing.assert_allclose(
            seg.p_B, seg.p_C @ X_BC.rotation().matrix().T + X_BC.translation(), atol=1e-9)
        u, v = _Pixels(seg.p_C, K)
        inside = (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
        assert inside.all()
        # Each point lies on its own segment's pixels ...
        assert (bent_arm.labels[v, u] == label).mean() > 0.95
        # ... on the true (noise-free) surface: the noise is ~1-2 mm and the voxel filter
        # averages it ...
        err = np.abs(seg.p_C[:, 2] - clean[v, u])
        assert np.nanmedian(err) < 0.002 and np.nanpercentile(err, 90) < 0.006
        # ... with outward normals (towards the camera) ...
        assert (np.sum(seg.n_C * seg.p_C, axis=1) < 0).mean() > 0.9
        # ... and covering the segment from joint to joint (not a patch of it).
        axis = p_CJ[b] - p_CJ[a]
        s = (seg.p_C - p_CJ[a]) @ axis / np.dot(axis, axis)
        assert np.percentile(s, 2) < 0.15 and np.percentile(s, 98) > 0.85, (label, s.min(), s.max())
    # Joints: halfway between the skin top and the table, near the true centres.
    for n, p_C in p_CJ.items():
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

"""The perception stage's Drake shells: ``CameraSource``, ``SimulatedKeypoints``, ``ArmPerception``,
``PatientMotionMonitor``.

Each is a thin LeafSystem over the functional core. Nothing changes in attributes: random draws
(depth noise, keypoint noise) are seeded by ``(seed, frame index)`` with the frame index
``floor(t * fps)``, so the same time gives the same frame in simulation, replay and Monte Carlo.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem, ValueProducer
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import CameraIntrinsics, CleanDepth, DepthNoiseModel, ReplaySource
from drake_us.perception.clouds import CloudConfig, JointPositions, MaskCloud, SegmentCloud
from drake_us.perception.extraction import JOINT_NAMES, ArmExtractionConfig, ExtractArm
from drake_us.perception.keypoints import (
    JointKeypoints, SimulatedKeypointConfig, SimulatedKeypointDetector)
from drake_us.perception.motion import (
    CompareArmSurface, MotionMonitorConfig, MotionVerdict, UpdateVerdict)

_log = logging.getLogger(__name__)


def _DepthArray(image) -> np.ndarray:
    return np.array(image.data, dtype=np.float32).reshape(image.height(), image.width())


def _ColorArray(image) -> np.ndarray:
    return np.array(image.data, dtype=np.uint8).reshape(image.height(), image.width(), -1)[..., :3]


class CameraSource(LeafSystem):
    """One set of camera ports whatever the camera: the station's simulated one (with the depth
    noise model added) or a recorded folder.

    .. pydrake_system::

        name: CameraSource
        input_ports:
        - rgb_image (simulated only)
        - depth_image (simulated only)
        - X_BC (simulated only)
        output_ports:
        - color_image
        - depth_image
        - intrinsics
        - X_BC

    Simulated: connect the station's ``camera.rgb_image``, ``camera.depth_image`` and
    ``camera.X_BC``; depth gets ``noise`` (None = ideal) seeded by ``(seed, floor(t * fps))``.
    Replay: frame ``i`` is shown from ``times[i]`` on; ``X_BC`` comes from the recording's
    ``X_BC.yaml`` or the ``X_BC`` argument.
    """

    def __init__(self, intrinsics: CameraIntrinsics, *, replay: ReplaySource | None = None,
                 noise: DepthNoiseModel | None = None, seed: int = 0, fps: float = 30.0,
                 X_BC: RigidTransform | None = None):
        super().__init__()
        self._intrinsics = intrinsics
        self._replay = replay
        self._noise = noise
        self._seed = seed
        self._fps = fps
        W, H = intrinsics.width, intrinsics.height
        if replay is None:
            self._rgb_in = self.DeclareAbstractInputPort(
                "rgb_image", AbstractValue.Make(ImageRgba8U(W, H)))
            self._depth_in = self.DeclareAbstractInputPort(
                "depth_image", AbstractValue.Make(ImageDepth32F(W, H)))
            self._X_BC_in = self.DeclareAbstractInputPort(
                "X_BC", AbstractValue.Make(RigidTransform()))
        else:
            if (replay.intrinsics.width, replay.intrinsics.height) != (W, H):
                raise DrakeUsError("The recording's image size differs from the intrinsics.")
            self._times = np.array([replay.Frame(i).time_s for i in range(len(replay))])
            self._X_BC = X_BC if X_BC is not None else replay.X_BC
            if self._X_BC is None:
                raise DrakeUsError("The recording has no X_BC.yaml; pass X_BC.")
        self._color_out = self.DeclareAbstractOutputPort(
            "color_image", lambda: AbstractValue.Make(ImageRgba8U(W, H)), self._CalcColor)
        self._depth_out = self.DeclareAbstractOutputPort(
            "depth_image", lambda: AbstractValue.Make(ImageDepth32F(W, H)), self._CalcDepth)
        self._intrinsics_out = self.DeclareAbstractOutputPort(
            "intrinsics", lambda: AbstractValue.Make(intrinsics), self._CalcIntrinsics)
        self._X_BC_out = self.DeclareAbstractOutputPort(
            "X_BC", lambda: AbstractValue.Make(RigidTransform()), self._CalcX_BC)

    def _ReplayFrame(self, context):
        i = int(np.searchsorted(self._times, context.get_time() + 1e-9, side="right")) - 1
        return self._replay.Frame(max(0, i))

    def _CalcColor(self, context, output):
        if self._replay is None:
            output.set_value(self._rgb_in.Eval(context))
            return
        rgb = self._ReplayFrame(context).color
        image = ImageRgba8U(rgb.shape[1], rgb.shape[0])
        image.mutable_data[..., :3] = rgb
        image.mutable_data[..., 3] = 255
        output.set_value(image)

    def _CalcDepth(self, context, output):
        if self._replay is None:
            depth = _DepthArray(self._depth_in.Eval(context))
            if self._noise is not None:
                frame = int(np.floor(context.get_time() * self._fps + 1e-9))
                depth = self._noise.Apply(depth, np.random.default_rng([self._seed, frame]))
        else:
            depth = self._ReplayFrame(context).depth_m
        image = ImageDepth32F(depth.shape[1], depth.shape[0])
        # Drake marks invalid depth as 0 (too close) or inf (too far); NaN is never produced.
        # (nan_to_num alone would turn inf into the largest float, a "valid" depth.)
        image.mutable_data[..., 0] = np.nan_to_num(depth, nan=0.0, posinf=np.inf)
        output.set_value(image)

    def _CalcIntrinsics(self, context, output):
        output.set_value(self._intrinsics)

    def _CalcX_BC(self, context, output):
        output.set_value(self._X_BC_in.Eval(context) if self._replay is None else self._X_BC)


class SimulatedKeypoints(LeafSystem):
    """The simulated joint detector (a sensor model): true joint centres p_BJ, projected.

    .. pydrake_system::

        name: SimulatedKeypoints
        input_ports:
        - X_BC
        output_ports:
        - joints

    ``p_BJ``: name -> (3,) joint centres in the base (the patient is welded, so constant).
    """

    def __init__(self, p_BJ: dict, intrinsics: CameraIntrinsics, *,
                 config: SimulatedKeypointConfig | None = None, seed: int = 0, fps: float = 30.0):
        super().__init__()
        self._p_BJ = {n: np.asarray(p_BJ[n], dtype=np.float64) for n in JOINT_NAMES}
        self._detector = SimulatedKeypointDetector(intrinsics, config)
        self._seed, self._fps = seed, fps
        self._X_BC_in = self.DeclareAbstractInputPort("X_BC", AbstractValue.Make(RigidTransform()))
        self._joints_out = self.DeclareAbstractOutputPort(
            "joints", lambda: AbstractValue.Make(JointKeypoints({}, {})), self._CalcJoints)

    def _CalcJoints(self, context, output):
        X_CB = self._X_BC_in.Eval(context).inverse()
        p_CJ = {n: X_CB @ p for n, p in self._p_BJ.items()}
        frame = int(np.floor(context.get_time() * self._fps + 1e-9))
        output.set_value(self._detector.Detect(p_CJ, np.random.default_rng([self._seed, frame])))


@dataclasses.dataclass
class ArmTarget:
    """What the registration consumes: per-segment clouds (camera and base frames, normals) and
    the 3D joints in the base B (metres), plus the masks for display."""

    forearm: SegmentCloud
    upperarm: SegmentCloud
    joints_B: dict
    forearm_mask: np.ndarray
    upperarm_mask: np.ndarray


def ExtractTarget(depth_m, intrinsics, joints_px, X_BC, *,
                  extraction: ArmExtractionConfig | None = None,
                  cloud: CloudConfig | None = None) -> ArmTarget:
    """The whole stage on one frame: masks, clouds in C and B, joints in B. The frame is cleaned
    once here and handed on as clean."""
    depth_m = CleanDepth(depth_m)
    result = ExtractArm(depth_m, intrinsics, joints_px, extraction, clean=False)
    fore = MaskCloud(depth_m, intrinsics, result.forearm_mask, cloud, X_BC, clean=False)
    upper = MaskCloud(depth_m, intrinsics, result.upperarm_mask, cloud, X_BC, clean=False)
    joints_C = JointPositions(depth_m, intrinsics, joints_px, result, clean=False)
    joints_B = {n: X_BC @ p for n, p in joints_C.items()}
    return ArmTarget(forearm=fore, upperarm=upper, joints_B=joints_B,
                     forearm_mask=result.forearm_mask, upperarm_mask=result.upperarm_mask)


class ArmPerception(LeafSystem):
    """Depth + joint keypoints -> the registration's target cloud and 3D joints.

    .. pydrake_system::

        name: ArmPerception
        input_ports:
        - depth_image
        - joints
        - X_BC
        output_ports:
        - target
        - target_cloud
        - target_normals
        - target_joints

    ``joints`` carries :class:`JointKeypoints` (from any detector). ``target``: the whole
    :class:`ArmTarget`; ``target_cloud`` / ``target_normals``: (N, 3) forearm then upper-arm points
    and their outward (camera-facing) unit normals in the base B, metres, as the registration's
    ``target_cloud`` input takes them; ``target_joints``: dict shoulder/elbow/wrist -> (3,) in B.
    The extraction runs once per input change (a cache entry shared by the outputs). Bad frames
    (no arm, missing joints) raise DrakeUsError on evaluation.
    """

    def __init__(self, intrinsics: CameraIntrinsics, *,
                 extraction: ArmExtractionConfig | None = None,
                 cloud: CloudConfig | None = None, min_confidence: float = 0.1):
        super().__init__()
        self._intrinsics = intrinsics
        self._extraction = extraction or ArmExtractionConfig()
        self._cloud = cloud or CloudConfig()
        self._min_confidence = min_confidence
        W, H = intrinsics.width, intrinsics.height
        self._depth_in = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(W, H)))
        self._joints_in = self.DeclareAbstractInputPort(
            "joints", AbstractValue.Make(JointKeypoints({}, {})))
        self._X_BC_in = self.DeclareAbstractInputPort("X_BC", AbstractValue.Make(RigidTransform()))
        self._target_cache = self.DeclareCacheEntry(
            description="arm target",
            value_producer=ValueProducer(allocate=lambda: AbstractValue.Make(None),
                                         calc=self._CalcTargetCache),
            prerequisites_of_calc={self.all_input_ports_ticket()})
        ticket = {self._target_cache.ticket()}
        self._target_out = self.DeclareAbstractOutputPort(
            "target", lambda: AbstractValue.Make(None), self._CalcTarget,
            prerequisites_of_calc=ticket)
        self._cloud_out = self.DeclareAbstractOutputPort(
            "target_cloud", lambda: AbstractValue.Make(np.zeros((0, 3))), self._CalcCloud,
            prerequisites_of_calc=ticket)
        self._normals_out = self.DeclareAbstractOutputPort(
            "target_normals", lambda: AbstractValue.Make(np.zeros((0, 3))), self._CalcNormals,
            prerequisites_of_calc=ticket)
        self._joints_out = self.DeclareAbstractOutputPort(
            "target_joints", lambda: AbstractValue.Make(dict()), self._CalcJoints,
            prerequisites_of_calc=ticket)

    def _CalcTargetCache(self, context, value):
        depth = _DepthArray(self._depth_in.Eval(context))
        joints = self._joints_in.Eval(context).Require(self._min_confidence)
        value.set_value(ExtractTarget(depth, self._intrinsics, joints,
                                      self._X_BC_in.Eval(context),
                                      extraction=self._extraction, cloud=self._cloud))

    def _Target(self, context) -> ArmTarget:
        return self._target_cache.Eval(context)

    def _CalcTarget(self, context, output):
        output.set_value(self._Target(context))

    def _CalcCloud(self, context, output):
        t = self._Target(context)
        output.set_value(np.concatenate([t.forearm.p_B, t.upperarm.p_B]))

    def _CalcNormals(self, context, output):
        t = self._Target(context)
        output.set_value(np.concatenate([t.forearm.n_B, t.upperarm.n_B]))

    def _CalcJoints(self, context, output):
        output.set_value(dict(self._Target(context).joints_B))


@dataclasses.dataclass
class _MotionState:
    """PatientMotionMonitor's abstract state; never changed once made (a new one per update),
    so Drake's per-update copies share it."""

    ref_depth: np.ndarray | None = None
    arm_mask: np.ndarray | None = None
    verdict: MotionVerdict = dataclasses.field(default_factory=MotionVerdict)
    # Why no reference was taken (the frame the plan failed on); "" while none was tried.
    no_reference: str = ""

    def __deepcopy__(self, memo):
        return self


class PatientMotionMonitor(LeafSystem):
    """Watches the camera for the patient's arm leaving the place it was planned on.

    .. pydrake_system::

        name: PatientMotionMonitor
        input_ports:
        - depth_image
        - target
        - phase
        output_ports:
        - moved

    ``depth_image``: the camera's depth (CameraSource's); ``target``: ArmPerception's ``target``
    (its masks), read once, at ``look_time_s`` together with the frame it was made from (the
    plan's frame); ``phase``: the trajectory source's. While the phase is one of
    ``watched_phases`` (the robot near the patient: approach, descend, scan) the frame is
    compared every ``config.period_s`` with the reference (drake_us.perception.motion);
    ``moved`` (1,) becomes 1 for good once the arm moved (wire it to the trajectory source's
    ``stop``). Other phases read no frame, so the camera renders nothing then.
    """

    def __init__(self, intrinsics: CameraIntrinsics, look_time_s: float, watched_phases,
                 config: MotionMonitorConfig | None = None):
        super().__init__()
        self._config = config or MotionMonitorConfig()
        self._watched = {int(p) for p in watched_phases}
        W, H = intrinsics.width, intrinsics.height
        self._depth_in = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(W, H)))
        self._target_in = self.DeclareAbstractInputPort("target", AbstractValue.Make(None))
        self._phase_in = self.DeclareVectorInputPort("phase", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_MotionState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.period_s, float(look_time_s), self._Update)
        self.DeclareVectorOutputPort(
            "moved", 1, lambda c, o: o.SetAtIndex(0, 1.0 if self.Held(c).verdict.moved else 0.0),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def Held(self, context) -> _MotionState:
        return context.get_abstract_state(self._state).get_value()

    def _Update(self, context, state):
        held = self.Held(context)
        if not self._config.enabled or held.verdict.moved:
            return EventStatus.DidNothing()
        if held.ref_depth is None:
            if int(self._phase_in.Eval(context)[0]) in self._watched:
                # Moving without a reference (none was ever seen): nothing to compare with.
                return EventStatus.DidNothing()
            try:
                target = self._target_in.Eval(context)
                new = _MotionState(ref_depth=_DepthArray(self._depth_in.Eval(context)),
                                   arm_mask=target.forearm_mask | target.upperarm_mask)
            except DrakeUsError as e:
                # No arm (yet: on hardware the first camera frame may come late): tried again at
                # the next check; without an arm the registration fails too and nothing moves.
                if held.no_reference:
                    return EventStatus.DidNothing()
                new = _MotionState(no_reference=str(e) or "no arm in the frame")
        elif int(self._phase_in.Eval(context)[0]) in self._watched:
            change = CompareArmSurface(held.ref_depth, held.arm_mask,
                                       _DepthArray(self._depth_in.Eval(context)), self._config)
            verdict = UpdateVerdict(held.verdict, change, context.get_time(), self._config)
            if verdict.moved:
                _log.warning("%s", verdict.message)
            new = dataclasses.replace(held, verdict=verdict)
        else:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()

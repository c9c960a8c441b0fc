"""RegistrationSystem: the Drake shell around RegisterArm (register.py)."""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_us.errors import DrakeUsError
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.probe_poses import PosesToRigidTransforms
from drake_us.registration.register import ArmCloud, PrepareSourceAndPath, RegisterArm

_log = logging.getLogger(__name__)


@dc.dataclass
class RegistrationState:
    """What the system holds between requests (its abstract state)."""

    request: float = 0.0  # the request counter the current result answers
    poses: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 7)))  # (K, 7) X_BP
    converged: bool = False
    message: str = "no request yet"
    # (K',) the source path rows the poses belong to (the rest clipped at the arm's ends).
    kept: np.ndarray = dc.field(default_factory=lambda: np.zeros(0, int))

    def __deepcopy__(self, memo):
        # Never changed once made (each request stores a new one); Drake copies abstract state
        # at every (here per-step) unrestricted update.
        return self


class RegistrationSystem(LeafSystem):
    """Registers the atlas onto the patient's cloud once per request; outputs the probe path.

    .. pydrake_system::

        name: RegistrationSystem
        input_ports:
        - target_cloud
        - target_joints
        - target_normals (optional)
        - request
        output_ports:
        - probe_path
        - probe_path_array
        - converged

    ``target_cloud``: abstract, an (N, 3) numpy array or an ``open3d.geometry.PointCloud`` of the
    arm in the robot base B (camera points already mapped by X_BC), metres. ``target_joints``:
    abstract dict shoulder/elbow/wrist -> (3,) in B. ``request``: vector (1,), a counter; whenever
    its value differs from the one the held result answers, the registration runs in an
    unrestricted update (between control ticks, never in an output callback; the request is
    checked at every step, or every ``poll_period_s`` when positive) and the result is stored in
    abstract state. ``probe_path``: abstract ``list[RigidTransform]`` X_BP along the scan;
    ``probe_path_array``: abstract (K, 7) ``x, y, z, qw, qx, qy, qz``; ``converged``: vector (1,),
    1 when the held result converged (an empty path otherwise). Bad input does not stop the
    simulation: the path becomes empty and ``converged`` 0, with the reason logged.
    """

    def __init__(self, source: ArmCloud, path_S: np.ndarray,
                 config: RegistrationConfig | None = None, *, poll_period_s: float = 0.0):
        super().__init__()
        self._source = source
        self._path_S = np.asarray(path_S, float)
        self._config = config or RegistrationConfig()
        try:
            # The source's half of the work (its deformation graph) is done now, at build time,
            # so that the scan's registration step does only the patient's half.
            PrepareSourceAndPath(self._source, self._path_S, self._config)
        except DrakeUsError:
            pass  # the same error is the registration's answer when it is requested
        self._cloud_port = self.DeclareAbstractInputPort("target_cloud",
                                                         AbstractValue.Make(np.zeros((0, 3))))
        self._joints_port = self.DeclareAbstractInputPort("target_joints",
                                                          AbstractValue.Make(dict()))
        # The cloud's outward unit normals (N, 3) in B, as the perception's port of that name
        # gives them; unconnected, the registration estimates its own.
        self._normals_port = self.DeclareAbstractInputPort("target_normals",
                                                           AbstractValue.Make(np.zeros((0, 3))))
        self._request_port = self.DeclareVectorInputPort("request", 1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(RegistrationState()))
        if poll_period_s > 0:
            # Checked every poll period: a per-step event would cost every 1 kHz control step a
            # Python call and a state copy for a request that comes once.
            self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._MaybeRegister)
        else:
            self.DeclarePerStepUnrestrictedUpdateEvent(self._MaybeRegister)
        self._path_port = self.DeclareAbstractOutputPort(
            "probe_path", lambda: AbstractValue.Make(list()), self._CalcProbePath,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self._array_port = self.DeclareAbstractOutputPort(
            "probe_path_array", lambda: AbstractValue.Make(np.zeros((0, 7))),
            self._CalcProbePathArray,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self._converged_port = self.DeclareVectorOutputPort(
            "converged", 1, self._CalcConverged,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})

    def _MaybeRegister(self, context, state):
        held = context.get_abstract_state(self._state_index).get_value()
        if not self._request_port.HasValue(context):
            return EventStatus.DidNothing()
        request = float(self._request_port.Eval(context)[0])
        if request == held.request:
            return EventStatus.DidNothing()
        new = RegistrationState(request=request)
        try:
            cloud = self._cloud_port.Eval(context)
            if hasattr(cloud, "points"):
                cloud = np.asarray(cloud.points)
            joints = self._joints_port.Eval(context)
            normals = None
            if self._normals_port.HasValue(context):
                normals = np.asarray(self._normals_port.Eval(context), float)
            result = RegisterArm(self._source, ArmCloud(np.asarray(cloud, float), joints, normals),
                                 self._path_S, self._config)
            new.converged = bool(result.converged)
            new.message = result.message
            if result.converged:
                new.poses = result.poses_T
                new.kept = (np.asarray(result.kept) if result.kept is not None
                            else np.arange(len(result.poses_T)))
        except DrakeUsError as e:
            new.message = str(e)
        if not new.converged:
            _log.warning("registration request %g failed: %s", request, new.message)
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    @property
    def path_S(self) -> np.ndarray:
        """(K, 3) the source's path (frame of the source cloud), metres."""
        return self._path_S

    def Held(self, context) -> RegistrationState:
        """The held result (converged, message, poses) in this system's ``context``."""
        return context.get_abstract_state(self._state_index).get_value()

    def _Held(self, context) -> RegistrationState:
        return context.get_abstract_state(self._state_index).get_value()

    def _CalcProbePath(self, context, output):
        output.set_value(PosesToRigidTransforms(self._Held(context).poses))

    def _CalcProbePathArray(self, context, output):
        output.set_value(self._Held(context).poses.copy())

    def _CalcConverged(self, context, output):
        output.SetAtIndex(0, 1.0 if self._Held(context).converged else 0.0)

"""Probe-pose path -> continuous joint path with Drake's InverseKinematics.

Every pose is solved with the previous solution as the initial guess and as the centre of a
quadratic cost, so consecutive solutions stay on one branch (no elbow or wrist flips); the first
pose is seeded from the home posture. Redundancy (the iiwa's 7th DoF, the elbow's swivel) is
resolved by that cost: the first pose keeps the elbow near the home posture (a weak pull), every
later one where the previous sample put it. Joint limits are tightened by a margin, and the arm's
links (not the probe, which must touch) are kept a minimum distance from the table and the
patient. The free-space moves between home and the path are straight lines in joint space;
:meth:`PathIk.MoveClearance` checks them densely, probe included.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder

from drake_us.robot.model import IIWA_JOINT_NAMES
from drake_us.errors import DrakeUsError
from drake_us.planning.path import DensifyPath, ValidatePath
from drake_us.station import AddStationModels


class UnreachablePoseError(DrakeUsError):
    """A pose no joint configuration reaches (``p_W``: where, m)."""

    def __init__(self, message: str, p_W: np.ndarray):
        super().__init__(message)
        self.p_W = np.asarray(p_W, dtype=float)


@dataclasses.dataclass
class IkConfig:
    """Tolerances and margins of the path IK."""

    # Probe-tip position tolerance, m.
    position_tolerance_m: float = 2e-5
    # Probe orientation tolerance, rad.
    orientation_tolerance_rad: float = 2e-4
    # Distance kept from every joint limit, rad.
    joint_margin_rad: float = 0.087
    # Minimum distance of the arm's links from the table and the patient, m.
    min_clearance_m: float = 0.01
    # Free-space moves (home -> approach, lift-off -> home), checked at joint steps of at most
    # move_check_step_rad: every arm link and the probe keep this far from the table and the
    # patient, m. (The IK poses at their ends already keep min_clearance_m for the links.)
    move_clearance_m: float = 0.005
    move_check_step_rad: float = 0.02
    # Largest joint change between consecutive path samples, rad; more means a branch flip.
    max_joint_step_rad: float = 0.25
    # Weight of the pull toward the home posture relative to the pull toward the seed, for a
    # pose solved on its own (the first pose of a path). Along a path only the previous sample
    # pulls: a pull toward a distant home can move the optimum onto another branch (a wrist
    # flip between two samples 2 mm apart was seen with it).
    home_weight: float = 0.05


class PathIk:
    """An IK problem factory over an arm + probe + table + patient plant with collision geometry."""

    def __init__(self, scenario, config: IkConfig | None = None):
        self.config = config or IkConfig()
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        instances = AddStationModels(scenario, plant, with_scene=True, lift_joint=False)
        iiwa, probe = instances["iiwa"], instances["probe"]
        table, patient = instances["table"], instances["patient"]
        tip = plant.GetFrameByName(scenario.probe.tip_frame, probe)
        plant.Finalize()

        def _Geoms(*instances):
            bodies = [plant.get_body(b) for i in instances for b in plant.GetBodyIndices(i)]
            return plant.CollectRegisteredGeometries(bodies)

        base = plant.CollectRegisteredGeometries(
            [plant.GetBodyByName("iiwa_link_0", iiwa), plant.GetBodyByName("iiwa_link_1", iiwa)])
        manager = scene_graph.collision_filter_manager()
        # The probe touches the patient by design and is bolted to the wrist; the base stands on
        # the table; the patient lies on it. Only arm-vs-scene distances are constrained.
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(_Geoms(probe, patient, table)))
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(_Geoms(probe), _Geoms(iiwa)))
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(base, _Geoms(table)))
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(_Geoms(iiwa)))
        self._diagram = builder.Build()
        self._scene_graph = scene_graph
        # A second context for the free-space moves, where the probe counts too: away from the
        # path it must not touch the patient or the table either.
        self._move_context = self._diagram.CreateDefaultContext()
        scene_graph.collision_filter_manager(
            scene_graph.GetMyMutableContextFromRoot(self._move_context)).Apply(
                CollisionFilterDeclaration().AllowBetween(_Geoms(probe), _Geoms(patient, table)))
        self._plant = plant
        self._tip = tip
        self._iiwa = iiwa
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = plant.GetMyMutableContextFromRoot(self._context)
        joints = [plant.GetJointByName(n, iiwa) for n in IIWA_JOINT_NAMES]
        m = self.config.joint_margin_rad
        self.lower = np.array([j.position_lower_limits()[0] for j in joints]) + m
        self.upper = np.array([j.position_upper_limits()[0] for j in joints]) - m
        self.home = np.asarray(scenario.home_position_rad, dtype=float)

    def Solve(self, X_WP: RigidTransform, q_seed: np.ndarray, *, with_collision: bool = True,
              home_weight: float | None = None) -> np.ndarray | None:
        """One pose; returns (7,) joint angles or None if no solution was found.

        ``home_weight`` overrides the config's pull toward the home posture (0 = none).
        """
        c = self.config
        home_weight = c.home_weight if home_weight is None else home_weight
        ik = InverseKinematics(self._plant, self._plant_context, with_joint_limits=False)
        q = ik.q()
        prog = ik.get_mutable_prog()
        tol = c.position_tolerance_m
        ik.AddPositionConstraint(self._tip, np.zeros(3), self._plant.world_frame(),
                                 X_WP.translation() - tol, X_WP.translation() + tol)
        ik.AddOrientationConstraint(self._plant.world_frame(), X_WP.rotation(), self._tip,
                                    RigidTransform().rotation(), c.orientation_tolerance_rad)
        prog.AddBoundingBoxConstraint(self.lower, self.upper, q)
        if with_collision and c.min_clearance_m > 0:
            ik.AddMinimumDistanceLowerBoundConstraint(c.min_clearance_m)
        prog.AddQuadraticErrorCost(np.eye(7), q_seed, q)
        if home_weight > 0:
            prog.AddQuadraticErrorCost(home_weight * np.eye(7), self.home, q)
        prog.SetInitialGuess(q, np.clip(q_seed, self.lower, self.upper))
        result = Solve(prog)
        if not result.is_success():
            return None
        return result.GetSolution(q)

    def SolvePath(self, poses: list[RigidTransform], q_start: np.ndarray | None = None
                  ) -> np.ndarray:
        """(N,) poses -> (N, 7) continuous joint path; DrakeUsError if any pose is unreachable."""
        ValidatePath(poses)
        q_prev = self.home if q_start is None else np.asarray(q_start, dtype=float)
        out = []
        for i, X in enumerate(poses):
            q = self.Solve(X, q_prev, home_weight=None if i == 0 and q_start is None else 0.0)
            if q is None:
                p = X.translation()
                raise UnreachablePoseError(
                    f"probe pose {i} of the path (at {p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f} m) is "
                    "unreachable within the joint margins without touching the table or patient", p)
            if out and np.max(np.abs(q - out[-1])) > self.config.max_joint_step_rad:
                # Seeded at the previous sample 2 mm back, the solver can still land on another
                # branch far from the seed (V3 at 160 deg: wrist joint 5 by 1.85 rad, with or
                # without the clearance constraint) where a continuous solution exists; walking
                # there in smaller steps stays on the branch.
                q = self._Bridge(poses[i - 1], X, out[-1])
                if q is None:
                    raise DrakeUsError(
                        f"the joint path would jump (elbow/wrist flip) between poses {i - 1} and {i};"
                        " densify the path or move it into the workspace")
            out.append(q)
            q_prev = q
        return np.array(out)

    def _Bridge(self, X_from: RigidTransform, X_to: RigidTransform, q_from: np.ndarray,
                substeps=(4, 8)) -> np.ndarray | None:
        """Joint angles at X_to reached from q_from (at X_from) through intermediate poses, each
        step within ``max_joint_step_rad``, or None when no subdivision in ``substeps`` does it."""
        d = np.linalg.norm(X_to.translation() - X_from.translation())
        if d == 0:
            return None  # the path's samples are spaced by length; nothing to split
        for n in substeps:
            between = DensifyPath([X_from, X_to], d / n)
            q = q_from
            for X in between[1:]:
                q_next = self.Solve(X, q, home_weight=0.0)
                if q_next is None or np.max(np.abs(q_next - q)) > self.config.max_joint_step_rad:
                    break
                q = q_next
            else:
                return q
        return None

    def MoveClearance(self, q_path: np.ndarray) -> tuple[float, np.ndarray]:
        """Smallest distance (m) between the arm + probe and the table + patient along the
        joint-space polyline ``q_path`` (N, 7), checked at joint steps of at most
        ``config.move_check_step_rad``, and the configuration where it occurs. Negative =
        penetration. Distances beyond ``config.move_clearance_m`` read as that value."""
        q_path = np.asarray(q_path, dtype=float)
        limit = self.config.move_clearance_m
        plant_context = self._plant.GetMyMutableContextFromRoot(self._move_context)
        sg_context = self._scene_graph.GetMyContextFromRoot(self._move_context)
        query_port = self._scene_graph.get_query_output_port()
        worst, q_worst = limit, q_path[0]
        for q0, q1 in zip(q_path[:-1], q_path[1:]):
            n = max(int(np.ceil(np.max(np.abs(q1 - q0)) / self.config.move_check_step_rad)), 1)
            for s in np.linspace(0.0, 1.0, n + 1):
                q = q0 + s * (q1 - q0)
                self._plant.SetPositions(plant_context, self._iiwa, q)
                pairs = query_port.Eval(sg_context).ComputeSignedDistancePairwiseClosestPoints(
                    limit)
                d = min((p.distance for p in pairs), default=limit)
                if d < worst:
                    worst, q_worst = d, q
        return worst, q_worst

    def TipPoses(self, q_path: np.ndarray) -> list[RigidTransform]:
        """(N, 7) -> N probe-tip poses X_WP."""
        out = []
        for q in q_path:
            self._plant.SetPositions(self._plant_context, self._iiwa, q)
            out.append(self._plant.CalcRelativeTransform(
                self._plant_context, self._plant.world_frame(), self._tip))
        return out

    def TipPositions(self, q_path: np.ndarray) -> np.ndarray:
        """(N, 7) -> (N, 3) probe-tip positions in W."""
        return np.array([X.translation() for X in self.TipPoses(q_path)])

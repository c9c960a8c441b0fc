"""Every parameter of the registration stage, as dataclasses loadable from YAML.

``LoadRegistrationConfig(path)`` reads a YAML file through ``pydrake.common.yaml.yaml_load_typed``;
keys that are left out keep the defaults documented here. Lengths are metres unless a field says it
is a multiple of the mean edge length of the source's k-nearest-neighbour graph.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses as dc
from pathlib import Path

from drake_us.errors import DrakeUsError


@dc.dataclass
class InputConfig:
    """Checks on the clouds and joints, and the source sub-sampling."""

    # Fewest finite points a cloud must keep after NaN removal.
    min_points: int = 100
    # A joint farther than this from every point of its cloud is refused (a detection far off).
    max_joint_distance_m: float = 0.10
    # Path points farther than this (m) from the source's camera-facing surface are refused (a
    # path in another frame, or on the far side of the arm).
    max_path_distance_m: float = 0.02
    # Voxel size (m) the source is reduced to before the deformation graph is built; the source's
    # mean kNN edge length is then about this, which fixes the node radius (see NonRigidConfig).
    # 4 mm (was 3): a third fewer graph vertices; with node_radius_factor 3.75 the node radius
    # stays about 15 mm, and the volunteer benchmark's errors do not grow (issue 14).
    source_voxel_m: float = 0.004
    # Voxel size (m) the target is reduced to for nearest-point queries; 0 keeps every point.
    target_voxel_m: float = 0.0015
    # Direction in the source frame that faced the camera when the source was imaged. For the
    # atlas this is frame A's +z (the arm lies palm up on the table, camera above). It only picks
    # the source's camera-facing half; the roll of either arm about its axis comes from its
    # surface (PCA axes, signed by the side that bulges towards the camera).
    source_up: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Source points whose outward normal makes more than this angle (deg) with ``source_up`` are
    # dropped: the target is one-sided (what the camera sees), so the source is made one-sided too.
    source_visible_max_angle_deg: float = 90.0


@dc.dataclass
class AlignmentConfig:
    """Initial alignment per segment (upper arm, forearm), after the paper's Sec. IV-C.1."""

    # Scale the source along its PCA axes by the ratio of the target's and source's bounding-box
    # extents in those axes (the paper's patient-size compensation).
    scale_by_bounding_box: bool = True
    # Scale the cross-section's thin (camera-facing) axis like its wide axis instead of by its own
    # extent: a one-sided view's depth depends on where the camera stands, not on the arm's
    # thickness, so that extent would mis-scale a target seen from another viewpoint.
    thin_axis_like_wide_axis: bool = True
    # Across the elbow the two segment maps are blended (linear blend skinning) over this distance
    # on either side of the elbow's bisector plane, so the initial source bends smoothly instead
    # of tearing open on the outer side and overlapping on the inner side; 0 = hard split.
    elbow_blend_m: float = 0.04
    # With a straight source, the elbow is bent along a circular fillet of this radius tangent
    # to both segment axes instead (soft tissue rounds the flexed elbow; about the forearm's
    # thickness); 0 = blend skinning only.
    elbow_bend_radius_m: float = 0.06
    # After the landmark overlay each segment is slid along its axis by up to this much (m) to fit
    # the bent elbow to the surface (the detected elbow is off by about a centimetre along the
    # arm, which a smooth deformation cannot tell from sliding); 0 disables.
    # Off by default: with the joints placed from the cloud (place_joints_from_surface) the slide
    # only trades the path's place along the arm for the elbow region's fit (pointwise error up
    # to twice as large on the volunteer benchmark).
    elbow_search_m: float = 0.0
    # ... scoring the source surface within this distance (m) of the elbow ...
    elbow_search_region_m: float = 0.10
    # ... and only where the segments bend by at least this angle (deg); on a nearly straight arm
    # the slide is not observable (and matters little).
    elbow_search_min_bend_deg: float = 30.0
    # Bounding-box extents are taken between these percentiles of the projected points (robust to
    # noise and stray points); 0/100 would be the plain bounding box.
    extent_percentile: float = 1.0
    # Segment axes (PCA), centroids and cross-section extents ignore points closer than this (m)
    # to the elbow along the segment's axis (a perpendicular cut), where a bent arm and the
    # straight atlas differ most.
    elbow_exclusion_m: float = 0.06
    # ... and are computed on a voxel grid of this size (m), so that how densely either cloud is
    # sampled where does not tilt the axes.
    axes_voxel_m: float = 0.005
    # Place each segment across its axis by overlaying the centroids of the (one-sided) source and
    # target segment surfaces, and along it by the landmarks; False = landmarks only (the paper).
    centre_across_from_surface: bool = True
    # Along each segment, scale by the ratio of the joints' distances (after placing the
    # target's joints from the cloud's evidence, below) instead of by the clouds' extents (which
    # depend on where the view or the extraction cut the arm).
    along_axis_from_joints: bool = True
    # Place the target's joints along the arm from the cloud before the alignment: the elbow
    # where the segments' surface axes cross, wrist and shoulder from the visible surface's ends
    # (alignment.PlaceJointsFromSurface), each fused with the detected joint by these
    # uncertainties (m, one sigma): the detected joints ...
    place_joints_from_surface: bool = True
    joint_detection_sigma_m: float = 0.010
    # ... the axis lines' offset (the elbow's along-axis sigma is this over sin(bend); below
    # joint_min_bend_deg the detected elbow stays) ...
    joint_line_sigma_m: float = 0.0015
    joint_min_bend_deg: float = 8.0
    # ... and a crossing farther than this (m) along either axis from the detected elbow is a bad
    # fit (a short or cut segment), not the elbow: four sigmas of the detected joints (the
    # medial-axis detector's elbow is off by up to 27 mm on arms bent by 20 deg, whose crossing
    # is still good to a few millimetres) ...
    joint_bend_gate_m: float = 0.04
    # ... and a round whose crossing moves farther than this (m) from the last round's (the
    # cores re-cut at the elbow found) ran off: the last round's elbow stays ...
    joint_round_gate_m: float = 0.01
    # Without a bend to read, the elbow is fused along the shoulder -> wrist line with the atlas's
    # proportion of that length (sigma joint_ratio_sigma_m); a detected elbow on an arm bent by
    # less than joint_min_bend_deg counts with joint_straight_elbow_sigma_m (a detector finds no
    # bend there either) ...
    joint_ratio_sigma_m: float = 0.015
    joint_straight_elbow_sigma_m: float = 0.05
    # ... a visible end (the atlas's skin reaches as far past its joints as the target's) ...
    joint_end_sigma_m: float = 0.003
    # ... and an end that would move its joint by more than this is a cut, not the arm's end (the
    # medial-axis detector's shoulder lies up to about 6 cm inside the arm's end).
    joint_end_gate_m: float = 0.08
    # Clamp of each per-axis scale factor (a factor outside it means bad joints or a bad cloud).
    min_scale: float = 0.6
    max_scale: float = 1.6
    # Rigid ICP iterations per segment after the landmark overlay (0 = the paper's landmark
    # overlay only). Detected joints are off by about a centimetre; a few point-to-plane
    # iterations put the segment on the surface before the non-rigid stage.
    icp_iterations: int = 0
    # Correspondences farther than this (m) are ignored by that ICP.
    icp_max_distance_m: float = 0.03


@dc.dataclass
class NonRigidConfig:
    """Robust non-rigid registration after Yao et al., CVPR 2020 (Fast_RNRR)."""

    # The alignment term uses one source point per cell of this size (m); 0 = every point. The
    # deformation graph is still built on every point.
    data_voxel_m: float = 0.0045
    # Neighbours per point in the source's kNN graph, on which geodesic distances are taken.
    knn: int = 8
    # Node sampling radius R = node_radius_factor x mean kNN edge length. Fast_RNRR's default is 5
    # (with a 3 mm source voxel, R ~ 17 mm); 3.75 on the 4 mm voxel keeps R about 15 mm at a
    # third fewer vertices; the paper's arm code used 20 (about 26 mm, ~42 nodes on the
    # forearm).
    node_radius_factor: float = 3.75
    # A point is influenced by every node within weight_radius_factor x R (geodesic), with weight
    # (1 - (d / (weight_radius_factor R))^2)^3, normalised per point.
    weight_radius_factor: float = 2.0
    # Weight of the smoothness term L_reg (between neighbouring nodes), per unit of the normalised
    # alignment term.
    alpha_reg: float = 10.0
    # Weight of the rigidity term L_rot (distance of each node's affine part from SO(3)).
    alpha_rot: float = 1.0
    # Initial Welsch parameter nu = nu_init_factor x the nu_init_percentile-th percentile of the
    # initial closest-point distances, never below the floor. Fast_RNRR uses the median (50); the
    # elbow of a straight atlas bent by two segment maps is off by a centimetre over a small part
    # of the arm, which the median does not see.
    nu_init_factor: float = 3.0
    nu_init_percentile: float = 50.0
    # Welsch nu floor = nu_min_factor x mean kNN edge length (Fast_RNRR: one half).
    nu_min_factor: float = 0.5
    # nu is multiplied by this after each round (Fast_RNRR halves it).
    nu_decay: float = 0.5
    # At most this many rounds of nu.
    max_rounds: int = 8
    # L-BFGS iterations per round, at most.
    max_iterations: int = 25
    # L-BFGS memory (Fast_RNRR: 5).
    lbfgs_memory: int = 5
    # Backtracking line search: at most this many halvings before the step is refused.
    max_line_search: int = 12
    # Armijo sufficient-decrease constant.
    armijo_c: float = 1e-4
    # A round stops when no deformed source point moved more than this (m) in one iteration.
    point_tolerance_m: float = 2e-5
    # Correspondences farther than prune_factor x nu, or than prune_max_m, are dropped.
    prune_factor: float = 3.0
    prune_max_m: float = 0.03
    # Correspondences whose target normal makes more than this angle (deg) with the deformed
    # source normal are dropped (0 or >= 180 disables).
    prune_normal_angle_deg: float = 60.0
    # The registration is reported as not converged if, at the end, fewer than this fraction of
    # the source points have a target point within 2 nu_min + 2 mm.
    min_inlier_fraction: float = 0.5


@dc.dataclass
class ProbePoseConfig:
    """Trajectory transfer onto the target surface and probe orientation."""

    # Target points used for the local plane a transferred point is snapped to.
    snap_neighbours: int = 30
    # Path points that land within this distance (m) of the end of the target's visible arm
    # surface, or past it, are clipped (the probe needs skin under its footprint); the result's
    # message says how many.
    clip_margin_m: float = 0.003
    # Gaussian smoothing (m of arc length, one sigma) of normals and scan directions along the path.
    smoothing_sigma_m: float = 0.010
    # The paper's path starts this fraction of the upper arm from the shoulder and runs across the
    # elbow to the wrist; used when the path is taken from the atlas's vessel trajectory.
    upper_arm_start_fraction: float = 1.0 / 3.0


@dc.dataclass
class RegistrationConfig:
    """All registration parameters; see the nested dataclasses."""

    input: InputConfig = dc.field(default_factory=InputConfig)
    alignment: AlignmentConfig = dc.field(default_factory=AlignmentConfig)
    nonrigid: NonRigidConfig = dc.field(default_factory=NonRigidConfig)
    probe: ProbePoseConfig = dc.field(default_factory=ProbePoseConfig)


def LoadRegistrationConfig(path: "str | Path | None" = None) -> RegistrationConfig:
    """Reads a RegistrationConfig from YAML (omitted keys keep their defaults); None -> defaults."""
    if path is None:
        return RegistrationConfig()
    from pydrake.common.yaml import yaml_load_typed

    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"registration config {path} does not exist.")
    try:
        return yaml_load_typed(schema=RegistrationConfig, filename=str(path))
    except Exception as e:  # yaml_load_typed raises RuntimeError/TypeError with a long message
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DrakeUsError(f"registration config {path} is invalid: {first}") from None

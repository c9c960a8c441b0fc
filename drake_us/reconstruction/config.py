"""Every parameter of the reconstruction stage, as a dataclass loadable from YAML.

``LoadReconstructionConfig(path)`` reads a YAML file through ``pydrake.common.yaml.yaml_load_typed``;
keys that are left out keep the defaults documented here. Example::

    voxel_size_m: 0.0001
    latency_s: 0.033
    subsegment_length_m: 0.005
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses as dc
import math
from pathlib import Path

from drake_us.errors import DrakeUsError


@dc.dataclass
class ReconstructionConfig:
    """Compounding, vessel geometry and comparison settings (SI units)."""

    # Edge of the lumen voxel grid the masks are compounded into, m (the geometry's resolution).
    voxel_size_m: float = 0.1e-3
    # Edge of the intensity volume's voxels (volume.nii.gz), m. Coarser than the lumen grid: the
    # whole sweep at 0.1 mm is ~10^8 voxels (GBs of accumulators on a 2-core machine), while
    # frames lie ~0.33 mm apart and pixels are 0.15 x 0.18 mm, so 0.2 mm loses little to the eye.
    intensity_voxel_size_m: float = 0.2e-3
    # Image-to-pose latency, s: a frame time-stamped t was acquired at t - latency_s, so its pose
    # is the pose track (frames.csv) interpolated at t - latency_s (slerp / lerp). Frames whose
    # corrected time falls outside the track are left out.
    latency_s: float = 0.0
    # Only the pixels within this distance of a frame's mask bounding box are compounded into
    # the lumen grid (the rest of the frame is never near the vessel), m.
    roi_margin_m: float = 1.5e-3
    # Hole (gap) filling, as PLUS does it: an empty voxel takes the mean of the observed voxels
    # in the smallest cube of 3, 5, 7, ... voxels around it that holds any, up to this edge, m.
    # It must exceed the largest distance between neighbouring frames (0.33 mm at 10 mm/s, 30 fps).
    gap_fill_max_m: float = 1.0e-3
    # Iso-level of the compounded mask fraction (0..1) taken as the lumen wall.
    lumen_level: float = 0.5
    # Gaussian smoothing (one sigma, m) of the compounded mask fraction before marching cubes;
    # 0 = none.
    smoothing_sigma_m: float = 0.0
    # Arc length between centerline samples, m.
    centerline_spacing_m: float = 0.2e-3
    # Gaussian smoothing of the centerline along its arc length (one sigma), m.
    centerline_smoothing_m: float = 1.0e-3
    # Rounds of re-centring the centerline on the centroids of its cross-sections.
    centerline_iterations: int = 3
    # Length of the sub-segments the radius is reported over (the paper: 5 mm), m.
    subsegment_length_m: float = 5.0e-3
    # Cut from either end of the measurable stretch before it is split into sub-segments, m.
    end_trim_m: float = 0.5e-3
    # Surface points within this distance of the truth surface count as "within" (report's
    # surface_within_0_4mm), m.
    surface_tolerance_m: float = 0.4e-3
    # Rigid ICP of the surface onto the truth: correspondences farther than this are ignored, m.
    icp_max_distance_m: float = 3.0e-3
    # ... and at most this many iterations.
    icp_iterations: int = 60
    # Write volume.nii.gz (the intensity volume of whole frames).
    write_volume: bool = True
    # Write the two PNG figures.
    write_figures: bool = True

    def Validate(self, where: str = "reconstruction config") -> None:
        positive = ("voxel_size_m", "intensity_voxel_size_m", "roi_margin_m", "gap_fill_max_m",
                    "centerline_spacing_m", "subsegment_length_m", "surface_tolerance_m",
                    "icp_max_distance_m")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise DrakeUsError(f"{where}: {name} must be a positive number, got {value!r}.")
        for name in ("smoothing_sigma_m", "centerline_smoothing_m", "end_trim_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise DrakeUsError(f"{where}: {name} must be >= 0, got {value!r}.")
        if not math.isfinite(self.latency_s):
            raise DrakeUsError(f"{where}: latency_s must be finite, got {self.latency_s!r}.")
        if not 0.0 < self.lumen_level < 1.0:
            raise DrakeUsError(f"{where}: lumen_level must lie in (0, 1), got {self.lumen_level!r}.")
        if self.voxel_size_m > 2e-3 or self.intensity_voxel_size_m > 5e-3:
            raise DrakeUsError(f"{where}: voxel sizes are in metres (voxel_size_m <= 0.002, "
                               f"intensity_voxel_size_m <= 0.005), got {self.voxel_size_m!r} and "
                               f"{self.intensity_voxel_size_m!r}.")
        if self.centerline_iterations < 0 or self.icp_iterations < 0:
            raise DrakeUsError(f"{where}: iteration counts must be >= 0.")


def LoadReconstructionConfig(path: "str | Path | None" = None) -> ReconstructionConfig:
    """Reads a ReconstructionConfig from YAML (omitted keys keep their defaults); None -> defaults."""
    if path is None:
        config = ReconstructionConfig()
    else:
        from pydrake.common.yaml import yaml_load_typed

        path = Path(path)
        if not path.is_file():
            raise DrakeUsError(f"reconstruction config {path} does not exist.")
        try:
            config = yaml_load_typed(schema=ReconstructionConfig, filename=str(path))
        except Exception as e:  # yaml_load_typed raises RuntimeError/TypeError with a long message
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise DrakeUsError(f"reconstruction config {path} is invalid: {first}") from None
    config.Validate(f"reconstruction config {path}" if path is not None else "reconstruction config")
    return config

"""The paper's atlas pipeline, on any label volume (ours or a user's annotated MRI).

From an integer label volume (NIfTI, isotropic voxels, affine in mm), a label map
``{"name": value}`` and the shoulder / elbow / wrist landmarks (metres), it builds:

- the dense skin cloud with outward normals (marching cubes, Taubin-Laplacian smoothing,
  least-squares (MLS) upsampling; ``skin.py``),
- the radial and brachial artery centerlines with the lumen's area-equivalent radius (sub-voxel,
  normal to the centerline) at every point (``centerline.py``),
- the template scan trajectory: the nearest skin point of every centerline point with its normal
  (``trajectory.py``),

and writes the atlas directory (``atlas.py`` documents the layout). ``report.py`` draws it.
"""

from drake_us.atlas.pipeline.atlas import (
    AtlasData,
    AtlasPipelineConfig,
    BuildAtlasFromLabels,
    LoadAtlas,
    LoadAtlasPipelineConfig,
    LoadAtlasInputs,
    SaveAtlas,
)
from drake_us.atlas.pipeline.centerline import (
    AreaEquivalentRadii,
    ExtractCenterline,
    MeasureCrossSectionRadii,
)
from drake_us.atlas.pipeline.io import (
    LANDMARK_NAMES,
    VESSEL_LABEL_NAMES,
    GridFromAffine,
    LoadLabelMap,
    LoadLabelVolume,
    LoadLandmarks,
    SaveLabelVolume,
    VoxelGrid,
)
from drake_us.atlas.pipeline.report import WriteReport
from drake_us.atlas.pipeline.skin import DenseSkinCloud, SkinMeshFromMask
from drake_us.atlas.pipeline.trajectory import NearestSkinPoints

__all__ = [
    "AreaEquivalentRadii",
    "AtlasData", "AtlasPipelineConfig", "BuildAtlasFromLabels", "DenseSkinCloud",
    "ExtractCenterline", "GridFromAffine", "LANDMARK_NAMES", "LoadAtlas", "LoadAtlasInputs", "LoadAtlasPipelineConfig",
    "LoadLabelMap", "LoadLabelVolume", "LoadLandmarks", "MeasureCrossSectionRadii",
    "NearestSkinPoints", "SaveAtlas", "SaveLabelVolume", "SkinMeshFromMask",
    "VESSEL_LABEL_NAMES", "VoxelGrid", "WriteReport",
]

"""The scan's artery offset: the true artery's distance from the image centre, over the frames."""

import numpy as np
from pydrake.math import RigidTransform

from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry, LoadFrameFolder
from drake_us.scan.run import ArteryOffsetFigures


def _Disc(shape, centre_u, radius_px=6):
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    return np.where((u - centre_u) ** 2 + (v - 100) ** 2 <= radius_px ** 2, 255, 0).astype(np.uint8)


def test_offsets_are_measured_from_the_image_centre_in_metres(tmp_path):
    geometry = ImageGeometry(width_px=64, height_px=200, pixel_spacing_m=[0.2e-3, 0.2e-3])
    shape = (200, 64)
    # Centroids at columns 31.5 (the centre: pixel u's centre is at (u + 0.5) sx), 21.5 and
    # 46.5: offsets 0, 2 and 3 mm; a frame without the artery and an unselected far one.
    centres = [31.5, 21.5, 46.5, None, 5.5]
    with FrameFolderWriter(tmp_path, geometry, RigidTransform()) as w:
        for k, c in enumerate(centres):
            truth = np.zeros(shape, np.uint8) if c is None else _Disc(shape, c)
            w.Write(0.1 * k, RigidTransform(), np.zeros(shape, np.uint8), mask=truth,
                    mask_truth=truth)
    folder = LoadFrameFolder(tmp_path, require_masks=True)
    select = np.array([True, True, True, True, False])
    fig = ArteryOffsetFigures(folder, tmp_path / "masks_truth", select)
    assert np.isclose(fig["artery_offset_mean_mm"], 5.0 / 3.0, atol=0.02)
    assert np.isclose(fig["artery_offset_max_mm"], 3.0, atol=0.02)
    assert ArteryOffsetFigures(folder, tmp_path / "masks_truth", np.zeros(5, bool)) == {}

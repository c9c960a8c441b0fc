"""Reconstruction: tracked ultrasound frames -> 3-D vessel, radius along it, comparison with truth.

The input is a frame folder (:mod:`drake_us.imaging.frame_folder`) with masks of the target
artery. ``drake-us reconstruct --frames DIR --out OUT`` writes into ``OUT``:

=====================  ======================================================================
``vessel.ply``         the lumen wall as reconstructed (marching cubes, no alignment applied),
                       binary PLY triangle mesh with normals, robot base B, metres
``centerline.csv``     ``x,y,z,radius``: centerline samples (0.2 mm apart) with complete
                       cross-sections; radius = area-equivalent radius sqrt(A / pi) of the cut
                       normal to the centerline, B, metres
``subsegments.csv``    ``x,y,z,radius[,truth_radius]``: centre and mean radius of each 5 mm
                       sub-segment of the measured stretch (B, metres)
``volume.nii.gz``      compounded B-mode intensity (uint8), affine voxel -> B in millimetres
``report.json``        ``radius_mean_mm``, ``radius_sd_mm`` (over the sub-segments),
                       ``length_mm``, ``frames_used``; with a truth also
                       ``radius_error_mean_mm``, ``radius_error_max_mm`` (absolute, per
                       sub-segment), ``surface_within_0_4mm`` (fraction of surface points) and
                       the same under ``after_icp`` (after a rigid ICP onto the truth)
``surface_error.png``  the surface coloured by its distance to the truth surface
``radii.png``          sub-segment radii, ultrasound against truth
=====================  ======================================================================

Modules: :mod:`.poses` (pose interpolation), :mod:`.compounding` (pixel nearest-neighbour into an
oriented voxel grid, hole filling), :mod:`.geometry` (surface, centerline, cross-sections,
sub-segments), :mod:`.comparison` (truth), :mod:`.report` (files, figures),
:mod:`.reconstruct` (the pipeline), :mod:`.synthetic` (tubes and sweeps for tests), :mod:`.config`.
"""

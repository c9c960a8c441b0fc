"""Probe-pose path helpers (drake_us.planning.path)."""


def test_limit_beam_tilt_turns_only_steep_beams_within_their_image_plane():
    import numpy as np
    from pydrake.math import RigidTransform, RollPitchYaw

    from drake_us.planning.path import LimitBeamTilt

    down = RollPitchYaw(np.pi, 0, 0).ToRotationMatrix()          # beam straight down
    steep = down @ RollPitchYaw(0, np.radians(66), 0).ToRotationMatrix()  # leaning 66 deg (about y)
    sideways = down @ RollPitchYaw(np.radians(50), 0, 0).ToRotationMatrix()  # leaning about x
    poses = [RigidTransform(R, [0.5, 0.1 * k, 0.05]) for k, R in enumerate((down, steep, sideways))]
    out, turned = LimitBeamTilt(poses, np.radians(40))
    assert turned == 2
    for X, Y in zip(poses, out):
        assert np.allclose(X.translation(), Y.translation())
        # The turn is about the pose's own y: y stays, and so does the image plane (x, z).
        assert np.allclose(X.rotation().matrix()[:, 1], Y.rotation().matrix()[:, 1])
    tilt = [np.degrees(np.arccos(-Y.rotation().matrix()[2, 2])) for Y in out]
    assert abs(tilt[0]) < 1e-6 and abs(tilt[1] - 40.0) < 1e-6
    # Leaning about x cannot be undone about y: as far down as the plane allows (still 50 deg).
    assert abs(tilt[2] - 50.0) < 1e-6

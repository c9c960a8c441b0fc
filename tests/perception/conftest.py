import numpy as np
import pytest

from drake_us.perception.camera import DepthNoiseModel
from drake_us.perception.synthetic import RenderSyntheticArm, SyntheticArmScene


@pytest.fixture(scope="session")
def bent_arm():
    """A 140-deg arm under a straight-down camera, with Kinect-like noise and dropout."""
    return RenderSyntheticArm(SyntheticArmScene(elbow_deg=140), noise=DepthNoiseModel(),
                              rng=np.random.default_rng(3))


@pytest.fixture(scope="session")
def cluttered_arm():
    """A 120-deg arm, camera 30 deg off vertical, a torso at the shoulder and four objects."""
    return RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=120, camera_tilt_deg=30, num_clutter=4, torso=True, seed=7),
        noise=DepthNoiseModel(), rng=np.random.default_rng(4))

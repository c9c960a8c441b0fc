"""replay.html and report.html opened in headless Chromium: the robot and the arm are drawn.

Needs Debian's ``chromium`` (``make chromium``; ``make test`` installs it); skipped without it.
The colour checks run on a blank page and on a replay without the patient too, so a check
that cannot fail would show.
"""

import pytest
from chromium_pages import ColourFraction, FindChromium, IiwaOrangeFraction, Screenshot, SkinFraction
from scan_replays import RecordStationReplay

CHROMIUM = FindChromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (run `make chromium`: apt-get install chromium)")

# At 1280 x 800 the default view (SetScanView) shows about 0.5 % orange iiwa and 0.45 % skin;
# without the patient 0.03 % of pixels pass the skin test (the table's lit edge).
MIN_FRACTION = 0.0015
# matplotlib's tab:blue, the measured force trace in the report's force plot.
TAB_BLUE = (31, 119, 180)


@pytest.fixture(scope="module")
def blank_page(tmp_path_factory):
    root = tmp_path_factory.mktemp("blank")
    (root / "blank.html").write_text("<!DOCTYPE html><html><body></body></html>\n")
    return Screenshot(CHROMIUM, root / "blank.html", root / "blank.png", profile=root / "profile")


def test_replay_draws_the_robot_and_the_arm(station_replay, tmp_path, blank_page):
    path, _, _ = station_replay
    shot = Screenshot(CHROMIUM, path, tmp_path / "replay.png", profile=tmp_path / "profile")
    assert IiwaOrangeFraction(shot) > MIN_FRACTION
    assert SkinFraction(shot) > MIN_FRACTION
    # A blank page fails both checks.
    assert IiwaOrangeFraction(blank_page) == 0.0 and SkinFraction(blank_page) == 0.0


def test_replay_without_the_arm_fails_the_arm_check(tmp_path):
    path, _, _ = RecordStationReplay(tmp_path / "replay.html", draw_patient=False)
    shot = Screenshot(CHROMIUM, path, tmp_path / "replay.png", profile=tmp_path / "profile")
    assert IiwaOrangeFraction(shot) > MIN_FRACTION
    assert SkinFraction(shot) < MIN_FRACTION / 2


def test_ultrasound_quad_shows_the_image_the_right_way_round(tmp_path):
    """A frame with a white band in its first rows (v = 0, next to the probe) and a mask near its
    last columns, drawn at X_WI = identity and seen from above and behind -y (screen right = +x
    of I, screen up = +y of I, the depth): the band must show at the bottom, the mask's outline
    on the right, over the black rest."""
    import numpy as np
    from pydrake.geometry import Meshcat
    from pydrake.math import RigidTransform

    from drake_us.scan import meshcat_scene, replay

    frame = np.zeros((256, 256), np.uint8)
    frame[:40] = 255
    mask = np.zeros((256, 256), np.uint8)
    mask[120:170, 190:240] = 1
    meshcat = Meshcat()
    sx, sy = 0.15e-3, 0.176e-3
    meshcat_scene.SetUltrasoundImage(meshcat, frame, RigidTransform(), [sx, sy], mask=mask,
                                     path="/drake_us/ultrasound/test")
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetCameraPose([128 * sx, -0.02, 0.09], [128 * sx, 128 * sy, 0.0])
    page = replay.WriteReplayHtml(meshcat, tmp_path / "quad.html")
    shot = Screenshot(CHROMIUM, page, tmp_path / "quad.png", profile=tmp_path / "profile", size=(600, 600))[40:]
    white = np.argwhere(shot.min(axis=2) > 200)
    black = np.argwhere(shot.max(axis=2) < 30)
    green = np.argwhere((shot[..., 1] > 120) & (shot[..., 0] < 60) & (shot[..., 2] < 60))
    assert len(white) > 2000 and len(black) > 10000 and len(green) > 50
    # rows grow downwards, columns to the right
    assert white[:, 0].mean() > black[:, 0].mean() + 30
    assert green[:, 1].mean() > black[:, 1].mean() + 30


def test_report_draws_its_figures(report_run, tmp_path, blank_page):
    # The whole page at once: a tall window instead of scrolling.
    shot = Screenshot(CHROMIUM, report_run / "report.html", tmp_path / "report.png",
                      profile=tmp_path / "profile", size=(1280, 4200))
    assert ColourFraction(shot, TAB_BLUE, tolerance=20) > 2e-4  # the force trace
    assert SkinFraction(shot) > 5e-3  # the arm in the camera frame planned on
    grey = (abs(shot[..., 0].astype(int) - shot[..., 2]) < 4) & (shot[..., 1] < 200) & (shot[..., 1] > 30)
    assert grey.mean() > 0.02  # the ultrasound frames' speckle
    assert ColourFraction(blank_page, TAB_BLUE, tolerance=20) == 0.0 and SkinFraction(blank_page) == 0.0


def test_screenshots_are_taken_offline(tmp_path):
    # A remote image must fail to load under Screenshot's dead proxy (its onerror paints red),
    # so the pages above drew without the network.
    page = tmp_path / "remote.html"
    page.write_text('<html><body><img src="https://example.org/x.png" '
                    'onerror="document.body.style.background=\'rgb(255,0,0)\'"></body></html>\n')
    shot = Screenshot(CHROMIUM, page, tmp_path / "remote.png", profile=tmp_path / "profile", size=(200, 200))
    assert ColourFraction(shot, (255, 0, 0), tolerance=5) > 0.5

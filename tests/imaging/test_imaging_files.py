"""Frame folders, configuration files and the ``drake-us ultrasound`` commands, bad input included."""

import json

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_us.cli import main
from drake_us.errors import DrakeUsError
from drake_us.imaging.config import FrameGrabberConfig, UltrasoundConfig, LoadUltrasoundConfig
from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry, LoadFrameFolder


def _Folder(path, n=3, masks=True):
    g = ImageGeometry()
    with FrameFolderWriter(path, g, RigidTransform([-0.0192, 0, 0])) as w:
        for k in range(n):
            image = np.full((256, 256), 10 * k, np.uint8)
            mask = np.zeros((256, 256), bool)
            mask[100:110, 120 + k:130 + k] = True
            w.Write(k / 30, RigidTransform(RollPitchYaw(0.1 * k, 0, 0), [0.5, 0.01 * k, 0.1]), image,
                    mask=mask if masks else None)
    return path


def test_frame_folder_round_trip(tmp_path):
    folder = LoadFrameFolder(_Folder(tmp_path / "f"))
    assert len(folder) == 3 and folder.geometry == ImageGeometry()
    assert np.allclose(folder.t_s, [0, 1 / 30, 2 / 30])
    assert folder.X_BP(2).IsNearlyEqualTo(RigidTransform(RollPitchYaw(0.2, 0, 0), [0.5, 0.02, 0.1]), 1e-8)
    assert folder.Frame(1).max() == 10 and folder.Mask(2).sum() == 100
    assert (tmp_path / "f" / "masks" / "000002.png").is_file()
    header = (tmp_path / "f" / "frames.csv").read_text().splitlines()[0]
    assert header == "index,t,x,y,z,qw,qx,qy,qz"
    assert json.loads((tmp_path / "f" / "image.json").read_text())["pixel_spacing_m"] == pytest.approx([0.15e-3, 45e-3 / 256])


@pytest.mark.parametrize("damage, message", [
    (lambda p: (p / "frames.csv").unlink(), "has no frames.csv"),
    (lambda p: (p / "frames" / "000001.png").unlink(), "has 2 frames but frames.csv lists 3"),
    (lambda p: (p / "masks" / "000002.png").unlink(), "lacks 1 of the 3"),
    (lambda p: (p / "frames.csv").write_text("index,t,x,y\n0,0,1,2\n"), "must start with the header"),
    (lambda p: (p / "image.json").write_text("{}"), "not a valid image.json"),
    (lambda p: (p / "frames" / "000000.png").write_bytes(b"not a png"), "cannot read the frame"),
])
def test_frame_folder_refuses_damage(tmp_path, damage, message):
    path = _Folder(tmp_path / "f")
    damage(path)
    with pytest.raises(DrakeUsError, match=message):
        folder = LoadFrameFolder(path)
        folder.Frame(0)


def test_ultrasound_config_round_trips_through_yaml(tmp_path):
    path = tmp_path / "us.yaml"
    path.write_text("probe:\n  centre_frequency_Hz: 7.5e6\n  receive_apodization: hann\nimage:\n  depth_m: 0.04\n"
                    "tissue:\n  gain_dB: -3.0\n  tissues:\n    fat: {echogenicity: 0.3}\nsimulator:\n  oversample: [3, 2]\n"
                    "target_vessel: ulnar_artery\n")
    c = LoadUltrasoundConfig(path)
    assert c.probe.centre_frequency_Hz == 7.5e6 and c.probe.receive_apodization == "hann"
    assert c.image.depth_m == 0.04 and c.tissue.gain_dB == -3.0 and c.simulator.oversample == [3, 2]
    assert c.tissue.tissues["fat"].echogenicity == 0.3 and "muscle" in c.tissue.tissues
    assert c.target_vessel == "ulnar_artery"
    assert UltrasoundConfig().probe.centre_frequency_Hz == 9.4e6
    grab = tmp_path / "grab.yaml"
    grab.write_text("device: /dev/video2\ncrop_px: [10, 20, 300, 400]\nlatency_s: 0.05\n")
    g = yaml_load_typed(schema=FrameGrabberConfig, filename=str(grab))
    assert g.crop_px == [10, 20, 300, 400] and g.latency_s == 0.05 and g.device == "/dev/video2"


@pytest.mark.parametrize("text, message", [
    ("probe:\n  centre_frequency_Hz: -1\n", "positive"),
    ("probe:\n  no_such_field: 1\n", "not valid"),
    ("target_vessel: aorta\n", "unknown target_vessel"),
])
def test_ultrasound_config_refuses_bad_values(tmp_path, text, message):
    path = tmp_path / "us.yaml"
    path.write_text(text)
    with pytest.raises(DrakeUsError, match=message):
        LoadUltrasoundConfig(path)


def test_phantom_command_writes_the_folder_and_envelope(tmp_path, capsys):
    assert main(["ultrasound", "phantom", "--shift-mm", "0.3", "--out", str(tmp_path / "ph")]) == 0
    folder = LoadFrameFolder(tmp_path / "ph")
    assert len(folder) == 1 and folder.X_BP(0).translation()[0] == pytest.approx(3e-4)
    env = np.load(tmp_path / "ph" / "envelope.npy")
    meta = json.loads((tmp_path / "ph" / "envelope.json").read_text())
    assert env.dtype == np.float32 and env.shape == (1536, 1536)
    assert meta["spacing_m"] == pytest.approx([0.025e-3, 45e-3 / 1536])
    assert meta["origin_m"] == pytest.approx([0.0125e-3, 45e-3 / 1536 / 2])


def test_simulate_command_along_a_given_path(tmp_path, capsys):
    # A short path over V1's radial artery, written in the robot base as drake-us register would.
    from drake_us.atlas.anatomy import ArmModel
    from drake_us.imaging.commands import _Station
    from drake_us.planning.path import PosesToArray
    from drake_us.imaging.sweep import ArterySkinPath

    X_BA, _ = _Station()
    path = ArterySkinPath(ArmModel("V1", 140))[60:64]
    csv = tmp_path / "path.csv"
    csv.write_text("x,y,z,qw,qx,qy,qz\n" + "".join(",".join(f"{v:.9f}" for v in PosesToArray([X_BA @ X])[0]) + "\n" for X in path))
    assert main(["ultrasound", "simulate", "--volunteer", "V1", "--path", str(csv), "--speed-mm-s", "10",
                 "--quiet", "--out", str(tmp_path / "us")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    folder = LoadFrameFolder(tmp_path / "us")
    assert summary["frames"] == len(folder) >= 5 and summary["target_visible_fraction"] == 1.0
    assert (tmp_path / "us" / "X_BA.yaml").is_file() and (tmp_path / "us" / "vessel_ids" / "000000.png").is_file()
    # Poses are in the base: the first one is the path's first pose pressed 2.5 mm along its beam.
    X0 = X_BA @ path[0]
    expected = X0.translation() + 2.5e-3 * X0.rotation().matrix()[:, 2]
    assert np.allclose(folder.X_BP(0).translation(), expected, atol=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--volunteer", "V9"], "Unknown subject id"),
    (["--elbow-deg", "40"], "elbow angle"),
    (["--force-N", "nan"], "--force-N"),
    (["--length-mm", "-3"], "--length-mm"),
    (["--length-mm", "5000"], "longer than the path"),
])
def test_simulate_command_refuses_bad_input(tmp_path, capsys, args, message):
    assert main(["ultrasound", "simulate", *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("drake-us: error:") and message in err[0]


@pytest.mark.parametrize("text", ["a,b,c\n1,2,3\n", "x,y,z,qw,qx,qy,qz\n1,2,3,1,0,0\n", "x,y,z,qw,qx,qy,qz\n0,0,0,2,0,0,0\n0,1,0,1,0,0,0\n"])
def test_simulate_command_refuses_a_path_with_wrong_columns(tmp_path, capsys, text):
    csv = tmp_path / "p.csv"
    csv.write_text(text)
    assert main(["ultrasound", "simulate", "--path", str(csv), "--out", str(tmp_path / "x")]) == 2
    assert "path" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_command_on_an_atlas_folder(tmp_path, capsys):
    """``drake-us volunteer`` writes an atlas folder; ``ultrasound simulate --atlas`` images its volume."""
    assert main(["volunteer", "--id", "V5", "--elbow-deg", "130", "--out", str(tmp_path / "v5")]) == 0
    assert main(["ultrasound", "simulate", "--atlas", str(tmp_path / "v5"), "--speed-mm-s", "30", "--quiet",
                 "--out", str(tmp_path / "us")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] > 100 and summary["target_visible_fraction"] >= 0.95

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_us.cli import main
from drake_us.registration.evaluation import CrossTrack
from drake_us.registration.io import WriteCloudPly, WriteJointsJson, WriteXyzCsv
from synthetic_arm import MakeSyntheticCase


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("reg")
    source, path, target, truth = MakeSyntheticCase(150.0, seed=4, num_target=8000,
                                                    num_source=12000)
    np.save(d / "truth.npy", truth)
    WriteCloudPly(d / "S.ply", source.points, source.normals)
    WriteJointsJson(d / "SJ.json", source.joints)
    WriteCloudPly(d / "T.ply", target.points)
    WriteJointsJson(d / "TJ.json", target.joints)
    WriteXyzCsv(d / "P.csv", path)
    return d


def _Args(d, **over):
    args = dict(source=d / "S.ply", source_joints=d / "SJ.json", target=d / "T.ply",
                target_joints=d / "TJ.json", path=d / "P.csv", out=d / "OUT.csv")
    args.update(over)
    out = ["register"]
    for k, v in args.items():
        out += [f"--{k.replace('_', '-')}", str(v)]
    return out


def test_register_writes_one_pose_per_path_row(files, capsys):
    out = files / "OUT.csv"
    assert main(_Args(files)) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "x,y,z,qw,qx,qy,qz"
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    path = np.loadtxt(files / "P.csv", delimiter=",", skiprows=1)
    assert data.shape == (len(path), 7)
    assert np.allclose(np.linalg.norm(data[:, 3:], axis=1), 1.0)
    assert "wrote" in capsys.readouterr().out
    # The poses are the transferred path, not just well-formed rows: on the target's true path
    # (within 3 mm mean, 8 mm max on this small, noisy 8000-point target; a path left at the
    # source or merely aligned is centimetres off) with the beam pointing down into the arm.
    cross = CrossTrack(data[:, :3], np.load(files / "truth.npy"))
    assert cross.mean() < 3e-3 and cross.max() < 8e-3, (cross.mean(), cross.max())
    z = Rotation.from_quat(data[:, [4, 5, 6, 3]]).as_matrix()[:, :, 2]
    assert np.all(z[:, 2] < -0.5)


def _Write(d, name, text):
    (d / name).write_text(text)
    return d / name


@pytest.mark.parametrize("bad", ["empty", "nan", "few", "missing_joint", "far_joint", "path_cols",
                                 "no_file", "bad_json", "bad_config"])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(files, bad, capsys, tmp_path):
    out = tmp_path / "OUT.csv"
    over = {"out": out}
    if bad in ("empty", "nan", "few"):
        pts = {"empty": np.zeros((0, 3)), "nan": np.full((500, 3), np.nan),
               "few": np.random.default_rng(0).normal(size=(60, 3)) * 0.01}[bad]
        f = tmp_path / "T.ply"
        if bad == "empty":
            f.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                         "property float y\nproperty float z\nend_header\n")
        else:
            WriteCloudPly(f, pts)
        over["target"] = f
    elif bad == "missing_joint":
        over["target_joints"] = _Write(tmp_path, "j.json", '{"shoulder": [0,0,0], "wrist": [1,0,0]}')
    elif bad == "far_joint":
        over["target_joints"] = _Write(
            tmp_path, "j.json", '{"shoulder": [0,0,0.05], "elbow": [0.3,0,0.04], "wrist": [5,5,5]}')
    elif bad == "path_cols":
        over["path"] = _Write(tmp_path, "p.csv", "a,b\n1,2\n3,4\n")
    elif bad == "no_file":
        over["target"] = tmp_path / "missing.ply"
    elif bad == "bad_json":
        over["target_joints"] = _Write(tmp_path, "j.json", "{not json")
    elif bad == "bad_config":
        over["config"] = _Write(tmp_path, "c.yaml", "nonrigid:\n  bogus: 3\n")
    assert main(_Args(files, **over)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drake-us: error:") and "\n" not in err
    assert not out.exists()


def test_calibrate_writes_a_loadable_calibration(tmp_path, capsys):
    from drake_us.calibration import LoadCalibration

    rng = np.random.default_rng(0)
    R = Rotation.from_euler("xyz", [170, 5, 80], degrees=True).as_matrix()
    p = np.array([0.6, 0.05, 1.1])
    p_C = np.array([[x, y, z] for x in (-0.25, 0.25) for y in (-0.2, 0.2) for z in (0.5, 0.7)])[:6]
    p_B = p_C @ R.T + p + rng.normal(0, 0.5e-3, p_C.shape)
    WriteXyzCsv(tmp_path / "R.csv", p_B)
    WriteXyzCsv(tmp_path / "C.csv", p_C)
    out = tmp_path / "X_BC.yaml"
    assert main(["calibrate", "--robot", str(tmp_path / "R.csv"), "--camera",
                 str(tmp_path / "C.csv"), "--out", str(out)]) == 0
    cal = LoadCalibration(out)
    assert cal.parent == "B" and cal.child == "C" and cal.num_points == 6
    assert 0 < cal.residual_m < 2e-3
    assert np.linalg.norm(cal.X.translation() - p) < 2e-3
    WriteXyzCsv(tmp_path / "C3.csv", p_C[:3])
    bad = tmp_path / "bad.yaml"
    assert main(["calibrate", "--robot", str(tmp_path / "R.csv"), "--camera",
                 str(tmp_path / "C3.csv"), "--out", str(bad)]) == 2
    assert not bad.exists()
    assert "differ" in capsys.readouterr().err


def test_register_without_source_uses_the_atlas(tmp_path):
    from drake_us.registration.atlas_source import DefaultAtlasSource
    from drake_us.registration.config import RegistrationConfig
    from drake_us.registration.evaluation import MakeCase

    case = MakeCase("V2", 140.0, seed=7, num_points=15000)
    WriteCloudPly(tmp_path / "T.ply", case.target.points)
    WriteJointsJson(tmp_path / "TJ.json", case.target.joints)
    out = tmp_path / "OUT.csv"
    assert main(["register", "--target", str(tmp_path / "T.ply"), "--target-joints",
                 str(tmp_path / "TJ.json"), "--out", str(out)]) == 0
    _, path = DefaultAtlasSource(RegistrationConfig())
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (len(path), 7)
    # The atlas path landed on this volunteer's own trajectory (the acceptance bound).
    cross = CrossTrack(data[:, :3], case.truth)
    assert cross.mean() < 2e-3 and cross.max() < 5e-3, (cross.mean(), cross.max())


def _AnalyticAtlasFolder(d):
    """An atlas folder in the ``drake-us atlas`` layout from the analytic V1 model (no pipeline
    run: the layout and the loader are under test, not the pipeline)."""
    from drake_us.atlas.pipeline import AtlasData, SaveAtlas
    from drake_us.atlas.pipeline.trajectory import NearestSkinPoints
    from drake_us.registration.atlas_source import ArmModelOf

    m = ArmModelOf("V1", 180.0)
    p, n = m.SampleSkin(1.5e-3)
    vessels = {"radial": m.VesselCenterline("radial_artery", 1e-3),
               "brachial": m.VesselCenterline("brachial_artery", 1e-3)}
    parts = [NearestSkinPoints(c[:, :3], p, n)[0] for c in vessels.values()]
    names = np.array([v for v, c in vessels.items() for _ in range(len(c))], dtype=object)
    SaveAtlas(d, AtlasData(skin_points=p, skin_normals=n, landmarks=m.landmarks_A,
                           vessels=vessels, trajectory=np.vstack(parts),
                           trajectory_vessel=names))
    return d


def test_register_from_a_users_atlas_folder(tmp_path, capsys):
    from drake_us.registration.evaluation import MakeCase

    atlas = _AnalyticAtlasFolder(tmp_path / "atlas")
    case = MakeCase("V3", 140.0, seed=3, num_points=12000)
    WriteCloudPly(tmp_path / "T.ply", case.target.points)
    WriteJointsJson(tmp_path / "TJ.json", case.target.joints)
    out = tmp_path / "OUT.csv"
    assert main(["register", "--atlas", str(atlas), "--target", str(tmp_path / "T.ply"),
                 "--target-joints", str(tmp_path / "TJ.json"), "--out", str(out)]) == 0
    poses = np.loadtxt(out, delimiter=",", skiprows=1)
    e = CrossTrack(poses[:, :3], case.truth)
    assert e.mean() < 2.5e-3, f"cross-track mean {e.mean() * 1e3:.2f} mm"
    # --atlas and --source exclude each other, in one line.
    assert main(["register", "--atlas", str(atlas), "--source", str(tmp_path / "T.ply"),
                 "--target", str(tmp_path / "T.ply"), "--target-joints",
                 str(tmp_path / "TJ.json"), "--out", str(out)]) == 2

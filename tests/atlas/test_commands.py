"""``drake-us atlas`` and ``drake-us volunteer`` through ``drake_us.cli.main``, in-process.

The user-MRI tests write their label volume with numpy + nibabel only (no project code): a
cylinder "arm" with a bent tube "vessel" (a circular arc, so its distance is closed-form).
"""

import json

import nibabel as nib
import numpy as np
import pytest

from drake_us.cli import main

H = 0.5  # voxel, mm
ARM_R, LENGTH = 12.0, 50.0  # arm radius and length, mm
ARC_C, ARC_R, VESSEL_R = np.array([25.0, 60.0, 6.0]), 60.0, 1.2  # vessel arc centre/radius, mm
ORIGIN = np.array([100.0, -50.0, 20.0])  # the arm frame's origin in the NIfTI world, mm
LABELS = {"background": 0, "skin": 1, "muscle": 3, "brachial_artery": 7, "radial_artery": 8}


def _ArcDistance(p):
    """Distance (mm) of points p (..., 3) in the arm frame to the vessel arc (plane z = 6)."""
    rho = np.hypot(p[..., 0] - ARC_C[0], p[..., 1] - ARC_C[1])
    return np.hypot(rho - ARC_R, p[..., 2] - ARC_C[2])


def _WriteUserMri(d, R=np.eye(3), *, affine=None, label_map=LABELS, landmarks=None):
    """Writes labels.nii.gz, labels.json and landmarks.json into d; returns their paths."""
    lo = np.array([-2.0, -ARM_R - 2, -ARM_R - 2])
    shape = tuple(int(n) for n in np.ceil((np.array([LENGTH + 2, ARM_R + 2, ARM_R + 2]) - lo) / H) + 1)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1)
    p = lo + H * ijk  # arm frame, mm
    arm = (np.hypot(p[..., 1], p[..., 2]) <= ARM_R) & (p[..., 0] >= 0) & (p[..., 0] <= LENGTH)
    labels = np.where(arm, 1, 0).astype(np.uint8)
    labels[arm & (np.hypot(p[..., 1], p[..., 2]) <= ARM_R - 3)] = 3
    vessel = arm & (_ArcDistance(p) <= VESSEL_R) & (p[..., 0] >= 2) & (p[..., 0] <= LENGTH - 2)
    labels[vessel & (p[..., 0] < 25)] = 8
    labels[vessel & (p[..., 0] >= 25)] = 7
    if affine is None:
        affine = np.eye(4)
        affine[:3, :3] = R * H
        affine[:3, 3] = R @ lo + ORIGIN
    nib.save(nib.Nifti1Image(labels, affine), str(d / "labels.nii.gz"))
    (d / "labels.json").write_text(json.dumps(label_map))
    if landmarks is None:
        landmarks = {k: ((R @ np.array([x, 0.0, 0.0]) + ORIGIN) / 1000).tolist()
                     for k, x in (("wrist", 0.0), ("elbow", 25.0), ("shoulder", LENGTH))}
    (d / "landmarks.json").write_text(json.dumps(landmarks))
    return d / "labels.nii.gz", d / "labels.json", d / "landmarks.json"


def _Run(capsys, argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _Rz(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1.0]])


@pytest.mark.parametrize("R", [np.eye(3), _Rz(25.0) @ np.diag([1.0, -1.0, 1.0])],
                         ids=["axis-aligned", "oblique-mirrored"])
def test_user_mri_gives_a_correct_centerline(capsys, tmp_path, R):
    labels, label_map, landmarks = _WriteUserMri(tmp_path, R)
    out = tmp_path / "atlas"
    code, stdout, err = _Run(capsys, ["atlas", "--labels", labels, "--label-map", label_map,
                                      "--landmarks", landmarks, "--out", out])
    assert code == 0, err
    assert "atlas written to" in stdout
    for name in ("labels.nii.gz", "labels.json", "landmarks.json", "skin.ply", "trajectory.csv",
                 "vessels/radial.csv", "vessels/brachial.csv", "report.png"):
        assert (out / name).is_file(), name
    for vessel, (x_lo, x_hi) in (("radial", (2, 25)), ("brachial", (25, 48))):
        c = np.loadtxt(out / "vessels" / f"{vessel}.csv", delimiter=",", skiprows=1)
        p_arm = (c[:, :3] * 1000 - ORIGIN) @ R  # back to the arm frame, mm
        d = _ArcDistance(p_arm)
        assert d.mean() < 0.06 and d.max() < 0.15, (vessel, d.mean(), d.max())
        assert abs(np.mean(c[:, 3]) * 1000 - VESSEL_R) < 0.08
        # It covers its label's span but for about two radii at each cut, distal end first.
        assert p_arm[0, 0] < p_arm[-1, 0]
        assert p_arm[0, 0] < x_lo + 4 and p_arm[-1, 0] > x_hi - 4
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    t_arm = (traj[:, :3] * 1000 - ORIGIN) @ R
    # On the closed cylinder: its side, or its flat ends (nearest for the vessel's end points).
    rho = np.hypot(t_arm[:, 1], t_arm[:, 2])
    d_side = np.abs(rho - ARM_R)
    d_ends = np.where(rho <= ARM_R + 0.5, np.minimum(np.abs(t_arm[:, 0]),
                                                     np.abs(t_arm[:, 0] - LENGTH)), np.inf)
    assert np.max(np.minimum(d_side, d_ends)) < 0.5
    assert np.mean(d_side < 0.5) > 0.9
    assert np.all(t_arm[:, 2] > 0)  # on top of the arm, above the vessel


def _Bad(tmp_path, case):
    if case == "no vessel label":
        return _WriteUserMri(tmp_path, label_map={"background": 0, "skin": 1, "vessel": 8,
                                                  "other": 7, "muscle": 3})
    if case == "vessel label without voxels":
        return _WriteUserMri(tmp_path, label_map={"background": 0, "skin": 1, "muscle": 3,
                                                  "radial_artery": 9, "brachial_artery": 10})
    if case == "non-isotropic":
        return _WriteUserMri(tmp_path, affine=np.diag([0.5, 0.5, 0.8, 1.0]))
    if case == "sheared":
        A = np.diag([np.sqrt(0.26), 0.5, np.sqrt(0.26), 1.0])
        A[0, 1] = 0.1  # every column 0.51 mm long, columns 0 and 1 not orthogonal
        return _WriteUserMri(tmp_path, affine=A)
    if case == "missing landmarks":
        return _WriteUserMri(tmp_path, landmarks={"shoulder": [0.15, -0.05, 0.02],
                                                  "elbow": [0.125, -0.05, 0.02]})
    if case == "landmarks in mm":
        return _WriteUserMri(tmp_path, landmarks={"shoulder": [150, -50, 20],
                                                  "elbow": [125, -50, 20], "wrist": [100, -50, 20]})
    if case == "truncated":
        paths = _WriteUserMri(tmp_path)
        raw = paths[0].read_bytes()
        paths[0].write_bytes(raw[: len(raw) * 2 // 3])
        return paths
    if case == "label map inverted":
        return _WriteUserMri(tmp_path, label_map={"0": "background", "8": "radial_artery"})
    raise AssertionError(case)


@pytest.mark.parametrize("case, message", [
    ("no vessel label", "names no target artery"),
    ("vessel label without voxels", "holds no voxel"),
    ("non-isotropic", "not isotropic"),
    ("sheared", "sheared"),
    ("missing landmarks", "lacks the landmark"),
    ("landmarks in mm", "outside the label volume"),
    ("truncated", "truncated or corrupt"),
    ("label map inverted", "maps values to names"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, case, message):
    labels, label_map, landmarks = _Bad(tmp_path, case)
    code, _, err = _Run(capsys, ["atlas", "--labels", labels, "--label-map", label_map,
                                 "--landmarks", landmarks, "--out", tmp_path / "out"])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("drake-us: error: ") and message in lines[0], lines[0]
    assert "Traceback" not in err


def test_incomplete_user_options_are_refused(capsys, tmp_path):
    labels, _, _ = _WriteUserMri(tmp_path)
    code, _, err = _Run(capsys, ["atlas", "--labels", labels, "--out", tmp_path / "o"])
    assert code == 2 and "missing --label-map, --landmarks" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, message", [
    (["volunteer", "--id", "V9"], "--id must be one of"),
    (["volunteer", "--id", "V2", "--elbow-deg", "45"], "--elbow-deg must be within"),
    (["volunteer", "--id", "V2", "--skin-spacing-mm", "0"], "--skin-spacing-mm must be a positive"),
])
def test_volunteer_option_mistakes(capsys, tmp_path, argv, message):
    code, _, err = _Run(capsys, argv + ["--out", tmp_path / "v"])
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err, err


@pytest.mark.slow
@pytest.mark.parametrize("subject, elbow_deg", [("V3", 140.0), ("V5", 120.0), ("--seed", 160.0)])
def test_volunteer_writes_every_file(capsys, tmp_path, subject, elbow_deg):
    who = ["--seed", "7"] if subject == "--seed" else ["--id", subject]
    code, out, err = _Run(capsys, ["volunteer", *who, "--elbow-deg", elbow_deg, "--out", tmp_path])
    assert code == 0, err
    for name in ("labels.nii.gz", "labels.json", "landmarks.json", "skin.ply", "trajectory.csv",
                 "vessels/radial.csv", "vessels/brachial.csv", "report.png", "patient.sdf",
                 "truth.json"):
        assert (tmp_path / name).is_file(), name
    lm = {k: np.array(v) for k, v in json.loads((tmp_path / "landmarks.json").read_text()).items()}
    u, w = lm["shoulder"] - lm["elbow"], lm["wrist"] - lm["elbow"]
    angle = np.degrees(np.arccos(u @ w / np.linalg.norm(u) / np.linalg.norm(w)))
    assert abs(angle - elbow_deg) < 1.0
    # truth.json describes this volunteer: its angle, its landmarks (those of landmarks.json) and
    # the lumen radius of the radial artery the centreline file measured.
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["elbow_deg"] == pytest.approx(elbow_deg)
    for name, p in lm.items():
        np.testing.assert_allclose(truth["landmarks_A_m"][name], p, atol=1e-9)
    radial = np.loadtxt(tmp_path / "vessels" / "radial.csv", delimiter=",", skiprows=1)
    assert abs(np.median(radial[:, 3]) - truth["vessel_radius_m"]["radial_artery"]) < 0.2e-3


@pytest.mark.slow
def test_default_atlas_is_v1(capsys, tmp_path):
    code, out, err = _Run(capsys, ["atlas", "--out", tmp_path])
    assert code == 0, err
    c = np.loadtxt(tmp_path / "vessels" / "radial.csv", delimiter=",", skiprows=1)
    assert 1.0e-3 < c[:, 3].mean() < 1.4e-3
    assert (tmp_path / "report.png").stat().st_size > 10000


def test_atlas_config_file_reaches_the_pipeline(capsys, tmp_path):
    labels, label_map, landmarks = _WriteUserMri(tmp_path)
    config = tmp_path / "atlas.yaml"
    config.write_text("centerline_spacing_m: 0.002\nskin_smooth_iterations: 4\n")
    out = tmp_path / "atlas"
    code, _, err = _Run(capsys, ["atlas", "--labels", labels, "--label-map", label_map,
                                 "--landmarks", landmarks, "--config", config, "--out", out,
                                 "--no-report"])
    assert code == 0, err
    meta = json.loads((out / "atlas.json").read_text())["config"]
    assert meta["centerline_spacing_m"] == 0.002 and meta["skin_smooth_iterations"] == 4
    c = np.loadtxt(out / "vessels" / "radial.csv", delimiter=",", skiprows=1)
    step = np.linalg.norm(np.diff(c[:, :3], axis=0), axis=1)
    assert abs(np.median(step) - 0.002) < 2e-4  # 2 mm apart, not the default 1 mm
    # A command-line option overrides the file.
    code, _, err = _Run(capsys, ["atlas", "--labels", labels, "--label-map", label_map,
                                 "--landmarks", landmarks, "--config", config, "--out", out,
                                 "--no-report", "--centerline-spacing-mm", "1.5"])
    assert code == 0, err
    assert json.loads((out / "atlas.json").read_text())["config"]["centerline_spacing_m"] == 0.0015


@pytest.mark.parametrize("text, message", [
    ("skin_spacing_m: 0.001\nno_such_key: 1\n", "not valid"),
    ("skin_spacing_m: -0.001\n", "skin_spacing_m must be a positive"),
])
def test_atlas_refuses_a_bad_config_file(capsys, tmp_path, text, message):
    config = tmp_path / "atlas.yaml"
    config.write_text(text)
    code, _, err = _Run(capsys, ["atlas", "--config", config, "--out", tmp_path / "atlas"])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "atlas").exists()

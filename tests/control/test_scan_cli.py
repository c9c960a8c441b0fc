"""``drake-us scan`` refuses bad requests with one line and exit code 2, before any motion."""

import numpy as np

from drake_us.cli import main


def test_scan_refuses_target_force_above_limit(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["scan", "--target-force", "20", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "safety force limit" in err[0]
    assert not (out / "force_log.csv").exists()


def test_scan_refuses_nan_and_unreachable_paths(tmp_path, capsys):
    rows = np.array([[0.6, -0.26, 0.09, 0.0, 0.7071068, 0.7071068, 0.0]] * 3)
    rows[1, 0] = np.nan
    bad = tmp_path / "nan.csv"
    np.savetxt(bad, rows, delimiter=",")
    assert main(["scan", "--path", str(bad)]) == 2
    assert "NaN" in capsys.readouterr().err
    rows[1, 0] = 0.6
    rows[2, :3] = [2.5, 0.0, 0.09]
    far = tmp_path / "far.csv"
    np.savetxt(far, rows, delimiter=",")
    assert main(["scan", "--path", str(far)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unreachable" in err[0]


def test_scan_config_file_reaches_the_plan_and_the_supervisor(tmp_path, capsys):
    # A force limit of 4 N in the file makes the default 5 N target unsafe: the refusal quotes
    # the file's limit, so the safety section arrived; --target-force under it passes that check
    # and the file's bad scan section (a contact force above the target) is refused instead.
    config = tmp_path / "scan.yaml"
    config.write_text("safety:\n  force_limit_N: 4.0\nscan:\n  contact_force_N: 3.5\n")
    out = tmp_path / "out"
    assert main(["scan", "--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "limit of 4 N" in err[0], err
    assert main(["scan", "--config", str(config), "--target-force", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "contact-detection force" in err[0], err
    assert not (out / "force_log.csv").exists()


def test_scan_refuses_a_bad_config_file(tmp_path, capsys):
    config = tmp_path / "scan.yaml"
    config.write_text("impedance:\n  no_such_gain: 1.0\n")
    assert main(["scan", "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scan config" in err[0] and "not valid" in err[0], err

"""report.html from a run folder: everything inlined, each missing part named, never a crash."""

import csv
import json
import re
import shutil

import pytest
from scan_run_folders import REPORT, WriteRunFolder

from drake_us.errors import DrakeUsError
from drake_us.scan.replay import RemoteLoads
from drake_us.scan.report import FormatValue, ReportHtml, WriteReportHtml


def _Images(html):
    return re.findall(r'<img src="data:image/png;base64,', html)


def test_full_run_report_is_self_contained(report_run):
    html = (report_run / "report.html").read_text()
    assert RemoteLoads(html) == []
    assert "<script" not in html and not re.search(r'src="(?!data:)', html)
    # force plot + radii + surface + colour + depth + 4 ultrasound frames
    assert len(_Images(html)) == 9
    assert html.count('class="missing"') == 1  # only "No replay.html in this run."
    assert 'class="status ok">completed<' in html
    # NaN along-track error and the table's numbers
    assert re.search(r"along-track error, mean</td><td class=\"num\">n/a<", html)
    assert re.search(r"cross-track error, max</td><td class=\"num\">2.40<", html)
    # The sub-segment table lists subsegments.csv in millimetres.
    with open(report_run / "reconstruction" / "subsegments.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 2
    for i, r in enumerate(rows):
        cells = [f"{float(r[k]) * 1e3:.3f}" for k in ("x", "y", "z", "radius", "truth_radius")]
        assert f"<tr><td>{i}</td>" + "".join(f'<td class="num">{c}</td>' for c in cells) in html
    recon = json.loads((report_run / "report.json").read_text())
    assert recon["radius_error_max_mm"] < 0.05  # the real reconstruction ran on the sweep


def test_replay_link_when_present(tmp_path, report_run):
    run = tmp_path / "RUN"
    shutil.copytree(report_run, run)
    (run / "replay.html").write_text("<html></html>")
    html = ReportHtml(run)
    assert '<a href="replay.html">' in html


def test_stopped_scan_shows_missing_parts_with_status(tmp_path):
    report = dict(REPORT, status="stopped: camera frame missing at planning", cross_track_mean_mm=None,
                  visible_fraction=float("nan"))
    run = WriteRunFolder(tmp_path / "RUN", reconstruction=False, report=report)
    shutil.rmtree(run / "camera")
    (run / "force_log.csv").unlink()
    html = WriteReportHtml(run).read_text()
    status = "run status: stopped: camera frame missing at planning"
    assert f"reconstruction: missing (no reconstruction/ folder; {status})" in html
    assert f"camera frame: missing (no camera/*.png; {status})" in html
    assert f"force log: missing (no force_log.csv; {status})" in html
    assert 'class="status bad">stopped: camera frame missing at planning<' in html
    assert html.count(">n/a<") >= 4  # null, NaN, and the radius errors never written
    assert len(_Images(html)) == 4  # the ultrasound frames recorded before the stop


def test_broken_and_absent_files_never_crash(tmp_path):
    run = tmp_path / "RUN"
    run.mkdir()
    html = WriteReportHtml(run).read_text()  # nothing at all
    assert "unknown (no report.json)" in html and "scan figures (report.json): missing" in html
    (run / "report.json").write_text("{not json")
    (run / "force_log.csv").write_text("a,b\n1,2\n")
    (run / "ultrasound").mkdir()
    (run / "reconstruction").mkdir()
    (run / "reconstruction" / "subsegments.csv").write_text("x,y,z,radius\n1,2,oops,4\n")
    (run / "camera").mkdir()
    (run / "camera" / "color.png").write_bytes(b"not a png")
    html = WriteReportHtml(run).read_text()
    assert "force_log.csv unreadable" in html
    assert "has no frames.csv" in html
    assert "sub-segment table: missing (subsegments.csv" in html
    assert "color.png: missing (unreadable image" in html
    with pytest.raises(DrakeUsError, match="run folder not found"):
        WriteReportHtml(tmp_path / "nope")


def test_format_value():
    assert [FormatValue(v, "{:.2f}") for v in (None, float("nan"), float("inf"), "x", 1.234, 2)] == \
        ["n/a", "n/a", "n/a", "n/a", "1.23", "2.00"]

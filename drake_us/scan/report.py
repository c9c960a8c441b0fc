"""``RUN/report.html``: one self-contained page (figures inlined as ``data:`` URIs, no scripts, no
external CSS or fonts; opens offline) from what a scan's run folder holds::

    RUN/report.json         the scan's figures (keys in REPORT_FIELDS; null / NaN when a stage did
                            not run), status, volunteer, elbow_deg
    RUN/force_log.csv       t,phase,force_N,target_N,true_force_N (s, phase name, N)
    RUN/reconstruction/     drake-us reconstruct's outputs: report.json, subsegments.csv
                            (x,y,z,radius[,truth_radius], metres), radii.png, surface_error.png
    RUN/camera/             the RGB-D frame planned on: colour PNG(s), depth PNG (16-bit mm)
    RUN/ultrasound/         the frame folder (frames/, masks/ predicted, masks_truth/ and vessel_ids/ in sim)
    RUN/replay.html         Meshcat's replay, linked when present

Anything missing (a scan stopped before reconstruction) shows as missing, with the run's status;
writing the page never fails because a part of the run folder is absent or unreadable.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
from pathlib import Path

import numpy as np

# (key, label, unit, format) of the scan figures shown at the top, in this order.
REPORT_FIELDS = (
    ("cross_track_mean_mm", "cross-track error, mean", "mm", "{:.2f}"),
    ("cross_track_max_mm", "cross-track error, max", "mm", "{:.2f}"),
    ("along_track_mean_mm", "along-track error, mean", "mm", "{:.2f}"),
    ("artery_offset_mean_mm", "artery off the image centre, mean", "mm", "{:.2f}"),
    ("force_rms_N", "force error, RMS", "N", "{:.3f}"),
    ("force_max_err_N", "force error, max", "N", "{:.3f}"),
    ("visible_fraction", "frames with the artery found", "", "{:.3f}"),
    ("radius_error_mean_mm", "radius error, mean", "mm", "{:.3f}"),
    ("radius_error_max_mm", "radius error, max", "mm", "{:.3f}"),
    ("realtime_factor", "real-time factor", "", "{:.2f}"),
)
# Frames shown from the ultrasound folder, evenly spread over the scan.
ULTRASOUND_FRAMES_SHOWN = 4

_CSS = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; } td, th { border: 1px solid #ccc; padding: 3px 8px; }
th { background: #f0f0f0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.status { display: inline-block; padding: 2px 10px; border-radius: 4px; font-weight: bold; }
.ok { background: #cdeccd; } .bad { background: #f6d0d0; }
.missing { color: #a33; font-style: italic; }
img { max-width: 100%; } figure { display: inline-block; margin: 0.3em; vertical-align: top; }
figcaption { font-size: 0.85em; color: #555; text-align: center; }
"""


def _E(text) -> str:
    return html.escape(str(text))


def FormatValue(value, fmt: str = "{:.3g}") -> str:
    """``value`` formatted, or ``n/a`` for None, NaN, inf or a non-number."""
    if isinstance(value, bool) or value is None:
        return "n/a" if value is None else str(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    return fmt.format(v) if math.isfinite(v) else "n/a"


def PngDataUri(png_bytes: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png_bytes).decode("ascii")


def _Img(png_bytes: bytes, caption: str, *, width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return (f'<figure><img src="{PngDataUri(png_bytes)}" alt="{_E(caption)}"{w}>'
            f"<figcaption>{_E(caption)}</figcaption></figure>")


def _Missing(what: str, reason: str, status: str) -> str:
    return f'<p class="missing">{_E(what)}: missing ({_E(reason)}; run status: {_E(status)}).</p>'


def _EncodePng(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("could not encode a PNG")
    return buf.tobytes()


def ReadJson(path: Path) -> dict | None:
    """A JSON object from ``path`` (NaN accepted), or None when missing or not an object."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def ReadForceLog(path: Path) -> dict:
    """Columns of ``force_log.csv``: ``t`` (s), ``phase`` (names), ``force_N``, ``target_N``,
    ``true_force_N`` (absent columns and unreadable cells are NaN). Raises ValueError when the
    file has no ``t`` and ``force_N`` columns or no rows."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "t" not in rows[0] or "force_N" not in rows[0]:
        raise ValueError("needs a header with t and force_N and at least one row")

    def Column(name):
        out = np.full(len(rows), np.nan)
        for i, r in enumerate(rows):
            try:
                out[i] = float(r.get(name) or "nan")
            except ValueError:
                pass
        return out

    return {"t": Column("t"), "phase": np.array([(r.get("phase") or "") for r in rows]),
            "force_N": Column("force_N"), "target_N": Column("target_N"),
            "true_force_N": Column("true_force_N")}


def _PhaseSpans(t: np.ndarray, phase: np.ndarray) -> list[tuple[str, float, float]]:
    """Consecutive runs of one phase as (name, t_start, t_end)."""
    spans, start = [], 0
    for i in range(1, len(t) + 1):
        if i == len(t) or phase[i] != phase[start]:
            spans.append((str(phase[start]), float(t[start]), float(t[i - 1] if i == len(t) else t[i])))
            start = i
    return spans


def PlotForceLog(log: dict) -> bytes:
    """PNG of the measured (and true) probe force and the target over time, the scan phase
    shaded and the other phases named along the top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log["t"]
    fig, ax = plt.subplots(figsize=(10, 3.8))
    first_scan = True
    for name, t0, t1 in _PhaseSpans(t, log["phase"]):
        if name == "scan":
            ax.axvspan(t0, t1, color="tab:green", alpha=0.12, lw=0,
                       label="scan phase" if first_scan else None)
            first_scan = False
        else:
            ax.axvline(t0, color="0.85", lw=0.8, zorder=0)
        ax.annotate(name, ((t0 + t1) / 2, 1.0), xycoords=("data", "axes fraction"), ha="center",
                    va="bottom", fontsize=7, color="0.4")
    ax.plot(t, log["force_N"], color="tab:blue", lw=1.0, label="measured force")
    if np.isfinite(log["true_force_N"]).any():
        ax.plot(t, log["true_force_N"], color="tab:orange", lw=0.8, alpha=0.8, label="true contact force")
    if np.isfinite(log["target_N"]).any():
        ax.plot(t, log["target_N"], "--", color="k", lw=1.0, label="target")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("force along the probe (N)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _SummarySection(report: dict | None, status: str) -> str:
    if report is None:
        return _Missing("scan figures (report.json)", "no readable report.json", status)
    rows = []
    for key, label, unit, fmt in REPORT_FIELDS:
        rows.append(f'<tr><td>{_E(label)}</td><td class="num">{_E(FormatValue(report.get(key), fmt))}</td>'
                    f"<td>{_E(unit)}</td></tr>")
    return ("<table><tr><th>figure</th><th>value</th><th>unit</th></tr>" + "".join(rows) + "</table>")


def _ForceSection(run: Path, status: str) -> str:
    path = run / "force_log.csv"
    if not path.is_file():
        return _Missing("force log", "no force_log.csv", status)
    try:
        log = ReadForceLog(path)
        return _Img(PlotForceLog(log), f"probe force over {len(log['t'])} control samples")
    except (OSError, ValueError) as e:
        return _Missing("force log", f"force_log.csv unreadable: {e}", status)


def _ReadCsvColumns(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError("empty file")
    header = [c.strip() for c in rows[0]]
    data = np.array([[float(v) for v in r] for r in rows[1:] if r], dtype=float).reshape(-1, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def _ReconstructionSection(run: Path, status: str) -> str:
    folder = run / "reconstruction"
    if not folder.is_dir():
        return _Missing("reconstruction", "no reconstruction/ folder", status)
    parts = []
    rec = ReadJson(folder / "report.json")
    if rec is not None:
        keys = (("radius_mean_mm", "mean radius (mm)"), ("radius_sd_mm", "radius SD (mm)"),
                ("length_mm", "length (mm)"), ("frames_used", "frames used"),
                ("radius_error_mean_mm", "radius error, mean (mm)"),
                ("radius_error_max_mm", "radius error, max (mm)"),
                ("surface_within_0_4mm", "surface within 0.4 mm, as reconstructed (fraction)"))
        rows = [(label, rec.get(k)) for k, label in keys if k in rec]
        # The paper's figure: after the rigid registration of the US vessel to the truth.
        aligned = (rec.get("after_icp") or {}).get("surface_within_0_4mm")
        if aligned is not None:
            rows.append(("surface within 0.4 mm, after rigid alignment (fraction)", aligned))
        parts.append("<table>" + "".join(
            f'<tr><td>{_E(label)}</td><td class="num">{_E(FormatValue(value, "{:.4g}"))}</td></tr>'
            for label, value in rows) + "</table>")
    else:
        parts.append(_Missing("reconstruction figures", "no readable reconstruction/report.json", status))
    for name, caption in (("radii.png", "radius per sub-segment against the truth"),
                          ("surface_error.png", "reconstructed lumen, distance to the truth surface")):
        p = folder / name
        if p.is_file():
            parts.append(_Img(p.read_bytes(), caption))
        else:
            parts.append(_Missing(name, "not written", status))
    sub = folder / "subsegments.csv"
    try:
        cols = _ReadCsvColumns(sub)
        has_truth = "truth_radius" in cols
        head = "<tr><th>#</th><th>x (mm)</th><th>y (mm)</th><th>z (mm)</th><th>radius (mm)</th>"
        head += "<th>truth (mm)</th><th>error (mm)</th></tr>" if has_truth else "</tr>"
        body = []
        for i in range(len(cols["radius"])):
            cells = [cols[a][i] * 1e3 for a in ("x", "y", "z", "radius")]
            if has_truth:
                tr = cols["truth_radius"][i] * 1e3
                cells += [tr, cells[3] - tr]
            body.append(f"<tr><td>{i}</td>" + "".join(
                f'<td class="num">{_E(FormatValue(c, "{:.3f}"))}</td>' for c in cells) + "</tr>")
        parts.append("<h3>Sub-segment radii</h3><table>" + head + "".join(body) + "</table>")
    except (OSError, ValueError, KeyError) as e:
        parts.append(_Missing("sub-segment table", f"subsegments.csv: {e}", status))
    return "".join(parts)


def _DepthPreview(depth: np.ndarray) -> np.ndarray:
    """A colour picture of a depth image (0 = invalid, shown black)."""
    import cv2

    d = depth.astype(float)
    valid = d > 0
    out = np.zeros(d.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(d[valid], [1, 99])
        scaled = np.clip((d - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
        out = cv2.applyColorMap(255 - scaled, cv2.COLORMAP_VIRIDIS)
        out[~valid] = 0
    return out


def _CameraSection(run: Path, status: str) -> str:
    import cv2

    folder = run / "camera"
    images = sorted(folder.glob("*.png")) if folder.is_dir() else []
    if not images:
        return _Missing("camera frame", "no camera/*.png", status)
    parts = []
    for p in images:
        image = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if image is None:
            parts.append(_Missing(p.name, "unreadable image", status))
        elif "label" in p.stem.lower():
            labels = image if image.ndim == 2 else image[..., 0]
            scaled = (labels.astype(np.int64) * 53 % 256).astype(np.uint8)  # distinct colours per label
            parts.append(_Img(_EncodePng(cv2.applyColorMap(scaled, cv2.COLORMAP_HSV)), f"{p.name} (labels)",
                              width=520))
        elif image.dtype == np.uint16 or "depth" in p.stem.lower():
            parts.append(_Img(_EncodePng(_DepthPreview(image if image.ndim == 2 else image[..., 0])),
                              f"{p.name} (depth, near = bright)", width=520))
        else:
            parts.append(_Img(p.read_bytes(), p.name, width=520))
    return "".join(parts)


def _UltrasoundSection(run: Path, status: str) -> str:
    import cv2

    from drake_us.errors import DrakeUsError
    from drake_us.imaging.frame_folder import LoadFrameFolder, ReadGrey

    folder = run / "ultrasound"
    if not folder.is_dir():
        return _Missing("ultrasound frames", "no ultrasound/ folder", status)
    try:
        frames = LoadFrameFolder(folder)
    except DrakeUsError as e:
        return _Missing("ultrasound frames", str(e), status)
    n = len(frames)
    if n == 0:
        return _Missing("ultrasound frames", "the frame folder holds no frames", status)
    truth_dir = folder / "masks_truth"
    parts = [f"<p>{n} frames over {frames.t_s[-1] - frames.t_s[0]:.2f} s; green: predicted mask"
             + ("; magenta: true mask" if truth_dir.is_dir() else "") + ".</p>"]
    for i in np.unique(np.linspace(0, n - 1, min(ULTRASOUND_FRAMES_SHOWN, n)).round().astype(int)):
        try:
            image = cv2.cvtColor(frames.Frame(i), cv2.COLOR_GRAY2BGR)
            overlays = []
            truth = truth_dir / frames.frame_paths[i].name
            if truth.is_file():
                overlays.append((ReadGrey(truth, "true mask") > 127, (220, 0, 220)))
            # The prediction drawn last, on top where the two outlines coincide.
            if frames.mask_paths is not None:
                overlays.append((frames.Mask(i), (0, 220, 0)))
            for mask, colour in overlays:
                contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(image, contours, -1, colour, 1)
            parts.append(_Img(_EncodePng(image), f"frame {i}, t = {frames.t_s[i]:.2f} s", width=256))
        except DrakeUsError as e:
            parts.append(_Missing(f"frame {i}", str(e), status))
    return "".join(parts)


def ReportHtml(run_dir) -> str:
    """The page for run folder ``run_dir`` as a string (see the module docstring)."""
    run = Path(run_dir)
    report = ReadJson(run / "report.json")
    status = str(report.get("status", "unknown")) if report else "unknown (no report.json)"
    volunteer = report.get("volunteer", "?") if report else "?"
    elbow = FormatValue(report.get("elbow_deg"), "{:g}") if report else "n/a"
    ok = status == "completed"
    sections = [
        ("Scan", _SummarySection(report, status)),
        ("Force", _ForceSection(run, status)),
        ("Reconstruction", _ReconstructionSection(run, status)),
        ("Camera frame planned on", _CameraSection(run, status)),
        ("Ultrasound", _UltrasoundSection(run, status)),
    ]
    replay = ('<p><a href="replay.html">Open the 3-D replay (replay.html)</a></p>'
              if (run / "replay.html").is_file() else '<p class="missing">No replay.html in this run.</p>')
    body = "".join(f"<h2>{_E(title)}</h2>{content}" for title, content in sections)
    return ("<!DOCTYPE html><html><head><meta charset=\"utf-8\">"
            f"<title>drake-us scan {_E(volunteer)} {_E(elbow)} deg</title><style>{_CSS}</style></head><body>"
            f"<h1>drake-us scan: volunteer {_E(volunteer)}, elbow {_E(elbow)} deg</h1>"
            f'<p>status: <span class="status {"ok" if ok else "bad"}">{_E(status)}</span></p>'
            f"{replay}{body}</body></html>\n")


def WriteReportHtml(run_dir: Path) -> Path:
    """Writes ``RUN/report.html`` from the run folder ``run_dir``; returns its path."""
    from drake_us.errors import DrakeUsError

    run = Path(run_dir)
    if not run.is_dir():
        raise DrakeUsError(f"run folder not found: {run}")
    path = run / "report.html"
    path.write_text(ReportHtml(run))
    return path

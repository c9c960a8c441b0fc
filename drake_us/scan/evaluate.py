"""The paper's evaluation protocol: one scan per (volunteer, elbow angle), in parallel processes or
on a Dask distributed cluster, summarised in one table.

    RunEvaluation(["V1", "V2"], [120, 140, 160], out_dir, jobs=2)
    RunEvaluation(..., scheduler="tcp://HOST:8786")      # dask.distributed (optional extra)

Each case calls a case function ``RunCase(volunteer: str, elbow_deg: float, out_dir: Path,
**options) -> dict`` (the case's ``report.json`` dictionary; ``out_dir`` is the case's own run
folder ``DIR/<volunteer>_<elbow>deg``), by default :data:`CASE_FUNCTION`. A case that raises gets
``status: "failed: <type>: <first line>"`` and never stops the others; a worker process that dies
takes only its own case (with a process pool, the cases the broken pool had not finished are retried
one by one).

Writes ``DIR/summary.json`` (a list, one entry per case: the report's keys plus ``volunteer``,
``elbow_deg``, ``wall_s``, ``meets_acceptance``), ``DIR/summary.md`` (a Markdown table) and
``DIR/summary.png`` (each figure per case against the acceptance limits).
"""

from __future__ import annotations

import importlib
import itertools
import json
import math
import time
from pathlib import Path
from typing import Callable

from drake_us.errors import DrakeUsError

# The scan of one case (the lead's end-to-end scan).
CASE_FUNCTION = "drake_us.scan.run:RunScanCase"

# Columns of the summary table after volunteer, elbow_deg and status: (key, header, format).
SUMMARY_COLUMNS = (
    ("cross_track_mean_mm", "cross-track mean (mm)", "{:.2f}"),
    ("cross_track_max_mm", "cross-track max (mm)", "{:.2f}"),
    ("along_track_mean_mm", "pointwise mean (mm)", "{:.2f}"),
    ("artery_offset_mean_mm", "artery offset mean (mm)", "{:.2f}"),
    ("force_rms_N", "force RMS (N)", "{:.3f}"),
    ("force_max_err_N", "force max err (N)", "{:.3f}"),
    ("visible_fraction", "visible", "{:.3f}"),
    ("radius_error_mean_mm", "radius err mean (mm)", "{:.3f}"),
    ("radius_error_max_mm", "radius err max (mm)", "{:.3f}"),
    ("realtime_factor", "RT factor", "{:.2f}"),
    ("wall_s", "wall (s)", "{:.0f}"),
)
# The acceptance per case: key -> (comparison, limit).
ACCEPTANCE = {
    "cross_track_mean_mm": ("<=", 2.0),
    "cross_track_max_mm": ("<=", 5.0),
    "visible_fraction": (">=", 0.95),
    "radius_error_mean_mm": ("<=", 0.06),
    "radius_error_max_mm": ("<=", 0.13),
}


def ResolveCaseFunction(case_function: "str | Callable") -> Callable:
    """A callable from itself or from ``"package.module:name"`` / ``"package.module.name"``."""
    if callable(case_function):
        return case_function
    text = str(case_function)
    module_name, sep, attr = text.partition(":")
    if not sep:
        module_name, _, attr = text.rpartition(".")
    if not module_name or not attr:
        raise DrakeUsError(f"the case function must be 'package.module:name', got '{text}'.")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise DrakeUsError(f"cannot import the case function's module {module_name}: {e}") from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise DrakeUsError(f"{module_name} has no function {attr} (case function '{text}').")
    return fn


def CaseName(volunteer: str, elbow_deg: float) -> str:
    """``V1_140deg`` (``V1_137.5deg`` for a fractional angle): the case's run folder name."""
    return f"{volunteer}_{float(elbow_deg):g}deg"


def _FirstLine(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}".rstrip(": ")


def RunOneCase(case_function: "str | Callable", volunteer: str, elbow_deg: float, out_dir,
               options: dict | None = None) -> dict:
    """Runs one case (in whatever process calls it) and returns its summary entry; never raises
    for a failing case (its status says why)."""
    start = time.perf_counter()
    case_dir = Path(out_dir) / CaseName(volunteer, elbow_deg)
    try:
        fn = ResolveCaseFunction(case_function)
        case_dir.mkdir(parents=True, exist_ok=True)
        report = fn(volunteer, float(elbow_deg), case_dir, **(options or {}))
        if not isinstance(report, dict):
            raise DrakeUsError(f"the case function returned {type(report).__name__}, not a report dict")
        entry = dict(report)
        entry.setdefault("status", "completed")
    except Exception as e:  # a case's failure is data for the table, not a reason to stop
        entry = {"status": f"failed: {_FirstLine(e)}"}
    # run_dir is relative to the summary's folder (DIR), so that DIR can be moved or shared.
    entry.update(volunteer=str(volunteer), elbow_deg=float(elbow_deg), run_dir=case_dir.name,
                 wall_s=time.perf_counter() - start)
    return entry


def _Failed(volunteer, elbow_deg, reason: str) -> dict:
    return {"status": f"failed: {reason}", "volunteer": str(volunteer), "elbow_deg": float(elbow_deg),
            "run_dir": CaseName(volunteer, elbow_deg), "wall_s": float("nan")}


def _Number(value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return float("nan")
    return v


def MeetsAcceptance(entry: dict) -> bool:
    """True when the case completed and every ACCEPTANCE figure is finite and within its limit."""
    if entry.get("status") != "completed":
        return False
    for key, (op, limit) in ACCEPTANCE.items():
        v = _Number(entry.get(key))
        if not math.isfinite(v) or not (v <= limit if op == "<=" else v >= limit):
            return False
    return True


def _DieWithParent() -> None:
    """Runs in each worker: the kernel ends it when the evaluation's process dies (killed, or
    its terminal closed), where it would otherwise finish its case, minutes of both cores, with
    no one to read the result. Linux only (prctl); elsewhere a no-op."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
    except OSError:
        pass


def _RunInProcesses(cases, case_function, out_dir, options, jobs, on_result) -> list[dict]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # spawn: a fresh interpreter per worker (no forked Drake/torch/OpenMP state).
    context = multiprocessing.get_context("spawn")

    def Run(batch, workers) -> list[tuple]:
        """Runs ``batch``; returns the cases lost to a broken pool (not run or not finished)."""
        broken = []
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_DieWithParent) as pool:
            futures = {pool.submit(RunOneCase, case_function, v, e, out_dir, options): (v, e) for v, e in batch}
            for f in as_completed(futures):
                v, e = futures[f]
                try:
                    entry = f.result()
                except BrokenProcessPool:
                    broken.append((v, e))
                    continue
                except Exception as exc:  # e.g. options that cannot be pickled
                    entry = _Failed(v, e, _FirstLine(exc))
                results[(v, e)] = entry
                on_result(entry)
        return broken

    results: dict[tuple, dict] = {}
    # A worker that dies (a segfault, the OOM killer) breaks the whole pool: every case it had not
    # finished is retried alone in a pool of its own, so only the case that kills its process fails.
    for v, e in Run(cases, jobs):
        if Run([(v, e)], 1):
            results[(v, e)] = _Failed(v, e, "the worker process died")
            on_result(results[(v, e)])
    return [results[c] for c in cases]


def _RunOnDask(cases, case_function, out_dir, options, scheduler, timeout_s, on_result) -> list[dict]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise DrakeUsError("--scheduler needs dask.distributed: pip install 'drake_us[dask]'.") from None
    try:
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as e:
        raise DrakeUsError(f"cannot reach the Dask scheduler {scheduler}: {_FirstLine(e)}") from None
    results: dict[tuple, dict] = {}
    try:
        # pure=False: the same case submitted twice (a retry) runs again instead of being cached.
        futures = {client.submit(RunOneCase, case_function, v, e, str(out_dir), options, pure=False,
                                 key=f"drake-us-case-{CaseName(v, e)}-{time.time_ns()}"): (v, e)
                   for v, e in cases}
        for f in as_completed(list(futures)):
            v, e = futures[f]
            try:
                entry = f.result()
            except Exception as exc:  # KilledWorker, a lost connection
                entry = _Failed(v, e, _FirstLine(exc))
            results[(v, e)] = entry
            on_result(entry)
    finally:
        if client is not scheduler:
            client.close()
    return [results[c] for c in cases]


def RunEvaluation(volunteers, elbow_degs, out_dir, *, case_function: "str | Callable" = CASE_FUNCTION,
                  jobs: int = 1, scheduler=None, options: dict | None = None,
                  on_result: Callable[[dict], None] | None = None,
                  scheduler_timeout_s: float = 20.0) -> list[dict]:
    """Runs every (volunteer, elbow_deg) case and writes the summary files into ``out_dir``.

    Args:
      volunteers: names such as ``V1``; elbow_degs: elbow angles, degrees.
      case_function: the case function or its dotted path (a path resolves in each worker, so a
        Dask worker only needs drake_us installed; a callable must be picklable).
      jobs: parallel worker processes (spawned); 1 runs the cases one by one in this process.
      scheduler: a Dask scheduler address (``tcp://HOST:8786``) or a ``distributed.Client``;
        ``jobs`` is then ignored (the cluster's workers decide); ``scheduler_timeout_s`` bounds
        the wait for it to answer. Workers write their run folders under ``out_dir`` as they see
        it: on a cluster it must be a shared file system path.
      options: keyword arguments passed to every case.
      on_result: called with each case's entry as it finishes (progress).
    Returns the entries in case order (volunteer-major).
    """
    volunteers = [str(v) for v in volunteers]
    elbows = [float(e) for e in elbow_degs]
    if not volunteers or not elbows:
        raise DrakeUsError("evaluate needs at least one volunteer and one elbow angle.")
    if not all(math.isfinite(e) for e in elbows):
        raise DrakeUsError(f"elbow angles must be finite degrees, got {elbows}.")
    if int(jobs) < 1:
        raise DrakeUsError(f"--jobs must be at least 1, got {jobs}.")
    cases = list(dict.fromkeys(itertools.product(volunteers, elbows)))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    options = dict(options or {})
    on_result = on_result or (lambda entry: None)
    if scheduler is not None:
        entries = _RunOnDask(cases, case_function, out, options, scheduler, scheduler_timeout_s, on_result)
    elif int(jobs) == 1:
        entries = []
        for v, e in cases:
            entries.append(RunOneCase(case_function, v, e, out, options))
            on_result(entries[-1])
    else:
        entries = _RunInProcesses(cases, case_function, out, options, int(jobs), on_result)
    for entry in entries:
        entry["meets_acceptance"] = MeetsAcceptance(entry)
    WriteSummary(entries, out)
    return entries


def _JsonSafe(value):
    """NaN and inf as null (strict JSON), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _JsonSafe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_JsonSafe(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars
        return _JsonSafe(value.item())
    return value


def SummaryMarkdown(entries: list[dict]) -> str:
    """The table: one row per case, n/a for a figure a case lacks."""
    from drake_us.scan.report import FormatValue

    header = ["volunteer", "elbow (deg)", "status"] + [h for _, h, _ in SUMMARY_COLUMNS] + ["meets acceptance"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * 3 + ["---:"] * len(SUMMARY_COLUMNS)
                                                              + ["---"]) + "|"]
    for e in entries:
        status = str(e.get("status", "")).replace("|", "/").replace("\n", " ")
        cells = [str(e.get("volunteer", "")), FormatValue(e.get("elbow_deg"), "{:g}"), status]
        cells += [FormatValue(e.get(k), fmt) for k, _, fmt in SUMMARY_COLUMNS]
        cells.append("yes" if e.get("meets_acceptance") else "no")
        lines.append("| " + " | ".join(cells) + " |")
    done = sum(e.get("status") == "completed" for e in entries)
    ok = sum(bool(e.get("meets_acceptance")) for e in entries)
    lines.append("")
    lines.append(f"{done} of {len(entries)} cases completed; {ok} meet the acceptance limits "
                 "(cross-track mean <= 2 mm, max <= 5 mm, visible >= 0.95, radius error mean <= 0.06 mm, "
                 "max <= 0.13 mm).")
    return "\n".join(lines) + "\n"


def PlotSummary(entries: list[dict], path) -> None:
    """One panel per figure: its value per case (grouped by volunteer, one colour per elbow
    angle; failed cases left empty), the acceptance limit dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = [(k, h) for k, h, _ in SUMMARY_COLUMNS if k != "wall_s"]
    volunteers = list(dict.fromkeys(e["volunteer"] for e in entries))
    elbows = sorted(set(e["elbow_deg"] for e in entries))
    width = 0.8 / max(1, len(elbows))
    cols = 4
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
    for ax, (key, label) in zip(axes.flat, keys):
        for j, elbow in enumerate(elbows):
            values = []
            for v in volunteers:
                match = [e for e in entries if e["volunteer"] == v and e["elbow_deg"] == elbow]
                values.append(_Number(match[0].get(key)) if match else float("nan"))
            x = np.arange(len(volunteers)) + (j - (len(elbows) - 1) / 2) * width
            ax.bar(x, values, width, label=f"{elbow:g} deg")
        if key in ACCEPTANCE:
            ax.axhline(ACCEPTANCE[key][1], color="k", ls="--", lw=1)
        ax.set_xticks(np.arange(len(volunteers)), volunteers)
        ax.set_title(label, fontsize=10)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8, title="elbow")
    failed = [CaseName(e["volunteer"], e["elbow_deg"]) for e in entries if e.get("status") != "completed"]
    fig.suptitle("drake-us evaluate" + (f" (not completed: {', '.join(failed)})" if failed else ""), fontsize=11)
    fig.tight_layout()
    fig.savefig(str(path), dpi=90)
    plt.close(fig)


def WriteSummary(entries: list[dict], out_dir) -> None:
    """``summary.json``, ``summary.md`` and ``summary.png`` in ``out_dir``."""
    out = Path(out_dir)
    (out / "summary.json").write_text(json.dumps(_JsonSafe(entries), indent=2) + "\n")
    (out / "summary.md").write_text(SummaryMarkdown(entries))
    PlotSummary(entries, out / "summary.png")

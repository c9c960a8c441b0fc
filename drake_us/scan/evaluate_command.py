"""``drake-us evaluate``: the paper's protocol over volunteers x elbow angles (see
:mod:`drake_us.scan.evaluate`).

    drake-us evaluate [--volunteers V1 .. V6] [--elbow-deg 120 140 160] [--jobs N] [--out DIR]
                      [--scheduler tcp://HOST:8786] [--case-option KEY=VALUE ...]
"""

from __future__ import annotations

import sys

DEFAULT_VOLUNTEERS = ("V1", "V2", "V3", "V4", "V5", "V6")
DEFAULT_ELBOW_DEG = (120.0, 140.0, 160.0)


def AddEvaluateCommand(subparsers) -> None:
    from drake_us.scan.evaluate import CASE_FUNCTION

    p = subparsers.add_parser(
        "evaluate", help="the evaluation protocol: one scan per volunteer and elbow angle, one table",
        description="Runs one simulated scan per (volunteer, elbow angle) in parallel processes or on a "
        "Dask distributed cluster, each into DIR/<volunteer>_<elbow>deg/, and writes DIR/summary.json, "
        "DIR/summary.md and DIR/summary.png. A failing case is listed with its error; the others go on. "
        "Exit code 1 when any case did not complete.")
    p.add_argument("--volunteers", nargs="+", default=list(DEFAULT_VOLUNTEERS), metavar="V",
                   help="volunteers (default V1 .. V6)")
    p.add_argument("--elbow-deg", nargs="+", type=float, default=list(DEFAULT_ELBOW_DEG), metavar="DEG",
                   help="elbow angles, degrees (default 120 140 160)")
    p.add_argument("--jobs", type=int, default=1, help="parallel worker processes (default 1: in this process)")
    p.add_argument("--scheduler", help="Dask scheduler address (tcp://HOST:8786) to run the cases on "
                   "instead of local processes (needs the 'dask' extra)")
    p.add_argument("--out", default="out/evaluate", help="output folder (default out/evaluate)")
    p.add_argument("--case-option", action="append", default=[], metavar="KEY=VALUE",
                   help="keyword passed to every case (VALUE read as YAML: 5, 0.5, true, text)")
    p.add_argument("--case-function", default=CASE_FUNCTION,
                   help=f"the case function as package.module:name (default {CASE_FUNCTION})")
    p.set_defaults(func=_RunEvaluate)


def ParseCaseOptions(items) -> dict:
    """``["force_N=5", "name=x"]`` -> ``{"force_N": 5, "name": "x"}`` (values parsed as YAML)."""
    import yaml

    from drake_us.errors import DrakeUsError

    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise DrakeUsError(f"--case-option must be KEY=VALUE with KEY a Python name, got '{item}'.")
        try:
            options[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            options[key.strip()] = value
    return options


def _RunEvaluate(args) -> int:
    from drake_us.scan.evaluate import CaseName, RunEvaluation

    options = ParseCaseOptions(args.case_option)
    total = len(dict.fromkeys((v, float(e)) for v in args.volunteers for e in args.elbow_deg))
    done = []

    def Progress(entry):
        done.append(entry)
        print(f"[{len(done)}/{total}] {CaseName(entry['volunteer'], entry['elbow_deg'])}: {entry['status']} "
              f"({entry['wall_s']:.0f} s)", file=sys.stderr, flush=True)

    entries = RunEvaluation(args.volunteers, args.elbow_deg, args.out, case_function=args.case_function,
                            jobs=args.jobs, scheduler=args.scheduler, options=options, on_result=Progress)
    completed = sum(e["status"] == "completed" for e in entries)
    print(f"{completed} of {len(entries)} cases completed; {sum(e['meets_acceptance'] for e in entries)} meet "
          f"the acceptance limits; table in {args.out}/summary.md")
    return 0 if completed == len(entries) else 1


def Register(subparsers) -> None:
    """The cli.py hook (``drake_us.scan.evaluate_command`` in ``_COMMAND_MODULES``)."""
    AddEvaluateCommand(subparsers)

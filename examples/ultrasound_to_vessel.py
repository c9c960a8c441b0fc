"""The imaging half on one volunteer: simulated sweep -> OF-UNet masks -> 3D vessel -> radius vs truth.

    .venv/bin/python examples/ultrasound_to_vessel.py [--id V1] [--elbow-deg 140] [--length-mm 70] [--out out/vessel]

Builds the volunteer's atlas files (``drake-us volunteer``: ``vessels/radial.csv`` is the "MRI"
truth), sweeps the simulated probe over the first ``--length-mm`` of its radial artery at 5 N
(``drake-us ultrasound simulate``), segments every frame with the shipped OF-UNet
(``drake-us segment predict``) and reconstructs the vessel against the truth (``drake-us
reconstruct``); prints the reconstruction's ``report.json``. Each step is the command of the same
name, so the folders in ``--out`` can be opened, replayed or rerun one by one.
"""

import argparse
import json
import sys
from pathlib import Path

from drake_us.cli import main as drake_us


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--id", default="V1")
    parser.add_argument("--elbow-deg", type=float, default=140.0)
    parser.add_argument("--length-mm", type=float, default=70.0)
    parser.add_argument("--out", type=Path, default=Path("out/vessel"))
    args = parser.parse_args(argv)
    out = args.out
    steps = [
        ["volunteer", "--id", args.id, "--elbow-deg", str(args.elbow_deg), "--out", str(out / "volunteer")],
        ["ultrasound", "simulate", "--volunteer", args.id, "--elbow-deg", str(args.elbow_deg),
         "--length-mm", str(args.length_mm), "--quiet", "--out", str(out / "ultrasound")],
        ["segment", "predict", "--frames", str(out / "ultrasound"), "--model", "ofunet", "--out", str(out / "masks")],
        ["reconstruct", "--frames", str(out / "ultrasound"), "--masks", str(out / "masks" / "masks"),
         "--truth", str(out / "volunteer" / "vessels" / "radial.csv"),
         "--truth-pose", str(out / "ultrasound" / "X_BA.yaml"), "--out", str(out / "reconstruction")],
    ]
    for step in steps:
        rc = drake_us(step)
        if rc != 0:
            return rc
    print(json.dumps(json.loads((out / "reconstruction" / "report.json").read_text())))
    return 0


if __name__ == "__main__":
    sys.exit(main())

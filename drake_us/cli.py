"""The ``drake-us`` command: one subcommand per pipeline stage.

Each stage folder owns its subcommands in a ``commands.py`` with ``Register(subparsers)``, which
adds parsers whose ``func(args) -> int`` does the work. Errors a user can fix are raised as
:class:`~drake_us.errors.DrakeUsError` and printed here as one line with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from drake_us.errors import DrakeUsError

# Modules with a Register(subparsers) function; each stage adds itself here.
_COMMAND_MODULES = (
    "drake_us.station_commands",
    "drake_us.atlas.commands",
    "drake_us.perception.commands",
    "drake_us.perception.camera_commands",
    "drake_us.registration.commands",
    "drake_us.scan.commands",
    "drake_us.scan.evaluate_command",
    "drake_us.imaging.commands",
    "drake_us.segmentation.commands",
    "drake_us.reconstruction.commands",
)


def _BuildParser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drake-us",
        description="Autonomous atlas-based robotic ultrasound scanning, simulated or on hardware.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in _COMMAND_MODULES:
        importlib.import_module(name).Register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _BuildParser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except DrakeUsError as e:
        print(f"drake-us: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("drake-us: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

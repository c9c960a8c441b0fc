"""Calibration files: a rigid transform between two frames, with where it came from.

Calibrations (hand-eye ``X_BC``, probe mount ``X_FP``, image-to-probe ``X_PI``) are data under
``systems/calibration/``, never constants in code. A file looks like::

    parent: B            # the frame the pose is expressed in
    child: C             # the frame whose pose it is
    date: "2026-12-12"   # when it was measured (ISO 8601)
    method: ...          # free text: how it was obtained
    residual_m: 0.0004   # RMS residual of the fit, metres (0 for a design value)
    num_points: 6        # correspondences used (0 for a design value)
    X_parent_child:
      translation: [0.55, 0.0, 1.2]         # metres
      rotation: !Rpy { deg: [180, 0, 90] }  # degrees, Drake's schema

and is read with ``yaml_load_typed`` like every other configuration of this project.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real (not string) field types.
import dataclasses
import json
from pathlib import Path

import numpy as np

from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_us.errors import DrakeUsError


@dataclasses.dataclass
class CalibrationFile:
    """The on-disk schema (see the module docstring)."""

    # Frame the pose is expressed in (e.g. "B", the robot base).
    parent: str = ""
    # Frame whose pose is stored (e.g. "C", the camera).
    child: str = ""
    # ISO date of the measurement.
    date: str = ""
    # How the transform was obtained.
    method: str = ""
    # RMS residual of the least-squares fit, metres.
    residual_m: float = 0.0
    # Number of correspondences used by the fit.
    num_points: int = 0
    # The transform X_parent_child.
    X_parent_child: Transform = dataclasses.field(default_factory=Transform)


@dataclasses.dataclass
class Calibration:
    """A loaded calibration: ``X`` is the pose of ``child`` in ``parent``."""

    X: RigidTransform
    parent: str
    child: str
    date: str = ""
    residual_m: float = 0.0
    num_points: int = 0
    method: str = ""


def LoadCalibration(path: "str | Path") -> Calibration:
    """Reads a calibration file; any problem becomes one DrakeUsError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"calibration file not found: {path}")
    try:
        data = yaml_load_typed(schema=CalibrationFile, filename=str(path))
    except (RuntimeError, TypeError, ValueError) as e:
        raise DrakeUsError(f"calibration file {path} is not valid: {_FirstLine(e)}") from None
    if not data.parent or not data.child:
        raise DrakeUsError(f"calibration file {path} must name its 'parent' and 'child' frames")
    return Calibration(
        X=data.X_parent_child.GetDeterministicValue(),
        parent=data.parent,
        child=data.child,
        date=data.date,
        residual_m=data.residual_m,
        num_points=data.num_points,
        method=data.method,
    )


def SaveCalibration(path: "str | Path", calibration: Calibration) -> None:
    """Writes ``calibration`` in the schema that :func:`LoadCalibration` reads.

    Written as text because pydrake's ``yaml_dump_typed`` cannot serialise the C++ ``Transform``
    schema; the result is read back with ``yaml_load_typed`` like any other file.
    """
    X = calibration.X
    p = X.translation()
    rpy_deg = np.degrees(RollPitchYaw(X.rotation()).vector())
    text = (
        f"# {calibration.child} in {calibration.parent}; written by drake-us\n"
        f"parent: {json.dumps(calibration.parent)}\n"
        f"child: {json.dumps(calibration.child)}\n"
        f"date: {json.dumps(calibration.date)}\n"
        f"method: {json.dumps(calibration.method)}\n"
        f"residual_m: {float(calibration.residual_m):.9g}\n"
        f"num_points: {int(calibration.num_points)}\n"
        "X_parent_child:\n"
        f"  translation: [{p[0]:.9f}, {p[1]:.9f}, {p[2]:.9f}]\n"
        f"  rotation: !Rpy {{ deg: [{rpy_deg[0]:.9f}, {rpy_deg[1]:.9f}, {rpy_deg[2]:.9f}] }}\n"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _FirstLine(error: Exception) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__

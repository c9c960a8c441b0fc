"""The frame folder: the contract between imaging, segmentation, reconstruction and the scan.

Written by ``drake-us ultrasound simulate`` / ``phantom`` and by the end-to-end scan; read by
segmentation and reconstruction. A folder holds::

    frames/000000.png ...   8-bit grey B-mode frames, numbered from 0 in acquisition order
    masks/000000.png ...    ground-truth mask of the target artery, 8-bit, 0 or 255, same names
                            (simulation only)
    vessel_ids/000000.png   every artery in the frame, pixel = its label value (drake_us LABELS,
                            e.g. 8 = radial_artery), 0 elsewhere (simulation only)
    frames.csv              header ``index,t,x,y,z,qw,qx,qy,qz``: frame number, time in s, and the
                            probe-tip pose X_BP at acquisition (metres, unit quaternion, robot
                            base frame B)
    image.json              {"width_px": 256, "height_px": 256, "pixel_spacing_m": [sx, sy]}; the
                            centre of pixel (column u, row v) lies at ((u + 0.5) sx, (v + 0.5) sy, 0)
                            in the image frame I
    X_PI.yaml               the pose of I in the probe tip P (a calibration file)

The phantom command adds ``envelope.npy`` (float32 linear envelope before TGC and compression,
rows = depth) and ``envelope.json`` ({"spacing_m": [s_lateral, s_axial], "origin_m": [x0, z0]}:
position of sample [0, 0] in I).
"""

# No `from __future__ import annotations`: dataclass field types stay real types.
import csv
import dataclasses
import io
import json
import math
import typing
from pathlib import Path

import cv2
import numpy as np

from pydrake.math import RigidTransform

from drake_us.calibration import Calibration, LoadCalibration, SaveCalibration
from drake_us.errors import DrakeUsError
from drake_us.planning.path import PosesFromArray, PosesToArray

FRAMES_CSV_HEADER = ("index", "t", "x", "y", "z", "qw", "qx", "qy", "qz")


def _CsvLine(fields) -> str:
    """One row as csv.writer writes it (its quoting and line terminator)."""
    buffer = io.StringIO()
    csv.writer(buffer).writerow(fields)
    return buffer.getvalue()


_CSV_HEADER_LINE = _CsvLine(FRAMES_CSV_HEADER)
FRAME_NAME_DIGITS = 6


def FrameName(index: int) -> str:
    """``000042.png`` for index 42."""
    return f"{int(index):0{FRAME_NAME_DIGITS}d}.png"


@dataclasses.dataclass
class ImageGeometry:
    """Size and pixel spacing of the B-mode frames (``image.json``)."""

    # Image width in pixels (columns, along the array = +x of I).
    width_px: int = 256
    # Image height in pixels (rows, along the beam = +y of I).
    height_px: int = 256
    # Pixel spacing [sx, sy], metres: column pitch along the array, row pitch along depth.
    pixel_spacing_m: typing.List[float] = dataclasses.field(default_factory=lambda: [38.4e-3 / 256, 45e-3 / 256])

    def PixelCentres_I(self) -> tuple[np.ndarray, np.ndarray]:
        """x (W,) of the column centres and y (H,) of the row centres in I, metres."""
        sx, sy = self.pixel_spacing_m
        return (np.arange(self.width_px) + 0.5) * sx, (np.arange(self.height_px) + 0.5) * sy

    def Validate(self, where: str = "image geometry") -> None:
        ok = (int(self.width_px) == self.width_px and int(self.height_px) == self.height_px
              and self.width_px > 0 and self.height_px > 0 and len(self.pixel_spacing_m) == 2
              and all(math.isfinite(s) and s > 0 for s in self.pixel_spacing_m))
        if not ok:
            raise DrakeUsError(f"{where} must give positive width_px, height_px and two positive "
                               f"pixel_spacing_m values, got {dataclasses.asdict(self)}.")


class FrameFolderWriter:
    """Writes a frame folder frame by frame; ``Close()`` (or leaving a ``with``) writes ``frames.csv``.

    ``frames.csv`` is rewritten after every ``flush_every`` frames too, so a scan stopped midway
    (Ctrl-C, a fault) leaves a readable folder of the frames recorded so far.

    ``background``: the PNG files are encoded and written on one worker thread, in the order they
    were asked for (OpenCV releases the GIL meanwhile), so a caller on a simulation's thread does
    not wait for them; every ``frames.csv`` waits for the images it lists, and ``Close()`` for all.
    """

    def __init__(self, out_dir, geometry: ImageGeometry, X_PI: RigidTransform, *, flush_every: int = 30,
                 background: bool = False):
        geometry.Validate()
        self.out_dir = Path(out_dir)
        self.geometry = geometry
        (self.out_dir / "frames").mkdir(parents=True, exist_ok=True)
        (self.out_dir / "image.json").write_text(json.dumps(dataclasses.asdict(geometry)) + "\n")
        SaveCalibration(self.out_dir / "X_PI.yaml", Calibration(
            X=X_PI, parent="P", child="I", method="copied from the station's image calibration"))
        self._rows: list[list] = []
        # Each row's frames.csv line, formatted once: the file is rewritten whole at every flush,
        # and formatting every row again each time grew quadratically over a long scan.
        self._csv_lines: list[str] = []
        self._flush_every = max(1, int(flush_every))
        self._executor = None
        self._pending = []
        if background:
            from drake_us.worker_threads import SingleWorkerExecutor

            self._executor = SingleWorkerExecutor("frame_folder")

    @property
    def count(self) -> int:
        return len(self._rows)

    @property
    def last_time_s(self) -> float:
        """Time of the last frame written, s (-inf before the first)."""
        return self._rows[-1][1] if self._rows else float("-inf")

    def Write(self, t: float, X_BP: RigidTransform, frame: np.ndarray, *, mask: np.ndarray | None = None,
              vessel_ids: np.ndarray | None = None, mask_truth: np.ndarray | None = None) -> int:
        """Appends one frame (H, W) uint8 taken at time ``t`` (s) with the probe at X_BP; returns its index.

        ``mask``: the target artery's mask (masks/); ``mask_truth``: in a run whose ``masks/`` are
        a network's, the simulator's own mask beside it (masks_truth/, same 0/255 format)."""
        shape = (self.geometry.height_px, self.geometry.width_px)
        if frame.shape != shape or frame.dtype != np.uint8:
            raise DrakeUsError(f"a frame must be {shape} uint8, got {frame.shape} {frame.dtype}.")
        index = len(self._rows)
        name = FrameName(index)
        # A copy: in the background the caller may reuse its array before the file is written.
        self._WritePng(self.out_dir / "frames" / name, np.array(frame) if self._executor else frame)
        for folder, image in (("masks", mask), ("vessel_ids", vessel_ids), ("masks_truth", mask_truth)):
            if image is None:
                continue
            if image.shape != shape:
                raise DrakeUsError(f"a {folder} image must be {shape}, got {image.shape}.")
            (self.out_dir / folder).mkdir(exist_ok=True)
            if folder != "vessel_ids":
                image = np.where(image > 0, np.uint8(255), np.uint8(0))
            self._WritePng(self.out_dir / folder / name, image.astype(np.uint8))
        row = [index, float(t), *PosesToArray([X_BP])[0]]
        self._rows.append(row)
        self._csv_lines.append(_CsvLine([row[0]] + [f"{v:.9g}" for v in row[1:]]))
        if len(self._rows) % self._flush_every == 0:
            self._WriteCsv()
        return index

    def IndexAt(self, t: float) -> int | None:
        """Index of the frame taken at time ``t`` (s; within 1 us), or None."""
        for row in reversed(self._rows):
            if abs(row[1] - t) <= 1e-6:
                return int(row[0])
            if row[1] < t - 1e-6:
                break
        return None

    def WriteMask(self, index: int, mask: np.ndarray) -> None:
        """(Re)writes masks/ of frame ``index`` (a mask that comes after its frame)."""
        shape = (self.geometry.height_px, self.geometry.width_px)
        if mask.shape != shape:
            raise DrakeUsError(f"a masks image must be {shape}, got {mask.shape}.")
        (self.out_dir / "masks").mkdir(exist_ok=True)
        self._WritePng(self.out_dir / "masks" / FrameName(index), np.where(mask > 0, np.uint8(255), np.uint8(0)))

    def _WritePng(self, path: Path, image: np.ndarray) -> None:
        if self._executor is None:
            cv2.imwrite(str(path), image)
        else:
            self._pending.append(self._executor.submit(cv2.imwrite, str(path), image))

    def _Wait(self) -> None:
        """Until every image asked for so far is on disk (re-raises a worker's error)."""
        pending, self._pending = self._pending, []
        for future in pending:
            future.result()

    def _WriteCsv(self) -> None:
        self._Wait()
        tmp = self.out_dir / "frames.csv.tmp"
        with open(tmp, "w", newline="") as f:
            f.write(_CSV_HEADER_LINE)
            f.writelines(self._csv_lines)
        tmp.replace(self.out_dir / "frames.csv")

    def Close(self) -> Path:
        self._WriteCsv()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        return self.out_dir

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.Close()
        return False


@dataclasses.dataclass
class FrameFolder:
    """A frame folder read and checked by :func:`LoadFrameFolder`.

    ``t_s`` (N,) acquisition times, s; ``pose_rows`` (N, 7) ``x, y, z, qw, qx, qy, qz`` = X_BP in the
    robot base (metres); ``frame_paths`` / ``mask_paths`` (N,) PNG paths (``mask_paths`` is None
    without masks); ``X_PI`` the image frame in the probe tip; ``geometry`` from ``image.json``.
    """

    root: Path
    t_s: np.ndarray
    pose_rows: np.ndarray
    frame_paths: list
    mask_paths: "list | None"
    geometry: ImageGeometry
    X_PI: RigidTransform

    def __len__(self) -> int:
        return len(self.frame_paths)

    def X_BP(self, i: int) -> RigidTransform:
        return PosesFromArray(self.pose_rows[i:i + 1])[0]

    def Frame(self, i: int) -> np.ndarray:
        """Frame i as (H, W) uint8."""
        return ReadGrey(self.frame_paths[i], "frame")

    def Mask(self, i: int) -> np.ndarray:
        """Mask i as (H, W) bool."""
        if self.mask_paths is None:
            raise DrakeUsError(f"the frame folder {self.root} has no masks.")
        return ReadGrey(self.mask_paths[i], "mask") > 127


def ReadGrey(path, what: str = "image") -> np.ndarray:
    """An 8-bit single-channel PNG as (H, W) uint8; one clear error when it is not one."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DrakeUsError(f"cannot read the {what} {path} (missing or not an image).")
    if image.dtype != np.uint8 or image.ndim != 2:
        raise DrakeUsError(f"the {what} {path} must be 8-bit single-channel, got {image.dtype} with shape "
                           f"{image.shape}.")
    return image


def ReadImageJson(path: Path) -> ImageGeometry:
    """The ImageGeometry of a frame folder's ``image.json``; DrakeUsError when it is malformed."""
    try:
        data = json.loads(path.read_text())
        geometry = ImageGeometry(width_px=int(data["width_px"]), height_px=int(data["height_px"]),
                                 pixel_spacing_m=[float(s) for s in data["pixel_spacing_m"]])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise DrakeUsError(f"{path} is not a valid image.json ({type(e).__name__}: {e}).") from None
    geometry.Validate(str(path))
    return geometry


def ReadFramesCsv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(index (N,) int, t (N,), pose rows (N, 7)) of a ``frames.csv``; one error line when malformed."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise DrakeUsError(f"cannot read {path}: {e.strerror}.") from None
    if not rows or tuple(c.strip() for c in rows[0]) != FRAMES_CSV_HEADER:
        raise DrakeUsError(f"{path} must start with the header {','.join(FRAMES_CSV_HEADER)}.")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:] if r], dtype=float).reshape(-1, 9)
    except ValueError:
        raise DrakeUsError(f"{path} must hold 9 numbers per row ({','.join(FRAMES_CSV_HEADER)}).") from None
    if not np.all(np.isfinite(data)):
        raise DrakeUsError(f"{path} holds non-finite values.")
    index = data[:, 0].astype(int)
    if not np.array_equal(index, np.arange(len(index))):
        raise DrakeUsError(f"{path}: the index column must count 0, 1, 2, ... in order.")
    if np.any(np.diff(data[:, 1]) < 0):
        raise DrakeUsError(f"{path}: the times t must not decrease.")
    if np.any(np.abs(np.linalg.norm(data[:, 5:9], axis=1) - 1.0) > 1e-3):
        raise DrakeUsError(f"{path}: qw, qx, qy, qz must be unit quaternions.")
    return index, data[:, 1], data[:, 2:9]


def LoadFrameFolder(root, *, masks=None, require_masks: bool = False) -> FrameFolder:
    """Reads and checks a frame folder (see the module docstring).

    Args:
        root: the folder.
        masks: a folder of mask PNGs named as the frames (default ``root/masks`` when present).
        require_masks: refuse a folder without masks.
    Raises DrakeUsError (one line) for a missing ``frames.csv``, ``image.json`` or ``X_PI.yaml``,
    malformed rows, or frame/mask/pose counts that differ.
    """
    root = Path(root)
    if not root.is_dir():
        raise DrakeUsError(f"frame folder not found: {root}")
    for name in ("frames.csv", "image.json", "X_PI.yaml"):
        if not (root / name).is_file():
            raise DrakeUsError(f"the frame folder {root} has no {name}.")
    index, t, poses = ReadFramesCsv(root / "frames.csv")
    frame_paths = sorted((root / "frames").glob("*.png"))
    if len(frame_paths) != len(index):
        raise DrakeUsError(f"the frame folder {root} has {len(frame_paths)} frames but frames.csv lists "
                           f"{len(index)}.")
    expected = [FrameName(i) for i in index]
    if [p.name for p in frame_paths] != expected:
        raise DrakeUsError(f"the frames in {root / 'frames'} must be named 000000.png, 000001.png, ... "
                           "without gaps.")
    mask_dir = Path(masks) if masks is not None else root / "masks"
    mask_paths = None
    if mask_dir.is_dir():
        mask_paths = [mask_dir / n for n in expected]
        missing = [p.name for p in mask_paths if not p.is_file()]
        if missing:
            raise DrakeUsError(f"the mask folder {mask_dir} lacks {len(missing)} of the {len(expected)} "
                               f"frames' masks (first: {missing[0]}).")
    elif masks is not None:
        raise DrakeUsError(f"mask folder not found: {mask_dir}")
    if require_masks and mask_paths is None:
        raise DrakeUsError(f"the frame folder {root} has no masks/ (pass a mask folder).")
    calibration = LoadCalibration(root / "X_PI.yaml")
    return FrameFolder(root=root, t_s=t, pose_rows=poses, frame_paths=frame_paths, mask_paths=mask_paths,
                       geometry=ReadImageJson(root / "image.json"), X_PI=calibration.X)

"""RGB-D frames: intrinsics, depth/colour files, the depth noise model and the frame sources.

A frame is a :class:`RgbdFrame`: colour ``(H, W, 3) uint8`` aligned to depth, depth ``(H, W)
float32`` metres along the camera's +z (invalid pixels are NaN), the pinhole intrinsics and, when
known, ``X_BC`` (camera C in the robot base B). Three sources give the same frames:

- :class:`SimulatedCameraSource` (the Drake shell :class:`CameraSource` wraps the station's
  ``camera.*`` ports) adds :class:`DepthNoiseModel` to the renderer's ideal depth;
- :class:`ReplaySource` plays a folder written by :class:`FrameRecorder` (or by hand):
  ``intrinsics.json``, ``depth_NNNNNN.png`` (16-bit, mm, 0 = invalid), ``color_NNNNNN.png|jpg``;
- :class:`AzureKinectSource` reads a live Azure Kinect through the optional ``pyk4a`` package.
"""

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from drake_us.errors import DrakeUsError


@dataclasses.dataclass
class CameraIntrinsics:
    """Pinhole intrinsics of the depth camera (colour is registered to depth), pixels."""

    # Image width, pixels (columns).
    width: int = 640
    # Image height, pixels (rows).
    height: int = 576
    # Focal length along u, pixels.
    fx: float = 504.0
    # Focal length along v, pixels.
    fy: float = 504.0
    # Principal point u (column), pixels.
    cx: float = 319.5
    # Principal point v (row), pixels.
    cy: float = 287.5

    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def CheckImage(self, image: np.ndarray, what: str) -> None:
        """Raises DrakeUsError when ``image``'s size differs from (height, width)."""
        if image.shape[:2] != (self.height, self.width):
            raise DrakeUsError(
                f"The {what} is {image.shape[1]} x {image.shape[0]} pixels but the intrinsics "
                f"say {self.width} x {self.height}.")


def KinectNfovUnbinned() -> CameraIntrinsics:
    """Azure Kinect NFOV unbinned depth mode: 640 x 576, about 75 x 65 deg, colour aligned."""
    return CameraIntrinsics()


def LoadIntrinsics(path: "str | Path") -> CameraIntrinsics:
    """Reads ``intrinsics.json`` (``fx, fy, cx, cy, width, height``)."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
        intrinsics = CameraIntrinsics(
            width=int(raw["width"]), height=int(raw["height"]), fx=float(raw["fx"]),
            fy=float(raw["fy"]), cx=float(raw["cx"]), cy=float(raw["cy"]))
    except FileNotFoundError:
        raise DrakeUsError(f"The intrinsics file {path} does not exist.") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise DrakeUsError(
            f"The intrinsics file {path} must be JSON with fx, fy, cx, cy, width, height "
            f"({type(e).__name__}: {e}).") from None
    if (intrinsics.width <= 0 or intrinsics.height <= 0 or not intrinsics.fx > 0
            or not intrinsics.fy > 0):
        raise DrakeUsError(f"The intrinsics in {path} have a non-positive size or focal length.")
    return intrinsics


def SaveIntrinsics(path: "str | Path", intrinsics: CameraIntrinsics) -> None:
    """Writes ``intrinsics.json``."""
    Path(path).write_text(json.dumps(dataclasses.asdict(intrinsics), indent=2) + "\n")


def ReadDepthPng(path: "str | Path") -> np.ndarray:
    """Reads a 16-bit depth PNG in mm (0 = invalid) -> (H, W) float32 metres, NaN invalid."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"The depth image {path} does not exist.")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DrakeUsError(f"The depth image {path} could not be read as an image.")
    if raw.ndim != 2:
        raise DrakeUsError(f"The depth image {path} has {raw.shape[2]} channels; it must be one.")
    if raw.dtype != np.uint16:
        raise DrakeUsError(
            f"The depth image {path} is {raw.dtype} but must be a 16-bit PNG in millimetres.")
    depth = raw.astype(np.float32) * np.float32(1e-3)
    depth[raw == 0] = np.nan
    return depth


def WriteDepthPng(path: "str | Path", depth_m: np.ndarray) -> None:
    """Writes (H, W) metres (NaN/inf/<=0 invalid) as a 16-bit PNG in millimetres, 0 = invalid."""
    depth = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0) & (depth < 65.535)
    mm = np.zeros(depth.shape, np.uint16)
    mm[valid] = np.round(depth[valid] * 1e3).astype(np.uint16)
    if not cv2.imwrite(str(path), mm):
        raise DrakeUsError(f"Could not write the depth image {path}.")


def ReadColor(path: "str | Path") -> np.ndarray:
    """Reads a PNG/JPEG colour image -> (H, W, 3) uint8 RGB."""
    path = Path(path)
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
    if bgr is None:
        raise DrakeUsError(f"The colour image {path} does not exist or is not an image.")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def WriteColor(path: "str | Path", rgb: np.ndarray) -> None:
    """Writes (H, W, 3|4) uint8 RGB(A) as PNG or JPEG (by suffix)."""
    rgb = np.asarray(rgb)[..., :3]
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
        raise DrakeUsError(f"Could not write the colour image {path}.")


def CleanDepth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) depth in metres with every invalid value (0, negative, inf, NaN) set to NaN."""
    depth = np.array(depth_m, dtype=np.float32).squeeze()
    if depth.ndim != 2:
        raise DrakeUsError(f"A depth image must be 2-D; got shape {np.shape(depth_m)}.")
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return depth


@dataclasses.dataclass
class RgbdFrame:
    """One registered colour + depth frame.

    color: (H, W, 3) uint8 RGB aligned to depth; depth_m: (H, W) float32 metres, NaN = invalid;
    X_BC: camera C in robot base B (a RigidTransform) or None when unknown; time_s: capture time.
    """

    color: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    X_BC: object = None
    time_s: float = 0.0


@dataclasses.dataclass
class DepthNoiseModel:
    """Azure-Kinect-like depth errors added to a renderer's ideal depth (a sensor model).

    Per valid pixel at ideal depth z (m): z' = z + N(0, sigma(z)), sigma(z) = sigma_0_m +
    sigma_quadratic_per_m * z^2 (time-of-flight noise grows with distance; about 1 mm at 1 m,
    in line with published Azure Kinect NFOV measurements), then rounded to whole millimetres as
    the sensor's uint16 output is. Pixels become invalid (the Kinect's 0) when: outside
    [min_range_m, max_range_m] (NFOV unbinned operating range); at random with probability
    dropout_probability (multipath/low-IR speckle); and with probability edge_dropout_probability
    where the ideal depth jumps by more than edge_jump_m inside a 3 x 3 window (mixed pixels at
    silhouettes, which the Kinect invalidates).
    """

    # Constant part of the axial noise standard deviation, metres.
    sigma_0_m: float = 0.0005
    # Depth-dependent part: sigma grows by this much per metre squared of depth, metres / m^2.
    sigma_quadratic_per_m: float = 0.0005
    # Round to this step, metres (the Kinect reports whole millimetres); 0 disables.
    quantum_m: float = 0.001
    # Probability that any valid pixel drops out, independently.
    dropout_probability: float = 0.01
    # Probability that a pixel at a depth discontinuity drops out.
    edge_dropout_probability: float = 0.5
    # A 3 x 3 depth range above this marks a discontinuity, metres.
    edge_jump_m: float = 0.02
    # Nearest valid depth, metres (NFOV unbinned: 0.5 m).
    min_range_m: float = 0.5
    # Farthest valid depth, metres (NFOV unbinned: 3.86 m).
    max_range_m: float = 3.86

    def Apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W) ideal depth (metres, invalid NaN/inf/0) -> noisy depth, invalid NaN."""
        depth = CleanDepth(depth_m).astype(np.float64)
        valid = np.isfinite(depth)
        out = depth + rng.standard_normal(depth.shape) * (
            self.sigma_0_m + self.sigma_quadratic_per_m * np.nan_to_num(depth) ** 2)
        if self.quantum_m > 0:
            # The same float32 product ReadDepthPng forms, so a recorded frame replays bit-exact.
            steps = np.round(np.nan_to_num(out) / self.quantum_m)
            out = steps.astype(np.float32) * np.float32(self.quantum_m)
        drop = ~valid | (depth < self.min_range_m) | (depth > self.max_range_m)
        drop |= rng.random(depth.shape) < self.dropout_probability
        if self.edge_dropout_probability > 0:
            filled = np.where(valid, depth, 0.0).astype(np.float32)
            kernel = np.ones((3, 3), np.uint8)
            far = np.where(valid, depth, np.inf).astype(np.float32)
            hi = cv2.dilate(filled, kernel)
            lo = cv2.erode(far, kernel)
            edge = (hi - lo) > self.edge_jump_m
            drop |= edge & (rng.random(depth.shape) < self.edge_dropout_probability)
        out = out.astype(np.float32)
        out[drop] = np.nan
        return out


class ReplaySource:
    """Plays a recorded folder: ``intrinsics.json``, ``depth_*.png``, ``color_*.png|jpg``.

    Optional ``X_BC.yaml`` (a calibration file, see ``drake_us.calibration``) gives ``X_BC``.
    Frames are ordered by file name; ``times.json`` (a list of seconds), when present, gives times.
    """

    def __init__(self, folder: "str | Path"):
        self._folder = Path(folder)
        if not self._folder.is_dir():
            raise DrakeUsError(f"The recording folder {self._folder} does not exist.")
        self.intrinsics = LoadIntrinsics(self._folder / "intrinsics.json")
        self._depths = sorted(self._folder.glob("depth_*.png"))
        if not self._depths:
            raise DrakeUsError(f"The recording folder {self._folder} has no depth_*.png frames.")
        self._colors = []
        for depth_path in self._depths:
            stem = depth_path.stem.replace("depth_", "color_", 1)
            found = [self._folder / (stem + s) for s in (".png", ".jpg", ".jpeg")]
            found = [p for p in found if p.is_file()]
            self._colors.append(found[0] if found else None)
        times_path = self._folder / "times.json"
        self._times = (json.loads(times_path.read_text()) if times_path.is_file()
                       else [float(i) for i in range(len(self._depths))])
        self.X_BC = None
        calib = self._folder / "X_BC.yaml"
        if calib.is_file():
            from drake_us.calibration import LoadCalibration
            self.X_BC = LoadCalibration(calib).X

    def __len__(self) -> int:
        return len(self._depths)

    def Frame(self, index: int) -> RgbdFrame:
        """The index-th frame (0-based)."""
        if not 0 <= index < len(self._depths):
            raise DrakeUsError(f"Frame {index} is outside the recording (0..{len(self) - 1}).")
        depth = ReadDepthPng(self._depths[index])
        self.intrinsics.CheckImage(depth, f"depth image {self._depths[index].name}")
        if self._colors[index] is not None:
            color = ReadColor(self._colors[index])
            self.intrinsics.CheckImage(color, f"colour image {self._colors[index].name}")
        else:
            color = np.zeros(depth.shape + (3,), np.uint8)
        return RgbdFrame(color=color, depth_m=depth, intrinsics=self.intrinsics, X_BC=self.X_BC,
                         time_s=float(self._times[index]))


class FrameRecorder:
    """Writes frames to a folder that :class:`ReplaySource` plays back."""

    def __init__(self, folder: "str | Path", intrinsics: CameraIntrinsics, *, X_BC=None,
                 color_format: str = "png"):
        self._folder = Path(folder)
        self._folder.mkdir(parents=True, exist_ok=True)
        self._intrinsics = intrinsics
        self._format = color_format
        self._times: list[float] = []
        SaveIntrinsics(self._folder / "intrinsics.json", intrinsics)
        if X_BC is not None:
            from drake_us.calibration import Calibration, SaveCalibration
            SaveCalibration(self._folder / "X_BC.yaml", Calibration(
                X=X_BC, parent="B", child="C", method="copied from the camera source at recording"))

    def Write(self, frame: RgbdFrame) -> int:
        """Appends one frame; returns its index."""
        index = len(self._times)
        self._intrinsics.CheckImage(frame.depth_m, "depth image")
        WriteDepthPng(self._folder / f"depth_{index:06d}.png", frame.depth_m)
        WriteColor(self._folder / f"color_{index:06d}.{self._format}", frame.color)
        self._times.append(float(frame.time_s))
        (self._folder / "times.json").write_text(json.dumps(self._times) + "\n")
        return index


class AzureKinectSource:
    """A live Azure Kinect (NFOV unbinned depth, colour transformed to depth) through ``pyk4a``.

    ``pyk4a`` is an optional extra (``pip install drake_us[kinect]``); it is imported here only.
    Not covered by the default tests (needs the device).
    """

    def __init__(self, *, device_id: int = 0, X_BC=None):
        try:
            import pyk4a  # noqa: PLC0415 (optional extra, imported lazily)
        except ImportError:
            raise DrakeUsError(
                "The live Azure Kinect source needs the optional package pyk4a "
                "(pip install pyk4a, with the Azure Kinect SDK).") from None
        self._pyk4a = pyk4a
        self._device = pyk4a.PyK4A(pyk4a.Config(
            color_resolution=pyk4a.ColorResolution.RES_720P,
            depth_mode=pyk4a.DepthMode.NFOV_UNBINNED, synchronized_images_only=True),
            device_id=device_id)
        self._device.start()
        calib = self._device.calibration
        K = calib.get_camera_matrix(pyk4a.CalibrationType.DEPTH)
        self.intrinsics = CameraIntrinsics(width=640, height=576, fx=float(K[0, 0]),
                                           fy=float(K[1, 1]), cx=float(K[0, 2]),
                                           cy=float(K[1, 2]))
        self.X_BC = X_BC

    def Frame(self) -> RgbdFrame:
        """Grabs the next capture; colour is warped into the depth camera."""
        capture = self._device.get_capture()
        if capture.depth is None or capture.transformed_color is None:
            raise DrakeUsError("The Azure Kinect returned a capture without depth or colour.")
        depth = capture.depth.astype(np.float32) * 1e-3
        depth[capture.depth == 0] = np.nan
        color = cv2.cvtColor(capture.transformed_color[..., :3], cv2.COLOR_BGR2RGB)
        return RgbdFrame(color=color, depth_m=depth, intrinsics=self.intrinsics, X_BC=self.X_BC,
                         time_s=capture.depth_timestamp_usec * 1e-6)

    def Close(self) -> None:
        self._device.stop()

"""What the scan draws in Meshcat beside the station: the camera's cloud, the planned and executed
probe paths, and the live ultrasound image as a textured quad in its image plane under the probe.

Plain functions on numpy arrays (callable from a LeafSystem's publish event or a simulator
monitor). Points are in the world frame W (the station's robot base B coincides with W), metres.

The ultrasound quad: pydrake's Meshcat takes a ``Mesh`` built from an ``InMemoryMesh`` (an OBJ with
its MTL and the PNG texture as supporting files, all in memory); Meshcat ships the texture to the
browser as a ``data:`` URI, so a static page (``replay.html``) keeps it. Objects are not animated by
Meshcat recordings, so :class:`UltrasoundImageDrawer` also keeps one quad per keyframe period
whose ``visible`` property is recorded: the replay shows the image changing at that rate.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat, Rgba
from pydrake.math import RigidTransform

from drake_us.errors import DrakeUsError

ROOT_PATH = "/drake_us"
CAMERA_CLOUD_PATH = f"{ROOT_PATH}/camera_cloud"
PLANNED_PATH_PATH = f"{ROOT_PATH}/planned_path"
EXECUTED_PATH_PATH = f"{ROOT_PATH}/executed_path"
ULTRASOUND_PATH = f"{ROOT_PATH}/ultrasound"
# The quad redrawn at every image for the live view; WriteReplayHtml(live_only_paths=...) drops it.
LIVE_ULTRASOUND_PATH = f"{ULTRASOUND_PATH}/live"
REPLAY_ULTRASOUND_PATH = f"{ULTRASOUND_PATH}/replay"

PLANNED_RGBA = Rgba(0.1, 0.45, 0.95, 1.0)
EXECUTED_RGBA = Rgba(0.9, 0.1, 0.1, 1.0)
CLOUD_RGBA = Rgba(0.2, 0.8, 0.9, 1.0)


def SetScanView(meshcat: Meshcat, *, camera_in_world=(1.55, -0.95, 0.85),
                target_in_world=(0.5, -0.1, 0.15)) -> None:
    """Points Meshcat's camera at the work cell (robot, table and arm fill the view; W, metres).
    The static page keeps this view."""
    meshcat.SetCameraPose(np.asarray(camera_in_world, dtype=float), np.asarray(target_in_world, dtype=float))


def _Points(p: np.ndarray, what: str) -> np.ndarray:
    """(N, 3) finite points as the (3, N) Fortran array Meshcat takes; NaN rows are dropped."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DrakeUsError(f"the {what} must be an (N, 3) array of points, got shape {p.shape}.")
    p = p[np.all(np.isfinite(p), axis=1)]
    return np.asfortranarray(p.T)


def DrawPointCloud(meshcat: Meshcat, p_WC: np.ndarray, rgb: np.ndarray | None = None, *,
                   path: str = CAMERA_CLOUD_PATH, point_size_m: float = 0.002,
                   rgba: Rgba = CLOUD_RGBA, max_points: int = 60000, seed: int = 0) -> int:
    """Draws points ``p_WC`` (N, 3) in W (metres; non-finite rows dropped) with colours ``rgb``
    (N, 3) uint8 or a single ``rgba``; at most ``max_points`` (a fixed random subset, to keep the
    page light). Returns the number of points drawn."""
    from pydrake.perception import BaseField, Fields, PointCloud

    p = np.asarray(p_WC, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DrakeUsError(f"the camera cloud must be an (N, 3) array of points, got shape {p.shape}.")
    keep = np.flatnonzero(np.all(np.isfinite(p), axis=1))
    if len(keep) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(keep, max_points, replace=False))
    fields = BaseField.kXYZs | (BaseField.kRGBs if rgb is not None else 0)
    cloud = PointCloud(len(keep), Fields(fields))
    cloud.mutable_xyzs()[:] = p[keep].T
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != p.shape:
            raise DrakeUsError(f"the cloud's colours must be (N, 3) like its points {p.shape}, got {rgb.shape}.")
        cloud.mutable_rgbs()[:] = np.clip(rgb[keep], 0, 255).astype(np.uint8).T
    meshcat.SetObject(path, cloud, point_size=float(point_size_m), rgba=rgba)
    return len(keep)


def DrawPath(meshcat: Meshcat, p_WP: np.ndarray, *, path: str = PLANNED_PATH_PATH,
             rgba: Rgba = PLANNED_RGBA, line_width: float = 3.0) -> None:
    """Draws the polyline through probe-tip positions ``p_WP`` (N, 3) in W, metres (the planned
    path by default; pass ``path=EXECUTED_PATH_PATH, rgba=EXECUTED_RGBA`` for the executed one).
    Fewer than two finite points draw nothing."""
    p = _Points(p_WP, "path")
    if p.shape[1] < 2:
        return
    meshcat.SetLine(path, p, line_width=float(line_width), rgba=rgba)


class ExecutedPathTrace:
    """The probe tip's trail, redrawn every ``redraw_every`` new points (a line object is resent
    whole on each redraw, so not at every control step). Points closer than ``min_step_m`` to
    the previous one are skipped."""

    def __init__(self, meshcat: Meshcat, *, path: str = EXECUTED_PATH_PATH, rgba: Rgba = EXECUTED_RGBA,
                 min_step_m: float = 5e-4, redraw_every: int = 20, line_width: float = 3.0):
        self._meshcat = meshcat
        self._path, self._rgba, self._width = path, rgba, line_width
        self._min_step_m = float(min_step_m)
        self._redraw_every = max(1, int(redraw_every))
        self._points: list[np.ndarray] = []
        self._since_draw = 0

    @property
    def points(self) -> np.ndarray:
        """(N, 3) the points kept so far, W, metres."""
        return np.array(self._points).reshape(-1, 3)

    def Add(self, p_WP) -> None:
        p = np.asarray(p_WP, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            return
        if self._points and np.linalg.norm(p - self._points[-1]) < self._min_step_m:
            return
        self._points.append(p)
        self._since_draw += 1
        if self._since_draw >= self._redraw_every:
            self.Draw()

    def Draw(self) -> None:
        """Draws every point kept so far (call at the end so the last ones show)."""
        self._since_draw = 0
        DrawPath(self._meshcat, self.points, path=self._path, rgba=self._rgba, line_width=self._width)


def UltrasoundTexture(frame: np.ndarray, mask: np.ndarray | None = None, *,
                      contour_bgr=(0, 220, 0)) -> np.ndarray:
    """(H, W, 3) uint8 BGR image of a grey B-mode ``frame`` (H, W) uint8 with the outline of
    ``mask`` (H, W, nonzero = artery) drawn in ``contour_bgr``."""
    import cv2

    frame = np.asarray(frame)
    if frame.ndim != 2 or frame.dtype != np.uint8:
        raise DrakeUsError(f"an ultrasound frame must be (H, W) uint8, got {frame.shape} {frame.dtype}.")
    image = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if mask is not None:
        m = (np.asarray(mask) > 0).astype(np.uint8)
        if m.shape != frame.shape:
            raise DrakeUsError(f"the mask {m.shape} must match the frame {frame.shape}.")
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(image, contours, -1, contour_bgr, 1)
    return image


def UltrasoundQuadMesh(image_bgr: np.ndarray, pixel_spacing_m, *, name: str = "us"):
    """A pydrake ``Mesh`` (in memory: OBJ + MTL + PNG) of the image plane in the image frame I:
    pixel (column u, row v) covers [u sx, (u+1) sx] x [v sy, (v+1) sy] at z = 0, as in the frame
    folder's ``image.json``; textured with ``image_bgr`` (H, W, 3) or (H, W) uint8. Both faces are
    drawn (the back one mirrored) so the image shows from either side."""
    import cv2
    from pydrake.common import MemoryFile
    from pydrake.geometry import InMemoryMesh, Mesh

    H, W = np.asarray(image_bgr).shape[:2]
    sx, sy = (float(s) for s in pixel_spacing_m)
    if not (sx > 0 and sy > 0):
        raise DrakeUsError(f"the pixel spacing must be two positive lengths, got {pixel_spacing_m}.")
    ok, png = cv2.imencode(".png", np.asarray(image_bgr))
    if not ok:
        raise DrakeUsError("could not encode the ultrasound texture as PNG.")
    w, h = W * sx, H * sy
    # OBJ texture v runs up the image; row 0 (v = 0 in I) is the image's top, so vt v = 1.
    obj = (f"mtllib {name}.mtl\n"
           f"v 0 0 0\nv {w:.9g} 0 0\nv {w:.9g} {h:.9g} 0\nv 0 {h:.9g} 0\n"
           "vt 0 1\nvt 1 1\nvt 1 0\nvt 0 0\n"
           "vn 0 0 1\nvn 0 0 -1\n"
           f"usemtl {name}\n"
           "f 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n"
           "f 1/1/2 3/3/2 2/2/2\nf 1/1/2 4/4/2 3/3/2\n")
    # Full ambient and no specular: the grey levels stay close to the image's whatever the light.
    mtl = f"newmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Ka {name}.png\nmap_Kd {name}.png\n"
    mesh = InMemoryMesh(mesh_file=MemoryFile(obj, ".obj", f"{name}.obj"),
                        supporting_files={f"{name}.mtl": MemoryFile(mtl, ".mtl", f"{name}.mtl"),
                                          f"{name}.png": MemoryFile(png.tobytes(), ".png", f"{name}.png")})
    return Mesh(mesh)


def SetUltrasoundImage(meshcat: Meshcat, frame: np.ndarray, X_WI: RigidTransform, pixel_spacing_m, *,
                       mask: np.ndarray | None = None, path: str = LIVE_ULTRASOUND_PATH,
                       time_in_recording: float | None = None) -> None:
    """Draws ``frame`` (H, W) uint8 (with ``mask``'s outline) as a textured quad at its image
    frame I's pose ``X_WI`` in W (X_WI = X_WP X_PI), replacing what was at ``path``."""
    meshcat.SetObject(path, UltrasoundQuadMesh(UltrasoundTexture(frame, mask), pixel_spacing_m))
    if time_in_recording is None:
        meshcat.SetTransform(path, X_WI)
    else:
        meshcat.SetTransform(path, X_WI, time_in_recording)


class UltrasoundImageDrawer:
    """The live ultrasound quad plus keyframes a recording can replay.

    ``Draw`` redraws the live quad (``LIVE_ULTRASOUND_PATH``) at most every ``live_period_s``
    and, every ``keyframe_period_s``, adds a quad under ``REPLAY_ULTRASOUND_PATH`` whose
    ``visible`` property is recorded on from its time to the next keyframe's. Call
    ``Finish(t_end)`` when the simulation ends, then ``WriteReplayHtml(...,
    live_only_paths=(LIVE_ULTRASOUND_PATH,))`` so the page shows only the keyframes. Times are
    simulation seconds; a ``Draw`` earlier than the previous one is ignored.

    Why ``Finish``: Meshcat plays each object's track as its own looping clip as long as its last
    key, so every keyframe's track must end with the recording, or an early one would loop (and
    show) on its own period.
    """

    def __init__(self, meshcat: Meshcat, pixel_spacing_m, *, live_period_s: float = 1 / 15,
                 keyframe_period_s: float = 0.5, keyframe_max_px: int = 128, record: bool = True):
        self._meshcat = meshcat
        self._spacing = tuple(float(s) for s in pixel_spacing_m)
        self._live_period_s = float(live_period_s)
        self._keyframe_period_s = float(keyframe_period_s)
        self._record = record
        # Keyframe textures are shrunk to this many pixels on their longer side: each is inlined
        # in the page (a 256 x 256 speckle frame costs about 340 kB there, 128 x 128 a quarter).
        self._keyframe_max_px = int(keyframe_max_px)
        self._last_live_s = -np.inf
        self._last_key_s = -np.inf
        self._t_last = -np.inf
        self.keyframes = 0

    def Draw(self, t: float, frame: np.ndarray, X_WI: RigidTransform, mask: np.ndarray | None = None) -> None:
        t = float(t)
        if t < self._t_last:
            return
        self._t_last = t
        if t - self._last_live_s >= self._live_period_s:
            self._last_live_s = t
            SetUltrasoundImage(self._meshcat, frame, X_WI, self._spacing, mask=mask)
        if self._record and t - self._last_key_s >= self._keyframe_period_s:
            self._last_key_s = t
            m = self._meshcat
            path = f"{REPLAY_ULTRASOUND_PATH}/{self.keyframes:05d}"
            texture, spacing = self._KeyframeTexture(frame, mask)
            m.SetObject(path, UltrasoundQuadMesh(texture, spacing))
            m.SetTransform(path, X_WI)
            # Hidden from the replay's start until its own time; the previous one hides then.
            m.SetProperty(path, "visible", False, 0.0)
            m.SetProperty(path, "visible", True, t)
            if self.keyframes > 0:
                m.SetProperty(f"{REPLAY_ULTRASOUND_PATH}/{self.keyframes - 1:05d}", "visible", False, t)
            self.keyframes += 1

    def _KeyframeTexture(self, frame, mask) -> tuple[np.ndarray, tuple[float, float]]:
        """The keyframe's texture, shrunk to ``keyframe_max_px`` (the outline drawn after
        shrinking, so it stays one crisp pixel), and its pixel spacing (the quad keeps its size)."""
        import cv2

        frame = np.asarray(frame)
        H, W = frame.shape[:2]
        scale = self._keyframe_max_px / max(H, W)
        if scale < 1:
            size = (max(1, round(W * scale)), max(1, round(H * scale)))
            frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
            if mask is not None:
                mask = cv2.resize((np.asarray(mask) > 0).astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5
        h, w = frame.shape[:2]
        return UltrasoundTexture(frame, mask), (self._spacing[0] * W / w, self._spacing[1] * H / h)

    def Finish(self, t_end_s: float) -> None:
        """Ends every keyframe's ``visible`` track at ``t_end_s`` (the recording's last time, s):
        the last keyframe stays on, the others off."""
        if not self._record:
            return
        t = max(float(t_end_s), self._t_last)
        for k in range(self.keyframes):
            self._meshcat.SetProperty(f"{REPLAY_ULTRASOUND_PATH}/{k:05d}", "visible", k == self.keyframes - 1, t)

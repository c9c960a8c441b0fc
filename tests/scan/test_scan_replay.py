"""replay.html (Meshcat's recording as a static page) and the scan's Meshcat drawings."""

import base64
import math
import re

import cv2
import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.scan import meshcat_scene
from drake_us.scan.replay import XR_ONLY_URLS, RemoteLoads


def _Commands(html: str) -> list[bytes]:
    """The msgpack commands a static Meshcat page replays on load (base64 data: URIs)."""
    return [base64.b64decode(s) for s in
            re.findall(r'fetch\("data:application/octet-binary;base64,([^"]+)"', html)]


def test_replay_page_is_self_contained_and_animated(station_replay):
    path, _, drawer = station_replay
    html = path.read_text()
    assert RemoteLoads(html) == []
    commands = _Commands(html)
    # The robot's links and the arm were drawn, and the recording is the page's animation.
    assert any(b"/drake/illustration/iiwa/iiwa_link_7" in c for c in commands)
    assert any(b"/drake/illustration/patient" in c for c in commands)
    (animation,) = [c for c in commands if b"set_animation" in c]
    assert b"iiwa_link_7" in animation and b"visible" in animation
    # One textured quad per keyframe, its PNG inlined; the live-only quad was dropped.
    assert drawer.keyframes == 4
    for k in range(drawer.keyframes):
        (quad,) = [c for c in commands if f"{meshcat_scene.REPLAY_ULTRASOUND_PATH}/{k:05d}".encode() in c
                   and b"set_object" in c]
        # The texture shrunk to 128 px, the quad still the 256-pixel image's 38.4 mm x 45 mm.
        png = re.search(rb"data:image/png;base64,([A-Za-z0-9+/=]+)", quad).group(1)
        texture = cv2.imdecode(np.frombuffer(base64.b64decode(png), np.uint8), cv2.IMREAD_UNCHANGED)
        assert texture.shape == (128, 128, 3)
        assert b"v 0.0384 0.045056 0" in quad
    assert not any(meshcat_scene.LIVE_ULTRASOUND_PATH.encode() in c for c in commands)
    assert any(meshcat_scene.CAMERA_CLOUD_PATH.encode() in c for c in commands)
    assert any(meshcat_scene.EXECUTED_PATH_PATH.encode() in c for c in commands)


def test_replay_shows_one_ultrasound_keyframe_at_a_time(station_replay):
    msgpack = pytest.importorskip("msgpack", reason="msgpack comes with the 'dask' extra")
    path, _, drawer = station_replay
    commands = [msgpack.unpackb(c, raw=False, strict_map_key=False) for c in _Commands(path.read_text())]
    (animation,) = [c for c in commands if c.get("type") == "set_animation"]
    fps = 32  # StartReplayRecording's default key rate
    tracks = {a["path"]: a["clip"]["tracks"] for a in animation["animations"]}
    for k in range(drawer.keyframes):
        (track,) = tracks[f"{meshcat_scene.REPLAY_ULTRASOUND_PATH}/{k:05d}"]
        keys = [(key["time"], key["value"]) for key in track["keys"]]
        # Keyframes were drawn at t = 0.1 k s: on from its own time, off at the next one's
        # (Meshcat keys time t at frame floor(t fps)).
        expected = [(0, k == 0)] + ([(math.floor(0.1 * k * fps), True)] if k else [])
        if k + 1 < drawer.keyframes:
            expected.append((math.floor(0.1 * (k + 1) * fps), False))
        # Each track ends with the recording (0.3 s), or Meshcat would loop it on its own.
        if expected[-1][0] < math.floor(0.3 * fps):
            expected.append((math.floor(0.3 * fps), k == drawer.keyframes - 1))
        assert keys == expected


def test_remote_loads_finds_what_a_page_would_fetch():
    assert RemoteLoads('<script src="https://cdn.example.org/three.js"></script>') == \
        ["https://cdn.example.org/three.js"]
    assert RemoteLoads('<link rel="stylesheet" href="//fonts.example.org/a.css">') == ["//fonts.example.org/a.css"]
    assert RemoteLoads('x = fetch("http://example.org/a.bin")') == ["http://example.org/a.bin"]
    assert RemoteLoads("body { background: url('https://example.org/b.png') }") == ["https://example.org/b.png"]
    assert RemoteLoads(f'path="{XR_ONLY_URLS[0]}"; <img src="data:image/png;base64,AAAA">') == []


def test_ultrasound_quad_spans_the_image_plane():
    frame = np.zeros((20, 10), np.uint8)
    mask = np.zeros((20, 10), np.uint8)
    mask[5:10, 3:6] = 1
    texture = meshcat_scene.UltrasoundTexture(frame, mask)
    assert texture.shape == (20, 10, 3)
    assert (texture[5:10, 3:6] == (0, 220, 0)).all(axis=2).sum() == 12  # the outline, not the inside
    mesh = meshcat_scene.UltrasoundQuadMesh(texture, [1e-3, 2e-3])
    files = mesh.source().in_memory()
    assert files.supporting_files["us.png"].contents()[:4] == b"\x89PNG"
    obj = files.mesh_file.contents()
    obj = obj.decode() if isinstance(obj, bytes) else obj
    v = np.array([[float(x) for x in line.split()[1:]] for line in obj.splitlines() if line.startswith("v ")])
    assert v.max(0) == pytest.approx([10e-3, 40e-3, 0.0])  # W sx by H sy, in the plane z = 0 of I
    with pytest.raises(DrakeUsError):
        meshcat_scene.UltrasoundTexture(np.zeros((4, 4)), None)  # not uint8
    with pytest.raises(DrakeUsError):
        meshcat_scene.UltrasoundQuadMesh(texture, [0.0, 1e-3])


def test_cloud_and_paths(station_replay):
    _, meshcat, _ = station_replay
    p = np.random.default_rng(1).normal(size=(500, 3))
    p[:10] = np.nan
    assert meshcat_scene.DrawPointCloud(meshcat, p, path="/test/cloud") == 490
    assert meshcat_scene.DrawPointCloud(meshcat, p, path="/test/cloud", max_points=100) == 100
    rgb = np.full((500, 3), 200, np.uint8)
    assert meshcat_scene.DrawPointCloud(meshcat, p, rgb, path="/test/cloud") == 490
    with pytest.raises(DrakeUsError):
        meshcat_scene.DrawPointCloud(meshcat, p[:, :2])
    meshcat_scene.DrawPath(meshcat, np.array([[0, 0, 0], [0.1, 0, 0]]), path="/test/line")
    assert meshcat.HasPath("/test/line")
    trace = meshcat_scene.ExecutedPathTrace(meshcat, path="/test/trace", min_step_m=0.01, redraw_every=2)
    for x in (0.0, 0.001, 0.02, 0.05, np.nan):
        trace.Add([x, 0.0, 0.0])
    assert trace.points[:, 0].tolist() == [0.0, 0.02, 0.05]
    assert meshcat.HasPath("/test/trace")

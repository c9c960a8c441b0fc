"""Meshcat's recording of a scan as one self-contained static page (``RUN/replay.html``).

    meshcat = StartMeshcat()
    ... build the Diagram with a MeshcatVisualizer on ``meshcat`` ...
    StartReplayRecording(meshcat)
    simulator.AdvanceTo(t_end)
    WriteReplayHtml(meshcat, run_dir / "replay.html")

The recording holds what Meshcat animations can hold: transforms (the robot's links, every
``SetTransform`` given a ``time_in_recording``) and properties (``visible`` ...). Objects
(``SetObject``: a point cloud, a line, a textured quad) are not animated; the page shows each
object as it was last set, so draw anything that should change over the replay as several objects
whose ``visible`` property is recorded (see
:class:`drake_us.scan.meshcat_scene.UltrasoundImageDrawer`).

``Meshcat.StaticHtml()`` inlines meshcat's JavaScript and every asset (meshes, textures as
``data:`` URIs); the page loads nothing from the network. Its bundled three.js names one remote
address, the WebXR controller-profile CDN, which is only fetched when a VR/AR session starts
(:data:`XR_ONLY_URLS`); :func:`RemoteLoads` finds anything a page would fetch on opening.
"""

from __future__ import annotations

import re
from pathlib import Path

from pydrake.geometry import Meshcat

from drake_us.errors import DrakeUsError

# Addresses in meshcat's bundle that are only contacted inside an immersive (WebXR) session.
XR_ONLY_URLS = ("https://cdn.jsdelivr.net/npm/@webxr-input-profiles/assets@1.0/dist/profiles",)

# Attribute / call forms that make a browser fetch on page load: <script src>, <link href>,
# <img src>, <iframe src>, CSS url(...) and @import, fetch(...), ES module imports.
_LOAD_PATTERNS = (
    r"""<(?:script|img|iframe|source|video|audio|embed)\b[^>]*\bsrc\s*=\s*["']?((?:https?:)?//[^"'\s>]+)""",
    r"""<link\b[^>]*\bhref\s*=\s*["']?((?:https?:)?//[^"'\s>]+)""",
    r"""url\(\s*["']?((?:https?:)?//[^"')\s]+)""",
    r"""@import\s+["']((?:https?:)?//[^"']+)""",
    r"""\bfetch\(\s*["'`]((?:https?:)?//[^"'`]+)""",
    r"""\bimport\s*(?:[\w{}\s,*]+from\s*)?["']((?:https?:)?//[^"']+)""",
)


def RemoteLoads(html: str) -> list[str]:
    """Remote addresses (http, https, protocol-relative) that ``html`` would fetch when opened,
    leaving out :data:`XR_ONLY_URLS`; empty for a page that opens offline."""
    found = []
    for pattern in _LOAD_PATTERNS:
        found += re.findall(pattern, html, flags=re.IGNORECASE)
    return sorted({u for u in found if not any(u.startswith(x) for x in XR_ONLY_URLS)})


def StartReplayRecording(meshcat: Meshcat, *, frames_per_second: float = 32.0) -> None:
    """Starts recording every timed ``SetTransform`` / ``SetProperty`` (the MeshcatVisualizer
    passes the simulation time) into Meshcat's animation, still drawing live.

    ``frames_per_second`` is the animation's key rate; a MeshcatVisualizer publishing faster than
    this (default 64 Hz) is sampled down to it, which keeps a one-minute scan's page to a few MB.
    Any earlier recording is dropped.
    """
    if not frames_per_second > 0:
        raise DrakeUsError(f"the replay's frames_per_second must be positive, got {frames_per_second}.")
    meshcat.DeleteRecording()
    meshcat.StartRecording(frames_per_second=float(frames_per_second),
                           set_visualizations_while_recording=True)


def WriteReplayHtml(meshcat: Meshcat, path, *, live_only_paths: tuple[str, ...] = (),
                    loop: bool = True) -> Path:
    """Stops the recording, publishes it as the scene's animation and writes Meshcat's static page
    to ``path`` (self-contained; opens offline). Returns the path.

    ``live_only_paths`` are deleted from the scene first (objects only meant for the live view,
    e.g. the ultrasound quad redrawn at the frame rate); ``loop`` repeats the replay.
    """
    from pydrake.geometry import MeshcatAnimation

    meshcat.StopRecording()
    animation = meshcat.get_mutable_recording()
    animation.set_autoplay(True)
    animation.set_loop_mode(MeshcatAnimation.LoopMode.kLoopRepeat if loop
                            else MeshcatAnimation.LoopMode.kLoopOnce)
    animation.set_repetitions(1_000_000 if loop else 1)
    meshcat.PublishRecording()
    for p in live_only_paths:
        meshcat.Delete(p)
    html = meshcat.StaticHtml()
    remote = RemoteLoads(html)
    if remote:
        # Never expected from Drake's bundle; a page that needs the network is not a replay.
        raise DrakeUsError(f"Meshcat's static page would fetch {remote[0]} (not self-contained).")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html)
    return path

"""Headless Chromium screenshots of the scan's pages and what is drawn in them (test helper)."""

import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np


def FindChromium() -> str | None:
    """Debian's ``chromium`` (installed by ``make chromium``, which ``make test`` runs)."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def Screenshot(chromium: str, page: Path, png: Path, *, profile: Path, size=(1280, 800)) -> np.ndarray:
    """Renders ``page`` (a local file) headless with software WebGL and returns the screenshot
    (H, W, 3) BGR. ``--virtual-time-budget`` lets the page run 5 s of virtual time before the
    shot: Meshcat decodes textures (the ultrasound quads) asynchronously, and a shot at load time
    shows them black. (It never settles on a live Meshcat server's page; the static pages finish.)

    Every network request goes to a proxy that is not there (port 9, loopback excluded from the
    bypass list), so a page that draws here draws offline."""
    command = [chromium, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--no-first-run", f"--user-data-dir={profile}", "--timeout=15000", "--virtual-time-budget=5000",
               f"--screenshot={png}",
               "--proxy-server=http://127.0.0.1:9", "--proxy-bypass-list=<-loopback>",
               f"--window-size={size[0]},{size[1]}", Path(page).resolve().as_uri()]
    done = subprocess.run(command, capture_output=True, text=True, timeout=90)
    image = cv2.imread(str(png))
    assert image is not None, f"chromium wrote no screenshot (rc {done.returncode}): {done.stderr[-2000:]}"
    return image


def _Hsv(image_bgr: np.ndarray):
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV).astype(int)  # H in [0, 180), S and V in [0, 255]
    return hsv[..., 0], hsv[..., 1], hsv[..., 2]


def IiwaOrangeFraction(image_bgr: np.ndarray) -> float:
    """Fraction of pixels of the iiwa's orange links (rgba 0.95 0.5 0.05, lit): hue 24-40 deg,
    saturated. The table's brown (S < 0.66) and the skin (S < 0.4) stay out."""
    h, s, v = _Hsv(image_bgr)
    return float(((h >= 12) & (h <= 20) & (s >= 180) & (v >= 120)).mean())


def SkinFraction(image_bgr: np.ndarray) -> float:
    """Fraction of pixels of the patient's skin (diffuse 0.87 0.68 0.57, lit): hue 18-28 deg,
    saturation 0.14-0.39, bright. Measured on the station's replay: the arm's pixels fall
    there, the table's (more saturated, yellower) and the iiwa's do not."""
    h, s, v = _Hsv(image_bgr)
    return float(((h >= 9) & (h <= 14) & (s >= 35) & (s <= 100) & (v >= 120)).mean())


def ColourFraction(image_bgr: np.ndarray, rgb, tolerance: int = 12) -> float:
    """Fraction of pixels within ``tolerance`` (each channel) of ``rgb`` (0-255)."""
    target = np.array(rgb[::-1], dtype=int)
    return float((np.abs(image_bgr.astype(int) - target).max(axis=2) <= tolerance).mean())

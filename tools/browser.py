"""The recording as a user sees it: Rerun's own web viewer in headless Chromium (a tool
of the tests and the docs, not of the package: the live modes never load it).

One code path for the README picture (``docs/screenshot.py``) and the browser test
(``tests/test_viewer.py``):

1. ``serve_recording(rrd)`` serves the ``.rrd`` with the web viewer that ships in the
   rerun-sdk wheel (``rerun --serve-web --bind 127.0.0.1``, free ports, analytics off);
2. ``browser()`` starts Debian's Chromium headless through Selenium and Debian's
   ``chromium-driver`` (no browser download: both are given by path), with WebGL on
   SwiftShader (software, no GPU);
3. ``capture(driver, url)`` opens the viewer and takes screenshots until something is
   drawn (``nothing_drawn`` is false) and the picture stopped changing (the recording
   has streamed in and been drawn); ``welcome_url`` gives the same viewer's welcome
   screen, the picture every view must differ from;
4. ``layout_checks(image)`` reads the embedded blueprint's layout off the picture:
   3D view, both camera views, the error plot (``drive_sim.output.record.blueprint``).

Everything listens on 127.0.0.1 only. Each process is started in its own session and
stopped through its process group, by the pid started here (the ``rerun`` wrapper's
viewer binary, Chromium's helper processes included).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from drive_sim.output.rerun_server import free_port, rerun_cli, stop_group, viewer_url, wait_port  # noqa: E402,F401

CHROMIUM = "/usr/bin/chromium"  # Debian package chromium
CHROMEDRIVER = "/usr/bin/chromedriver"  # Debian package chromium-driver
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--mute-audio",
    # WebGL without a GPU: ANGLE on SwiftShader (the viewer is asked for WebGL by its URL).
    # Not --disable-gpu: that turns WebGL off and the viewer draws nothing.
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
)
WINDOW_PX = (1600, 1000)  # browser viewport (width, height) [px]
POLL_S = 1.0  # time between screenshots while waiting for the viewer [s]
SETTLED_DIFF = 1.0  # two screenshots this close (mean |difference| in grey levels) = settled
TOP_BAR_PX = 36  # the viewer's top bar [px]
TIME_PANEL_PX = 28  # the collapsed time panel at the bottom [px]


def unavailable() -> str | None:
    """Why the browser path cannot run here (one line), or None when it can."""
    for path, package in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not os.access(path, os.X_OK):
            return f"{path} not found (Debian: apt-get install {package})"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    if not Path(rerun_cli()).exists():
        return f"the rerun CLI is not installed beside {sys.executable}"
    return None


@contextmanager
def serve_recording(rrd: str | os.PathLike) -> Iterator[str]:
    """Serve ``rrd`` with Rerun's web viewer on 127.0.0.1; yields the page URL."""
    web_port, grpc_port = free_port(), free_port()
    proc = subprocess.Popen(
        [rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
         "--port", str(grpc_port), str(rrd)],
        env={**os.environ, "RERUN_ANALYTICS": "0"},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        wait_port(web_port, 30)
        wait_port(grpc_port, 30)
        yield viewer_url(web_port, grpc_port)
    finally:
        stop_group(proc.pid)
        proc.wait(timeout=10)


@contextmanager
def browser(window_px: tuple[int, int] = WINDOW_PX):
    """Headless Chromium driven by Selenium (Debian's chromium + chromium-driver);
    yields the WebDriver. chromedriver runs in its own session, Chromium as its child:
    both are stopped through chromedriver's process group."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="drive-sim-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    service = Service(executable_path=CHROMEDRIVER, popen_kw={"start_new_session": True})
    driver = None
    try:
        driver = webdriver.Chrome(service=service, options=options)
        width, height = window_px
        # the viewport itself, not the window around it
        driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                               {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
        yield driver
    finally:
        pid = service.process.pid if service.process is not None else None
        if driver is not None:
            try:
                driver.quit()
            except Exception:  # noqa: BLE001 - a hung browser is killed below anyway
                pass
        if pid is not None:
            stop_group(pid)
        shutil.rmtree(profile, ignore_errors=True)


def screenshot(driver) -> np.ndarray:
    """The page as an RGB image (H, W, 3) uint8."""
    import cv2

    png = np.frombuffer(driver.get_screenshot_as_png(), dtype=np.uint8)
    return cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def nothing_drawn(image: np.ndarray) -> bool:
    """No dark area under the top bar: the viewer's welcome screen, or a page still
    loading (the viewer's theme is light; a drive draws dark camera frames and a road,
    text only thin dark strokes). Dark area: 16 x 16 px blocks of mean grey < 70."""
    body = image[TOP_BAR_PX:-TIME_PANEL_PX].mean(axis=2)
    h, w = (body.shape[0] // 16) * 16, (body.shape[1] // 16) * 16
    blocks = body[:h, :w].reshape(h // 16, 16, w // 16, 16).mean(axis=(1, 3))
    return bool((blocks < 70).mean() < 0.02)


def capture(driver, url: str, timeout_s: float = 90.0, min_wait_s: float = 6.0, until_drawn: bool = True) -> np.ndarray:
    """Open ``url`` and return the first screenshot that equals the one taken
    ``POLL_S`` before (the recording has streamed in and been drawn) and, with
    ``until_drawn``, shows something drawn (``nothing_drawn`` is false). After
    ``timeout_s`` the last screenshot is returned as it is: the layout checks then say
    what is missing."""
    from selenium.common.exceptions import TimeoutException

    driver.get(url)
    start = time.monotonic()
    previous = None
    while True:
        time.sleep(POLL_S)
        try:
            image = screenshot(driver)
        except TimeoutException:  # the renderer is busy ingesting the recording: not settled
            if time.monotonic() - start >= timeout_s:
                raise
            previous = None
            continue
        elapsed = time.monotonic() - start
        if elapsed >= timeout_s:
            return image
        if previous is not None and elapsed >= min_wait_s and not (until_drawn and nothing_drawn(image)):
            if np.abs(image.astype(np.int16) - previous).mean() < SETTLED_DIFF:
                return image
        previous = image.astype(np.int16)


def welcome_url(page_url: str) -> str:
    """The same viewer page without a recording to open: its welcome screen."""
    return page_url.split("?", 1)[0] + "?renderer=webgl"


def difference(image: np.ndarray, reference: np.ndarray, region: "Region") -> float:
    """Mean |image - reference| over ``region`` [grey levels, 0..255]."""
    return float(np.abs(region.crop(image).astype(int) - region.crop(reference).astype(int)).mean())


# --- the blueprint's layout, read off a screenshot ----------------------------------

@dataclass(frozen=True)
class Region:
    """A view of the blueprint as a box of the viewer's area (fractions 0..1 of the
    space between the top bar and the time panel), inset to skip title bars and legends."""

    name: str
    x0: float
    y0: float
    x1: float
    y1: float

    def crop(self, image: np.ndarray) -> np.ndarray:
        body = image[TOP_BAR_PX:image.shape[0] - TIME_PANEL_PX]
        h, w = body.shape[:2]
        return body[int(self.y0 * h):int(self.y1 * h), int(self.x0 * w):int(self.x1 * w)]


# drive_sim.output.record.blueprint(): Horizontal(left, plots, column_shares=[3, 2]);
# left = Vertical(3D tabs, Horizontal(cam1, cam2), row_shares=[3, 2]);
# plots = Vertical(error total, x/y/z tabs, speed... tabs, log, row_shares=[3, 2, 2, 2]).
# So the 3D view is x 0-0.6, y 0-0.6; the cameras x 0-0.3 and 0.3-0.6, y 0.6-1;
# the total-error plot x 0.6-1, y 0-1/3. The boxes below sit well inside those.
VIEW_3D = Region("3D view", 0.05, 0.12, 0.55, 0.55)
CAMERAS = (Region("cam1 view", 0.04, 0.70, 0.26, 0.95), Region("cam2 view", 0.34, 0.70, 0.56, 0.95))
ERROR_PLOT = Region("error plot", 0.64, 0.06, 0.98, 0.30)

ROAD_RGB = (55, 55, 60)  # drive_sim.output.record: the road surface


def _near(pixels: np.ndarray, rgb, tol: int) -> np.ndarray:
    return np.all(np.abs(pixels.astype(int) - np.asarray(rgb)) <= tol, axis=-1)


def layout_checks(image: np.ndarray) -> dict[str, tuple[bool, str]]:
    """Each view of the embedded blueprint: (drawn?, what was measured).

    - 3D view: the road surface's grey covers part of it;
    - each camera view: mostly the camera's dark night frame, with some bright pixels
      (lamps, overlays);
    - error plot: coloured series lines run across its whole width (the legend and a
      plot of another layout cover only part of it).
    The welcome screen, an empty recording and the viewer's own layout (no blueprint)
    fail at least one of these.
    """
    out = {}
    view = VIEW_3D.crop(image)
    road = _near(view, ROAD_RGB, 12).mean()
    out[VIEW_3D.name] = (bool(road > 0.03), f"road grey on {road:.1%} of it")
    for region in CAMERAS:
        cam = region.crop(image).astype(int)
        dark = (cam.max(axis=-1) < 40).mean()
        bright = (cam.max(axis=-1) > 120).mean()
        out[region.name] = (bool(dark > 0.5 and bright > 0.001), f"dark {dark:.1%}, bright {bright:.2%}")
    plot = ERROR_PLOT.crop(image).astype(int)
    coloured = (plot.max(axis=-1) - plot.min(axis=-1)) > 60  # series lines; grid and text are grey
    columns = coloured.any(axis=0).mean()
    out[ERROR_PLOT.name] = (bool(columns > 0.9), f"series lines across {columns:.0%} of its width")
    return out

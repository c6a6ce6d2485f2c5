"""The recording in the real viewer: Rerun's web viewer in headless Chromium.

A short drive is served with ``rerun --serve-web --bind 127.0.0.1``, photographed by
Chromium (Selenium + Debian's chromium-driver), and the embedded blueprint's layout is
read off the screenshot (``browser.layout_checks``). The same checks fail on
a recording without frames, on one without the blueprint and on the viewer's
welcome screen: that is what makes the positive case mean something. Skipped (with the reason) where Chromium is missing;
``.ci/run`` installs it. About 90 s of wall time on 2 cores: four page loads (the
welcome screen ~8 s; a recording 15-30 s, the viewer's WebAssembly and software WebGL).
"""

from __future__ import annotations

import os
import socket
import urllib.parse
from pathlib import Path

import cv2
import pytest

from drive_sim.run import loop
from drive_sim.output import record
import browser as viewer
from drive_sim.world import scenario as sc

ROOT = Path(__file__).resolve().parents[1]
WINDOW_PX = (960, 600)  # smaller than the README picture: software rendering is the cost
FRAMES = 6  # frames 2-5 fixed: the error plot's lines have 4 points (with 2, one segment could leave the plot's range)

pytestmark = pytest.mark.skipif(viewer.unavailable() is not None, reason=f"browser test: {viewer.unavailable()}")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """good: FRAMES frames of the default drive; empty: the same recorder closed before the
    first frame (static scene only); no_blueprint: FRAMES frames saved without the layout."""
    out = tmp_path_factory.mktemp("viewer")
    s = sc.load(ROOT / "scenarios" / "default.toml")
    loop.run_scenario(s, out_rrd=out / "good.rrd", frames=FRAMES, progress=False)
    drive = loop.Drive(s)
    record.Recorder(out / "empty.rrd", s, drive.lamps, drive.rig, drive.world).close()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(record, "blueprint", lambda *args, **kwargs: None)  # save(..., default_blueprint=None)
        loop.run_scenario(s, out_rrd=out / "no_blueprint.rrd", frames=FRAMES, progress=False)
    return out


@pytest.fixture(scope="module")
def driver():
    with viewer.browser(WINDOW_PX) as d:
        yield d
    # chromedriver and its Chromium were stopped through chromedriver's process group
    with pytest.raises(ProcessLookupError):
        os.killpg(d.service.process.pid, 0)


def _photograph(driver, rrd: Path, welcome: bool = False):
    """The viewer showing ``rrd`` (or, with welcome, the same viewer's welcome screen)."""
    with viewer.serve_recording(rrd) as url:
        if welcome:
            image = viewer.capture(driver, viewer.welcome_url(url), until_drawn=False)
        else:
            image = viewer.capture(driver, url, timeout_s=90)
        web_port = urllib.parse.urlparse(url).port
    with socket.socket() as s:  # the server's process group is gone: nothing listens
        assert s.connect_ex(("127.0.0.1", web_port)) != 0
    png = rrd.with_name(f"{rrd.stem}{'_welcome' * welcome}.viewer.png")  # NAME.png is the drive's plot
    cv2.imwrite(str(png), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))  # to look at when a check fails
    return image, png


def test_blueprint_layout_is_on_screen(driver, recordings):
    welcome, welcome_png = _photograph(driver, recordings / "good.rrd", welcome=True)
    assert viewer.nothing_drawn(welcome), welcome_png
    assert not any(ok for ok, _ in viewer.layout_checks(welcome).values()), welcome_png
    image, png = _photograph(driver, recordings / "good.rrd")
    assert image.shape[:2] == WINDOW_PX[::-1]
    for region in (viewer.VIEW_3D, *viewer.CAMERAS):  # each view differs from the welcome screen
        assert viewer.difference(image, welcome, region) > 20, (region.name, png, welcome_png)
    checks = viewer.layout_checks(image)
    assert set(checks) == {"3D view", "cam1 view", "cam2 view", "error plot"}
    failed = {name: why for name, (ok, why) in checks.items() if not ok}
    assert not failed, f"{png}: {failed}"


def test_empty_recording_fails(driver, recordings):
    """The layout is there (the 3D view has its road), but no frame: no camera image, no error line."""
    image, png = _photograph(driver, recordings / "empty.rrd")
    checks = viewer.layout_checks(image)
    assert not checks["cam1 view"][0] and not checks["cam2 view"][0], (png, checks)
    assert not checks["error plot"][0], (png, checks)


def test_missing_blueprint_fails(driver, recordings):
    """The viewer's own grid layout: the views are elsewhere, the checks do not find them."""
    image, png = _photograph(driver, recordings / "no_blueprint.rrd")
    assert not viewer.nothing_drawn(image), png  # the data did load
    checks = viewer.layout_checks(image)
    failed = [name for name, (ok, _) in checks.items() if not ok]
    # the grid puts the 3D view and the cameras elsewhere (a time series may land where
    # the error plot belongs: that check alone cannot tell one plot from another)
    assert {"3D view", "cam1 view", "cam2 view"} <= set(failed), (png, checks)

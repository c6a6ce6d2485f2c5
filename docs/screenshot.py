"""Screenshot a recording in Rerun's web viewer under headless Chromium (for the README).

    .venv/bin/python docs/screenshot.py recordings/default.rrd docs/recording.png

The same path as the browser test (``tools/browser.py``): the recording is served by
the web viewer of the rerun-sdk wheel on 127.0.0.1, Debian's Chromium is driven by
Selenium through Debian's chromium-driver, the picture is taken once the viewer has
loaded and drawn, and the blueprint's layout is checked on it before it is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import browser as viewer  # noqa: E402  (tools/browser.py)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("rrd", type=Path, help="recording to show")
    ap.add_argument("out", type=Path, help="PNG to write")
    ap.add_argument("--width", type=int, default=viewer.WINDOW_PX[0], help="viewport width [px]")
    ap.add_argument("--height", type=int, default=viewer.WINDOW_PX[1], help="viewport height [px]")
    ap.add_argument("--timeout-s", type=float, default=240.0, help="longest wait for the viewer to settle [s]")
    args = ap.parse_args(argv)
    reason = viewer.unavailable()
    if reason is not None:
        print(f"screenshot: {reason}", file=sys.stderr)
        return 2
    with viewer.browser((args.width, args.height)) as driver, viewer.serve_recording(args.rrd) as url:
        image = viewer.capture(driver, url, timeout_s=args.timeout_s)
    failed = {name: why for name, (ok, why) in viewer.layout_checks(image).items() if not ok}
    if failed:
        print(f"screenshot: the layout is not on screen: {failed}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{args.out}: {args.out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())

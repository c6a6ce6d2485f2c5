"""The one boundary: the receiver (positioning/) never imports the simulator."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_positioning_never_imports_drive_sim():
    modules = sorted(m.name for m in pkgutil.iter_modules([str(ROOT / "positioning")]))
    assert {"camera", "detect", "dlt", "rig", "tracking", "receiver", "obsfile"} <= set(modules)
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module('positioning.' + m)\n"
        "bad = sorted(k for k in sys.modules if k == 'drive_sim' or k.startswith('drive_sim.'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "", f"positioning imported {out.stdout.strip()}"

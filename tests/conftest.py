"""Shared fixtures: a synthetic Table 1 scene (lamps, rig, straight 100 km/h drive).

Rerun analytics are off for every test (no network here).
"""

from __future__ import annotations

import os

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

import numpy as np
import pytest

from drive_sim import scenario as scenario_mod
from drive_sim.trajectory import ConstantTurn


@pytest.fixture
def table1():
    """Table 1 geometry: 36x24 mm, 3600x2400 px, 35 mm, readout 0.05 s, lamps 7 m high,
    25 m apart, rows at X = -5 and +5 m; the default two-camera rig (heights 1.3/1.6 m)."""
    sc = scenario_mod.Scenario.paper()
    return sc, sc.rig_model(), sc.lamp_map()


@pytest.fixture
def straight_100kmh():
    """Straight drive along +Y at 100 km/h from (0, 0, 0), heading 0."""
    return ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def no_poselib(monkeypatch):
    """PoseLib made unimportable for one test (as without the ``compare`` extra)."""
    import builtins

    real_import = builtins.__import__

    def guarded(name, *args, **kwargs):
        if name == "poselib":
            raise ImportError("No module named 'poselib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", guarded)

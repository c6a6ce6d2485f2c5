"""Input errors of the simulator (a leaf module: it imports nothing of the project).

``InputError`` is bad user input that is not a scenario or observation file problem
(a bad option value, an output path that cannot be written): the command layer
(``drive_sim.cli``) prints its one-line message and exits with code 2. Scenario files
raise ``drive_sim.world.scenario.ScenarioError`` and observation files
``positioning.obsfile.ObsFileError``, both one line too.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input: one line (where, what), exit code 2."""

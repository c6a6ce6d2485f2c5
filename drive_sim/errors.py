"""Input errors of the simulator (a leaf module: it imports nothing of the project).

``InputError`` is bad user input that is not a scenario or observation file problem
(a bad option value, an output path that cannot be written): the command layer
(``drive_sim.cli``) prints its one-line message and exits with code 2. Scenario files
raise ``drive_sim.world.scenario.ScenarioError`` and observation files
``positioning.obsfile.ObsFileError``, both one line too.

``ArgumentError`` is an ``InputError`` about one argument of a library call, named by
its parameter (``at_s``, ``scheduler``, ``grpc_port``): library code does not know
which command-line option gave the value, so it never names one. The command layer
does: each command declares the options that stand for library arguments, and the
message it prints names those (``ArgumentError.naming``).
"""

from __future__ import annotations

import re


class InputError(ValueError):
    """Bad user input: one line (where, what), exit code 2."""


class ArgumentError(InputError):
    """An argument of a library call that cannot be used.

    argument : the parameter's name (``"at_s"``)
    why : what is wrong with its value, one line; ``{name}`` in it stands for another
        parameter (``"use {serve_web}"``), named as the argument is

    ``str(exc)`` names the parameters themselves (``at_s: must be >= 0``); a command
    prints ``exc.naming({"at_s": "--at-s"})`` (``--at-s: must be >= 0``).
    """

    def __init__(self, argument: str, why: str):
        self.argument, self.why = argument, why
        super().__init__(self.naming({}))

    def naming(self, names) -> str:
        """The message with every parameter named as ``names`` (parameter -> word) says,
        the others by their own names."""
        def name(parameter: str) -> str:
            return names.get(parameter, parameter)

        return f"{name(self.argument)}: " + re.sub(r"\{(\w+)\}", lambda m: name(m.group(1)), self.why)

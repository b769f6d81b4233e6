"""The project's error family: each message says what to fix."""

from __future__ import annotations


class HopperOptError(Exception):
    """Base class of every error hopper-opt raises on purpose."""

    exit_code = 1


class ProblemFileError(HopperOptError):
    """A problem file (or a command-line override) is not valid.

    The message names the file, the key path and what is expected.
    """

    exit_code = 2

    def __init__(self, source: str, path: str, expected: str):
        self.source = source
        self.path = path
        self.expected = expected
        where = f"{source}: {path}" if path else source
        super().__init__(f"{where}: {expected}")


class SimulationError(HopperOptError):
    """A simulation could not be carried out (integrator failure, bad state)."""

    exit_code = 3


class TuningError(HopperOptError):
    """A tuning problem cannot be solved or its solution does not hold up."""

    exit_code = 4

"""The project's error family: each message says what to fix."""

from __future__ import annotations

import contextlib
import io
import sys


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

    def __reduce__(self):
        # rebuilt from its three parts (a worker process's error reaches the parent pickled)
        return type(self), (self.source, self.path, self.expected)


class SimulationError(HopperOptError):
    """A simulation could not be carried out (integrator failure, bad state)."""

    exit_code = 3


class TuningError(HopperOptError):
    """A tuning problem cannot be solved or its solution does not hold up."""

    exit_code = 4


# Exit codes of the command line (documented in hopper_opt/cli.py and the README).
EXIT_OK = 0
EXIT_PROBLEM = 2  # bad problem file or arguments: nothing is written
EXIT_STOPPED = 3  # a run that did not reach its horizon: a fall (or a handler's StopRun)
EXIT_TUNING = 4  # a tuning that failed
EXIT_CHATTERING = 5  # a run stopped by the chattering detector
EXIT_INTEGRATOR = 6  # a run stopped by an integrator failure
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + 15), handled as Ctrl-C is

# the signal that asked the command line to stop ("SIGINT" or "SIGTERM"), set by its handlers
# (cli._StopSignals, simulate.SigintFlag) for the command's duration: the KeyboardInterrupt a
# signal raises can be lost inside CasADi, or turned into another error there, so a command
# that ends (or fails) after one asks this and ends as interrupted
_stop_signal: str | None = None
_in_command = False  # a command of the command line runs (cli._StopSignals): signals recorded


def command_running(running: bool) -> None:
    """Whether a command of the command line runs: only then are stop signals recorded (a
    Ctrl-C of an API call in a notebook would otherwise stay recorded, and turn a later real
    failure into an interrupt).  The record is forgotten either way."""
    global _in_command, _stop_signal
    _in_command, _stop_signal = running, None


def record_stop_signal(name: str | None) -> None:
    """Record the first stop signal received while a command runs (None: forget it)."""
    global _stop_signal
    if name is None:
        _stop_signal = None
    elif _in_command and _stop_signal is None:
        _stop_signal = name


def stop_signal() -> str | None:
    """The signal ("SIGINT", "SIGTERM") that asked this command to stop, if one did."""
    return _stop_signal


# stop_reason prefix (simulate.Simulator.run) -> exit code
STOP_EXIT_CODES = (
    ("horizon", EXIT_OK),
    ("fall", EXIT_STOPPED),
    ("diverged", EXIT_STOPPED),  # a state beyond simulation.state_limit
    ("chattering", EXIT_CHATTERING),
    ("integrator failure", EXIT_INTEGRATOR),
    ("interrupted", EXIT_INTERRUPTED),
)


def exit_code_for_stop(stop_reason: str) -> int:
    """The exit code of a run that ended with ``stop_reason``; any other reason is 3."""
    for prefix, code in STOP_EXIT_CODES:
        if stop_reason.startswith(prefix):
            return code
    return EXIT_STOPPED


@contextlib.contextmanager
def stderr_unless_interrupted():
    """What the block writes to sys.stderr (CasADi's messages among it) held back and written
    at its end, or dropped if it ends by an interrupt (KeyboardInterrupt, or any error while
    a stop signal is recorded): a Ctrl-C inside a CVODES integration makes CasADi print the
    failure and the function's inputs, a hundred lines that say nothing to fix."""
    said = io.StringIO()
    try:
        with contextlib.redirect_stderr(said):
            yield
    except BaseException as err:
        if not (isinstance(err, KeyboardInterrupt) or stop_signal() is not None):
            sys.stderr.write(said.getvalue())
        raise
    sys.stderr.write(said.getvalue())

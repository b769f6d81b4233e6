"""What Linux's /proc says about a process, for the tests of worker processes.

Importable from every test folder (pytest puts ``tests/`` on the path).  Each helper
answers as if the process were gone when /proc cannot be read; ``needs_proc`` skips
a test where there is no /proc at all.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

needs_proc = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")


def children(pid: int) -> list[int]:
    """The child processes of pid ([] if it has none or is gone)."""
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def alive(pid: int) -> bool:
    """pid runs (and is no zombie)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def is_spawned_worker(pid: int) -> bool:
    """pid is a worker of multiprocessing's spawn start method."""
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def ignores_sigint(pid: int) -> bool:
    """SIGINT is in pid's mask of ignored signals (its SigIgn line)."""
    status = Path(f"/proc/{pid}/status").read_text()
    mask = next(ln for ln in status.splitlines() if ln.startswith("SigIgn:"))
    return bool(int(mask.split()[1], 16) & (1 << (signal.SIGINT - 1)))

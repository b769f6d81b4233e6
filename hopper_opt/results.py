"""Result files, each written whole: to a temporary name, then renamed."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .runner import CaseResult

MONOPOD_COLUMNS = (
    "t", "phase", "y_b", "z_b", "y_t", "z_t", "beta", "alpha", "dy_b", "dz_b", "dy_t", "dz_t",
    "dbeta", "dalpha", "rho", "theta", "tau_hip", "tau_rw", "tau_drag", "F_ground_y", "F_ground_z",
)  # fmt: skip
PENDULUM_COLUMNS = ("t", "theta", "beta", "dtheta", "dbeta", "tau")
EVENT_COLUMNS = ("t", "event", "stride")
STRIDE_COLUMNS = (
    "stride", "t_apex", "apex_height", "apex_speed", "psi_td", "xi_td", "theta_td",
    "t_stance", "t_flight", "E_injected", "E_lost", "dbeta_apex",
)  # fmt: skip


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: Path, suffix: str = ".tmp"):
    """A temporary path beside ``path``; on success it replaces ``path`` whole
    (readable as the umask allows), on any error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _out_error(label: str, path: Path, why: str):
    from .errors import ProblemFileError

    return ProblemFileError(f"{label} {path}", "", why)


def _writable(folder: Path, label: str, shown: Path) -> None:
    """A temporary file created and removed in ``folder`` (permission bits do not
    stop root, so they are not consulted)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".write-check.")
    except OSError as e:
        where = "" if folder == shown else f" ({folder})"
        raise _out_error(label, shown, f"is not writable{where}: {e.strerror or e}") from None
    os.close(fd)
    os.unlink(tmp)


def _check_dir(path: Path, label: str, shown: Path) -> None:
    if path.exists() and not path.is_dir():
        raise _out_error(
            label, shown, f"{'' if path == shown else f'{path} '}exists and is not a folder"
        )
    if path.is_dir():
        _writable(path, label, shown)
        return
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise _out_error(label, shown, f"cannot be created: {parent} is not a folder")
    _writable(parent, label, shown)


def check_out_dir(path: Path, label: str = "--out") -> None:
    """Raise ProblemFileError (exit 2) unless ``path`` is a writable folder or one
    that can be created (its nearest existing parent a writable folder).  Nothing
    is left behind: a missing folder is not created here."""
    _check_dir(Path(path), label, Path(path))


def check_out_file(path: Path, label: str = "--out") -> None:
    """Raise ProblemFileError (exit 2) unless ``path`` can be written as a file: not
    an existing folder, and its folder one that :func:`check_out_dir` accepts."""
    path = Path(path)
    if path.is_dir():
        raise _out_error(label, path, "is a folder (expected a file name)")
    if path.exists() and not path.is_file():
        raise _out_error(label, path, "exists and is not a regular file")
    _check_dir(path.parent, label, path)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def atomic_savefig(fig, path: Path, dpi: int = 110) -> None:
    """Save a matplotlib figure whole (temporary name, then rename)."""
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=dpi, metadata={"Software": None})


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v)) if math.isfinite(float(v)) else "nan"


def csv_text(columns: tuple[str, ...], rows) -> str:
    """CSV text of ``rows`` under a header of ``columns``; floats as repr (round-trip exact), nan
    for a non-finite one."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(v) for v in r])
    return buf.getvalue()


def _column_text(values) -> list[str]:
    """The CSV cells of one column of a table of two columns or more, as csv_text writes
    them: a 1-D float array at once (repr, round-trip exact; nan for a non-finite entry),
    any other column cell by cell (_fmt), each distinct text quoted once."""
    if isinstance(values, np.ndarray) and values.ndim == 1 and values.dtype.kind == "f":
        cells = list(map(repr, values.astype(float).tolist()))
        for i in np.flatnonzero(~np.isfinite(values)):
            cells[i] = "nan"
        return cells
    quoted: dict[str, str] = {}
    out = []
    for v in values:
        text = _fmt(v)
        cell = quoted.get(text)
        if cell is None:  # quoted as in a row of several cells ("text," less the comma)
            cell = quoted[text] = csv_text((), [[text, ""]])[1:-2]
        out.append(cell)
    return out


def csv_columns_text(columns: tuple[str, ...], data) -> str:
    """csv_text of the table whose column j is ``data[j]`` (1-D, all of one length), the
    same text, byte for byte, in half the time for a long float table."""
    if len(data) != len(columns):
        raise ValueError(f"{len(data)} columns of data for {len(columns)} names")
    if any(np.ndim(c) != 1 for c in data) or len({len(c) for c in data}) > 1:
        raise ValueError("every column must be 1-D, all of one length")
    if len(columns) < 2:  # (a row of one empty cell is written "")
        return csv_text(columns, [list(r) for r in zip(*data)])
    cells = [_column_text(c) for c in data]
    return csv_text(columns, []) + "".join(",".join(r) + "\n" for r in zip(*cells))


def trajectory_columns(res: CaseResult) -> tuple[tuple[str, ...], list]:
    """The trajectory table of a case by columns (arrays), SI units, angles in rad."""
    run = res.run
    out = run.outputs()
    if res.problem.model == "pendulum":
        cols = PENDULUM_COLUMNS
        return cols, [run.t] + [run.column(c) for c in cols[1:5]] + [out["tau"]]
    names = run.mode_names()
    data = []
    for c in MONOPOD_COLUMNS:
        if c == "t":
            data.append(run.t)
        elif c == "phase":
            data.append(names)
        elif c in run.system.state_names:
            data.append(run.column(c))
        else:
            data.append(out[c])
    return MONOPOD_COLUMNS, data


def json_text(obj: Any) -> str:
    """JSON text of ``obj`` with NumPy values as Python numbers and non-finite floats as null."""

    def clean(o):
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        if isinstance(o, (np.floating, float)):
            return float(o) if math.isfinite(float(o)) else None
        if isinstance(o, np.integer):
            return int(o)
        if isinstance(o, np.bool_):
            return bool(o)
        return o

    return json.dumps(clean(obj), indent=2, sort_keys=False) + "\n"


# Every file a case folder can hold (what write_case writes, and animate's default GIF):
# the names write_case removes before it writes, metrics.json first (its presence marks a
# complete folder), so that a folder never mixes two runs.  Anything else in the folder (a
# user's notes, stability/) is left alone.
CASE_FILES = (
    "metrics.json", "trajectory.csv", "events.csv", "strides.csv", "overview.png",
    "animation.gif",
)  # fmt: skip


def _remove_case_files(outdir: Path, names) -> None:
    for name in names:
        path = outdir / name
        if path.is_symlink() or path.is_file():  # a folder of that name is not ours
            path.unlink(missing_ok=True)


def write_case(res: CaseResult, outdir: Path, figures: bool = True) -> list[Path]:
    """Write trajectory.csv, events.csv, metrics.json (and strides.csv, overview.png)
    to outdir, each whole.  The folder then holds this run's outputs only: an earlier
    run's files of :data:`CASE_FILES` are removed before anything is written, its
    metrics.json first, and this run's metrics.json comes last: its presence marks a
    complete case folder, and a folder whose writing was cut short (Ctrl-C) holds part of
    this run's files only, without it."""
    outdir = Path(outdir)
    trajectory = res.problem.outputs.get("trajectory", True)
    overview = figures and res.problem.outputs.get("figures", True)
    _remove_case_files(outdir, CASE_FILES)
    written = []
    if trajectory:
        cols, data = trajectory_columns(res)
        atomic_write_text(outdir / "trajectory.csv", csv_columns_text(cols, data))
        written.append(outdir / "trajectory.csv")
    ev_rows = [[e.t, e.name, e.stride] for e in res.run.events]
    atomic_write_text(outdir / "events.csv", csv_text(EVENT_COLUMNS, ev_rows))
    written.append(outdir / "events.csv")
    if res.strides:
        extra = [k for k in res.strides[0] if k not in STRIDE_COLUMNS]
        cols = STRIDE_COLUMNS + tuple(extra)
        rows = [[s[c] for c in cols] for s in res.strides]
        atomic_write_text(outdir / "strides.csv", csv_text(cols, rows))
        written.append(outdir / "strides.csv")
    if overview:
        from .figures import case_figures

        written += case_figures(res, outdir)
    # metrics last: its presence marks a complete case folder
    atomic_write_text(outdir / "metrics.json", json_text(res.metrics))
    written.append(outdir / "metrics.json")
    return written

#!/usr/bin/env python3
"""Make data/drag_wheel_bench.csv: synthetic drag-wheel bench data for `hopper-opt fit-drag`.

NOT a measurement: the thesis (Sec. 5.5) prints no numbers of its bench test,
only Figs 5.13-5.16.  This script draws data from a stated model of the same
bench (a Maxon EC-45 flat-like motor spun at constant speeds, its average
current read with and without the drag wheel):

    current_without = a + b*omega                     (the motor's friction current)
    current_with    = a + b*omega + K_drag*omega^2/K_t (plus the drag wheel's torque)

with K_t = 0.0369 N m/A, a = 0.10 A, b = 2.5e-4 A s/rad, K_drag = 1e-4 N m s^2
(the value the thesis reports measuring), omega = 50, 100, ..., 400 rad/s, each
speed measured ``--repeats`` times, and independent Gaussian noise of standard
deviation ``--noise`` A (seeded: numpy.random.default_rng(--seed)) added to
every current reading.

Usage: python scripts/make_drag_wheel_bench.py [--out data/drag_wheel_bench.csv]
       [--seed 20230] [--noise 0.05] [--repeats 3] [--decimals 4]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

K_T = 0.0369  # N m/A, torque constant (EC-45 flat-like)
A_FRICTION = 0.10  # A, friction current at rest
B_FRICTION = 2.5e-4  # A s/rad, friction current per rad/s
K_DRAG = 1e-4  # N m s^2, the drag wheel (Sec. 5.5's result)
SPEEDS = tuple(range(5, 41, 5))  # rad/s: drag torque up to 0.16 N m, within an EC-45 flat's reach
SEED = 20230
NOISE = 0.05  # A, standard deviation of each current reading
REPEATS = 3


def bench_rows(seed: int = SEED, noise: float = NOISE, repeats: int = REPEATS,
               speeds=SPEEDS, k_drag: float = K_DRAG, k_t: float = K_T) -> list[tuple[float, float, float]]:  # fmt: skip
    """(omega [rad/s], current_without [A], current_with [A]) rows of the model."""
    rng = np.random.default_rng(seed)
    rows = []
    for w in speeds:
        for _ in range(repeats):
            i_wo = A_FRICTION + B_FRICTION * w
            i_w = i_wo + k_drag * w**2 / k_t
            if noise > 0:
                i_wo += rng.normal(0.0, noise)
                i_w += rng.normal(0.0, noise)
            rows.append((float(w), float(i_wo), float(i_w)))
    return rows


def csv_text(rows, seed: int = SEED, noise: float = NOISE, repeats: int = REPEATS,
             decimals: int | None = 4, k_t: float = K_T, k_drag: float = K_DRAG) -> str:  # fmt: skip
    """The CSV file: comment header (how it was made), column header, rows."""

    def f(v: float) -> str:
        return repr(v) if decimals is None else f"{v:.{decimals}f}"

    head = [
        "# Synthetic drag-wheel bench data for `hopper-opt fit-drag` (Sec. 5.5's method).",
        "# NOT the thesis's measurement (the thesis prints none): made by",
        f"#   python scripts/make_drag_wheel_bench.py --seed {seed} --noise {noise:g} --repeats {repeats}"
        + (f" --decimals {decimals}" if decimals is not None else " --decimals full"),
        "# from the model of a Maxon EC-45 flat-like motor spun at constant speed omega:",
        f"#   current_without = {A_FRICTION:g} A + {B_FRICTION:g} A s/rad * omega   (friction current)",
        f"#   current_with    = current_without + K_drag * omega^2 / K_t,  K_drag = {k_drag:g} N m s^2",
        f"# with K_t = {k_t:g} N m/A, each speed measured {repeats} times, and independent Gaussian",
        f"# noise of standard deviation {noise:g} A (numpy.random.default_rng({seed}), drawn in row order,",
        "# without-wheel reading first) added to every current, rounded to "
        + (f"{decimals} decimals." if decimals is not None else "full precision."),
        f"# Speeds {min(SPEEDS)}-{max(SPEEDS)} rad/s: the drag torque stays below {K_DRAG * max(SPEEDS) ** 2:.2g} N m,",
        "# within what a motor of this size delivers for a short test.",
        "# Columns: omega [rad/s], current_without [A], current_with [A].",
        f"# torque_constant: {k_t:g} N m/A",
        "omega,current_without,current_with",
    ]
    body = [f"{w:g},{f(a)},{f(b)}" for w, a, b in rows]
    return "\n".join(head + body) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "data" / "drag_wheel_bench.csv")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--noise", type=float, default=NOISE, help="current noise standard deviation [A]")
    ap.add_argument("--repeats", type=int, default=REPEATS)
    ap.add_argument("--decimals", default="4", help="decimals of the currents, or 'full'")
    a = ap.parse_args(argv)
    decimals = None if a.decimals == "full" else int(a.decimals)
    text = csv_text(bench_rows(a.seed, a.noise, a.repeats), a.seed, a.noise, a.repeats, decimals)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=a.out.parent, prefix=f".{a.out.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    os.replace(tmp, a.out)
    print(f"wrote {a.out} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The same problem gives the same result files, run in this process and in a fresh one.

trajectory.csv, events.csv and strides.csv byte for byte; metrics.json equal but for
its wall time and realtime factor; every PNG pixel for pixel (matplotlib's metadata is
stripped by results.atomic_savefig).  The second run is a child process with another
PYTHONHASHSEED, so neither set iteration order nor a cached integrator can hide a
difference.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from hopper_opt.cli import main

ROOT = Path(__file__).resolve().parents[2]
TIMING_KEYS = {"wall_time_s", "realtime_factor"}

RUNS = {
    # the gait controller in the loop (apex handler, stride commands, strides.csv)
    "locomotion": [
        "problems/locomotion.yaml",
        "--case",
        "drag_pid",
        "--set",
        "simulation.horizon=2",
    ],
    # two cases and the thesis figures drawn from both
    "standing": ["problems/standing.yaml", "--set", "simulation.horizon=1"],
}


def _files(folder: Path) -> dict[str, Path]:
    return {str(p.relative_to(folder)): p for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_same_problem_same_files(name, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    args = ["simulate", *[str(ROOT / x) if x.endswith(".yaml") else x for x in RUNS[name]]]
    assert main([*args, "--out", str(a), "--quiet"]) == 0
    env = dict(os.environ, PYTHONHASHSEED="12345", MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-m", "hopper_opt.cli", *args, "--out", str(b), "--quiet"],
                       capture_output=True, text=True, env=env, timeout=300, check=False)  # fmt: skip
    assert r.returncode == 0, r.stderr
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    kinds = {Path(k).name for k in fa}
    assert {"trajectory.csv", "events.csv", "metrics.json", "overview.png"} <= kinds
    if name == "locomotion":
        assert "strides.csv" in kinds
    for rel, pa in fa.items():
        pb = fb[rel]
        if pa.suffix == ".csv":
            assert pa.read_bytes() == pb.read_bytes(), rel
        elif pa.name == "metrics.json":
            ma, mb = json.loads(pa.read_text()), json.loads(pb.read_text())
            assert ma.keys() == mb.keys()
            assert TIMING_KEYS <= ma.keys()
            assert {k: v for k, v in ma.items() if k not in TIMING_KEYS} == {
                k: v for k, v in mb.items() if k not in TIMING_KEYS
            }, rel
        elif pa.suffix == ".png":
            ia, ib = imread(pa), imread(pb)
            assert ia.shape == ib.shape and np.array_equal(ia, ib), rel
        else:
            pytest.fail(f"unexpected result file {rel}")

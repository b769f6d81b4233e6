"""Shared fixtures of the end-to-end tests."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def short_locomotion(tmp_path):
    """A factory: problems/locomotion.yaml cut to 1 s and a one-stride tuning, with
    criterion and IPOPT options overridden; returns the path of the written file."""

    def make(criterion: dict | None = None, ipopt: dict | None = None) -> Path:
        data = yaml.safe_load((ROOT / "problems/locomotion.yaml").read_text())
        data["simulation"]["horizon"] = "1 s"
        data["tune"]["horizon"] = {"strides": 1}
        data["tune"]["criterion"].update(criterion or {})
        data["tune"]["ipopt"].update(ipopt or {})
        path = tmp_path / "locomotion_short.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    return make

"""`tune.stability.max_spectral_radius`: the tuned closed loop's Floquet multipliers bounded."""

from __future__ import annotations

import json

import yaml

from hopper_opt.cli import main

BOUND = 0.95


def _tune(prob, out, *sets):
    args = ["tune", str(prob), "--out", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    return main(args)


def test_the_bound_holds_where_the_unbounded_optimum_breaks_it(tmp_path, short_locomotion):
    prob = short_locomotion()
    assert _tune(prob, tmp_path / "free") == 0
    free = json.loads((tmp_path / "free" / "tune.json").read_text())["stability"]
    # tuned over one stride only, the attitude orbit of the optimum is unstable
    assert free["spectral_radius_tuned"] > BOUND
    assert free["spectral_radius_empirical"] < BOUND
    out = tmp_path / "bounded"
    assert _tune(prob, out, f"tune.stability.max_spectral_radius={BOUND}") == 0
    rep = json.loads((out / "tune.json").read_text())
    st = rep["stability"]
    assert rep["ok"] and st["periodic_tuned"]
    # checked on the exact return map (CVODES + events), not on the OCP's own estimate
    assert st["spectral_radius_tuned"] <= BOUND * (1 + 1e-6)
    # the OCP's RK4 monodromy and the exact map agree; the norm-power bound is above both
    assert abs(st["ocp_radius_rk4"] - st["spectral_radius_tuned"]) < 1e-3
    assert st["ocp_radius_bound"] >= st["ocp_radius_rk4"] - 1e-9
    assert (out / "tuned.yaml").exists()
    # what the bound costs: a criterion no lower than the unbounded one's
    free_rep = json.loads((tmp_path / "free" / "tune.json").read_text())
    assert rep["criterion_tuned_resimulated"] >= 0.99 * free_rep["criterion_tuned_resimulated"]


def test_a_bound_below_the_gaits_own_multipliers_is_refused(tmp_path, capsys, short_locomotion):
    prob = short_locomotion()
    out = tmp_path / "t"
    assert _tune(prob, out, "tune.stability.max_spectral_radius=0.3") == 2
    err = capsys.readouterr().err
    assert "max_spectral_radius" in err and "gait" in err and "Traceback" not in err
    assert not (out / "tune.json").exists()


def test_the_plain_wheel_cannot_be_bounded(tmp_path, capsys, short_locomotion):
    prob = short_locomotion()
    data = yaml.safe_load(prob.read_text())
    data["tune"]["case"] = "rw_pid"
    del data["tune"]["variables"]["K_drag"]
    prob.write_text(yaml.safe_dump(data))
    out = tmp_path / "t"
    assert _tune(prob, out, "tune.stability.max_spectral_radius=0.9") == 2
    err = capsys.readouterr().err
    assert "multiplier 1" in err and "K_drag" in err
    assert not (out / "tune.json").exists()

"""`hopper-opt tune` and `compare` end to end on a one-stride locomotion problem."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from hopper_opt import tune as T
from hopper_opt.cli import main
from hopper_opt.errors import ProblemFileError, SimulationError
from hopper_opt.problem import load_problem
from hopper_opt.tune import LIMIT_GAP, ROBUSTNESS, _set_aside, limit_peaks, parse_tune

ROOT = Path(__file__).resolve().parents[2]


def test_tune_then_compare(tmp_path, short_locomotion, capsys):
    prob = short_locomotion()
    out = tmp_path / "tune"
    out.mkdir()
    (out / "ipopt.9.log").write_text("a re-solve's log of an earlier run")
    assert main(["tune", str(prob), "--out", str(out)]) == 0
    assert not (out / "ipopt.9.log").exists()
    rep = json.loads((out / "tune.json").read_text())
    # what holds the answer, said by the command as tune.json's "active" has it
    said = [ln for ln in capsys.readouterr().out.splitlines() if "at a bound or limit" in ln]
    assert rep["active"] and said == [
        "  at a bound or limit: " + "; ".join(a.split(" (")[0] for a in rep["active"])
    ]
    for key in ("status", "iterations", "objective", "infeasibility", "wall_time_s", "tuned",
                "gradient", "active", "resimulation"):  # fmt: skip
        assert key in rep
    assert rep["status"] == "Solve_Succeeded"
    assert set(rep["tuned"]) == {"k_p", "k_d", "k_i", "K_drag"}
    rs = rep["resimulation"]
    assert rs["ok"] and rs["phase_sequence_ok"]
    assert rs["max_duration_mismatch_s"] < 1e-4
    # the OCP's criterion and the event simulator's agree (RK4 against erk at 1e-10)
    assert rs["criterion_ocp"] == pytest.approx(rs["criterion_sim"], rel=1e-3)
    assert rep["criterion_tuned_resimulated"] < 0.8 * rep["criterion_empirical"]
    # the back-off below the motor limits is fitted to the re-simulated peaks: the answer
    # uses the active torque limit to within LIMIT_GAP, below the first solve's criterion
    ref = rs["limit_refinements"]
    assert sum(r["chosen"] for r in ref) == 1 and len(ref) <= 4
    ch = next(r for r in ref if r["chosen"])
    assert ch["within_limits"] and ch["gains"] == rep["tuned"]
    assert 1 - LIMIT_GAP <= ch["peak_ratios"]["tau_max"] <= 1 + 1e-6
    assert ch["criterion_sim"] < ref[0]["criterion_sim"]
    # and the limits hold on a grid finer than the one they were fitted on
    pf = load_problem(prob)
    spec = parse_tune(pf, str(prob))
    g = {"wheel." + k if k != "K_drag" else k: v for k, v in rep["tuned"].items()}
    h = rep["horizon"]
    fine = limit_peaks(pf.cases[spec.case], spec, g, h["t0"], h["t1"], dt=4e-6)
    assert fine["ok"] and fine["tau_max"] <= 1 + 1e-6 and fine["omega_max"] <= 1 + 1e-6
    assert fine["tau_rw_peak"] == pytest.approx(rs["tau_rw_peak"], rel=1e-6)
    # gradient: d criterion / d value of the re-simulated criterion, the active torque limit's
    # share included, against central differences with a step ten times larger; IPOPT's bound
    # multipliers (zero off the bounds) would miss it: with tau_max active, an interior
    # gain's derivative is far from zero
    assert set(rep["gradient"]) == set(rep["tuned"]) == set(rep["bound_multipliers"])
    interior = []
    for name, (lo, hi, _) in spec.variables.items():
        key = name.split(".")[-1]
        H = 1e-3 * (hi - lo)
        J = [limit_peaks(pf.cases[spec.case], spec, g | {name: g[name] + s * H}, h["t0"],
                         h["t1"])["criterion"] for s in (1, -1)]  # fmt: skip
        assert rep["gradient"][key] == pytest.approx((J[0] - J[1]) / (2 * H), rel=1e-4, abs=1e-9)
        if lo + 1e-6 * (hi - lo) < g[name] < hi - 1e-6 * (hi - lo):
            interior.append(key)
            assert abs(rep["bound_multipliers"][key]) * (hi - lo) < 1e-6
    assert any(abs(rep["gradient"][k]) * (spec.variables[n][1] - spec.variables[n][0])
               > 1e-2 * rep["criterion_tuned_resimulated"]
               for n in spec.variables for k in [n.split(".")[-1]] if k in interior)  # fmt: skip
    assert (out / "ipopt.log").stat().st_size > 0
    assert (out / "convergence.png").exists() and (out / "ocp_vs_resimulation.png").exists()
    # the fragment loads back into simulate
    sim_out = tmp_path / "sim"
    assert main(["simulate", str(prob), "--case", "drag_pid", "--gains", str(out / "tuned.yaml"),
                 "--out", str(sim_out), "--quiet"]) == 0  # fmt: skip
    # it gives the law and its gains, not the motor: a saturation of the problem stays
    assert "tau_sat" not in (out / "tuned.yaml").read_text()
    assert (
        main(
            [
                "simulate",
                str(prob),
                "--case",
                "drag_pid",
                "--gains",
                str(out / "tuned.yaml"),
                "--set",
                "controllers.wheel.tau_sat=5",
                "--out",
                str(sim_out),
                "--quiet",
            ]
        )
        == 0
    )
    sat = json.loads((sim_out / "drag_pid" / "metrics.json").read_text())
    assert sat["tau_rw_peak"] == pytest.approx(5.0, rel=1e-12) and sat["tau_rw_saturated_time"] > 0
    assert main(["compare", str(prob), "--out", str(out), "--quiet"]) == 0
    cmp_ = json.loads((out / "compare.json").read_text())
    assert cmp_["tuned"]["criterion"] < 0.8 * cmp_["empirical"]["criterion"]
    assert cmp_["tuned"]["gains"]["k_p"] == pytest.approx(rep["tuned"]["k_p"], rel=1e-12)
    md = (out / "compare.md").read_text()
    assert "| criterion |" in md
    # the steady state is the last 2 s of the 1 s run's whole (so all of it), and a
    # robustness row per change, each with both sides
    for side in ("empirical", "tuned"):
        assert cmp_[side]["steady_s"] == [0.0, 1.0]
        assert cmp_[side]["steady_alpha_rms"] > 0
    assert [r["change"] for r in cmp_["robustness"]] == [r[0] for r in ROBUSTNESS]
    assert all(r[s]["ok"] and r[s]["tau_rw_peak_ratio"] > 0 for r in cmp_["robustness"]
               for s in ("empirical", "tuned"))  # fmt: skip
    assert "Robustness: each gain set re-simulated with one change" in md
    # against a motor that cannot give the torque the gains were tuned to (10 < tau_max 15 N m):
    # compare runs both gain sets clipped, and says so
    sat_out = tmp_path / "sat"
    sat_out.mkdir()
    assert main(["compare", str(prob), "--tuned", str(out / "tuned.yaml"), "--set",
                 "controllers.wheel.tau_sat=10", "--out", str(sat_out), "--quiet"]) == 0  # fmt: skip
    sat = json.loads((sat_out / "compare.json").read_text())
    assert sat["tuned"]["tau_rw_peak"] == pytest.approx(10.0, rel=1e-9)
    assert sat["tuned"]["tau_rw_saturated_time"] > 0 and sat["tuned"]["tau_sat"] == 10.0
    assert "time at the motor limit" in (sat_out / "compare.md").read_text()


def test_robustness_without_a_change_is_the_compared_run(monkeypatch, short_locomotion):
    """A robustness 'change' that changes nothing gives compare's own criterion and
    peaks: the perturbed runs use the same horizon logic as the compared one."""
    import hopper_opt.tune as T

    prob = short_locomotion()
    pf = load_problem(prob)
    spec = parse_tune(pf, str(prob))
    case = pf.cases[spec.case]
    row, res = T.compare_row(case, spec, "empirical")
    monkeypatch.setattr(T, "ROBUSTNESS", (("none", "parameters", "I_b", 1.0, 0.0),))
    rob = T.robustness(case, case, spec)[0]["empirical"]
    assert rob["criterion"] == row["criterion"]


def test_a_tuned_value_on_a_bound_is_named():
    from hopper_opt.tune import _bound_lines

    rep = {"bounds": {"k_p": [1.0, 400.0], "K_drag": [1e-4, 1e-3]},
           "tuned": {"gains": {"k_p": 200.0, "K_drag": 1e-3 * (1 - 1e-9)}}}  # fmt: skip
    text = " ".join(_bound_lines(rep))
    assert "K_drag = 0.001 (upper bound)" in text and "k_p" not in text
    rep["tuned"]["gains"]["K_drag"] = 5e-4
    assert _bound_lines(rep) == []


def test_tuning_that_cannot_succeed(tmp_path, capsys, short_locomotion, monkeypatch):
    # the hip's stance torque alone is ~14 N m: no wheel gains stay under 0.5 N m
    # (IPOPT stops at 40 iterations: no number of them makes it feasible)
    prob = short_locomotion(criterion={"tau_max": "0.5 N m"}, ipopt={"max_iter": 40})
    out = tmp_path / "tune"
    # over the full 8 s horizon the failed solve's gains diverge within their first stride:
    # the return map of the tuned gains (the second analysis) raises as it did there
    real, calls = T._stability, []

    def diverging(case, gains):
        calls.append(gains)
        if len(calls) > 1:
            raise SimulationError("the stride did not reach the next apex: diverged by t = 0.081 s")
        return real(case, gains)

    monkeypatch.setattr(T, "_stability", diverging)
    code = main(["tune", str(prob), "--out", str(out), "--quiet"])
    assert code == 4
    err = capsys.readouterr().err
    assert "tau_max" in err and "Traceback" not in err
    assert "the tuned gains' return map could not be computed (the stride did not" in err
    assert not (out / "tuned.yaml").exists()
    rep = json.loads((out / "tune.json").read_text())
    assert rep["ok"] is False and len(calls) == 2
    assert rep["stability"]["error_tuned"].startswith("the stride did not reach the next apex")


def test_two_starts_keep_the_better_solve_and_every_log(tmp_path, capsys, short_locomotion):
    prob = short_locomotion()
    out = tmp_path / "tune"
    assert main(["tune", str(prob), "--out", str(out), "--set", "tune.starts=2",
                 "--jobs", "2"]) == 0  # fmt: skip
    said = capsys.readouterr().out
    assert "start 1/2: " in said and "start 2/2: " in said
    # solved in two processes: each start's outcome is told as it ends
    assert "2 starts, 2 at a time in worker processes:" in said
    assert "start 1/2 done: Solve_Succeeded, " in said and "start 2/2 done: " in said
    assert "2 starts: 2 converged within the limits" in said
    rep = json.loads((out / "tune.json").read_text())
    assert rep["jobs"] == 2
    rows = rep["starts"]
    assert [r["start"] for r in rows] == [1, 2] and sum(r["chosen"] for r in rows) == 1
    chosen = next(r for r in rows if r["chosen"])
    # tune.json speaks of the chosen start: where it began, its log
    assert rep["start"] == chosen["from"]
    k = chosen["start"]
    assert rep["ipopt_log"] == ("ipopt.log" if k == 1 else f"ipopt.start{k}.log")
    assert chosen["tuned"] == rep["tuned"] and chosen["ok"]
    # (on the limit check's fine grid; the report's on the case's 1 ms grid)
    assert chosen["criterion_sim"] == pytest.approx(rep["criterion_tuned_resimulated"], rel=1e-6)
    assert chosen["criterion_sim"] <= min(r["criterion_sim"] for r in rows if r["ok"]) * (1 + 1e-6)
    assert rep["iterations_all_starts"] == sum(r["iterations"] for r in rows)
    assert (out / "ipopt.log").stat().st_size > 0 and (out / "ipopt.start2.log").stat().st_size > 0
    # the tuned file is the chosen start's
    tuned = (out / "tuned.yaml").read_text()
    assert f"{chosen['tuned']['k_d']!r}" in tuned or f"{chosen['tuned']['k_d']:.12g}" in tuned
    # a new tuning in the folder sets the whole earlier one aside, the other start's logs too
    _set_aside(out)
    assert not (out / "ipopt.start2.log").exists() and not (out / "tuned.yaml").exists()
    assert (out / "previous" / "ipopt.start2.log").exists()
    assert (out / "previous" / "tuned.yaml").read_text() == tuned


@pytest.mark.parametrize("bound", [None, 0.95])
def test_starts_in_processes_are_the_starts_in_order(short_locomotion, bound):
    """Starts solved by worker processes (each builds the same NLP) give the serial
    solves bit for bit: the same iterates, the same records, in the order of the starts;
    with a stability bound too, whose orbit the workers build from their parent's
    analysis of the start gains."""
    path = short_locomotion(ipopt={"max_iter": 4, "print_level": 0, "sb": "yes"})
    if bound is not None:
        data = yaml.safe_load(path.read_text())
        data["tune"]["stability"] = {"max_spectral_radius": bound}
        path.write_text(yaml.safe_dump(data))
    pf = load_problem(path)
    spec = parse_tune(pf, str(path))
    spec = dataclasses.replace(spec, starts=2)
    su = T._setup(pf, spec)
    assert (su.orbit is not None) == (bound is not None)
    said: list[str] = []
    serial = T._solve_starts(pf, su, None, None, jobs=1)
    pooled = T._solve_starts(pf, su, None, said.append, jobs=2)
    assert len(serial) == len(pooled) == 2
    for (p_a, sol_a, peaks_a, rec_a), (p_b, sol_b, peaks_b, rec_b) in zip(serial, pooled):
        assert p_a == p_b and (sol_a.w == sol_b.w).all() and sol_a.history == sol_b.history
        assert peaks_a == peaks_b and sol_a.iterations == sol_b.iterations == 4  # cheap solves
        assert [{k: v for k, v in r.items() if k != "ipopt_s"} for r in rec_a] == [
            {k: v for k, v in r.items() if k != "ipopt_s"} for r in rec_b
        ]  # (the wall times differ)
    assert said[0] == "2 starts, 2 at a time in worker processes:"
    assert sorted(m.split(":")[0] for m in said[1:]) == [
        "start 1/2", "start 1/2 done", "start 2/2", "start 2/2 done"
    ]  # fmt: skip


def test_what_is_made_from_a_tuned_file_goes_beside_it(tmp_path, capsys):
    """simulate --gains, stability --tuned and compare --tuned write, by default, into the
    tuned file's folder; a new tuning there sets them aside with it (nothing made from the
    earlier gains can pass for the new ones'), and drops them with it once it succeeds."""
    prob = ROOT / "problems" / "locomotion.yaml"
    a, b = tmp_path / "tune_a", tmp_path / "tune_b"
    for d in (a, b):
        d.mkdir()
        (d / "tuned.yaml").write_text((ROOT / "results/locomotion/tune/tuned.yaml").read_text())
    short = ["--set", "simulation.horizon=2 s"]
    assert main(["simulate", str(prob), "--gains", str(a / "tuned.yaml"), *short, "--quiet"]) == 0
    assert main(["stability", str(prob), "--tuned", str(a / "tuned.yaml"), "--quiet"]) == 0
    assert main(["compare", str(prob), "--tuned", str(b / "tuned.yaml"), "--quiet"]) == 0
    assert (a / "simulate" / "drag_pid" / "metrics.json").is_file()
    assert json.loads((a / "stability" / "stability.json").read_text())["gains"] == str(
        a / "tuned.yaml"
    )
    cmp_ = json.loads((b / "compare.json").read_text())
    assert cmp_["tuned_file"] == str(b / "tuned.yaml") and not (a / "compare.json").exists()
    (a / "notes").mkdir()  # a folder of the user's own
    (a / "notes" / "n.txt").write_text("mine")
    assert T._set_aside(a) == a / "previous"
    assert sorted(p.name for p in a.iterdir()) == ["notes", "previous"]
    assert {p.name for p in (a / "previous").iterdir()} == {"tuned.yaml", "simulate", "stability"}
    T._put_back(a)  # (a new tuning refused or interrupted: the earlier one back, whole)
    assert sorted(p.name for p in a.iterdir()) == ["notes", "simulate", "stability", "tuned.yaml"]
    assert (a / "simulate" / "drag_pid" / "metrics.json").is_file()
    T._set_aside(a)
    T._drop_previous(a)
    assert sorted(p.name for p in a.iterdir()) == ["notes"]
    assert (a / "notes" / "n.txt").read_text() == "mine"


TRANSLATION = ("y_b", "z_b", "y_t", "z_t", "dy_b", "dz_b", "dy_t", "dz_t", "y_v")


def test_the_wheel_gains_reach_the_attitude_alone(short_locomotion):
    # the hip laws of the leg's absolute angle make the translation independent of the body's
    # attitude, so the wheel gains and K_drag reach only the attitude, the wheel and the PID
    # integral; a hip gain reaches the translation, hence the events: no cascade then
    from hopper_opt.ocp import exogenous_states

    pf = load_problem(short_locomotion())
    spec = parse_tune(pf, "p.yaml")
    su = T._setup(pf, spec)
    assert set(su.ocp.exogenous) == set(TRANSLATION)
    sys_, ph = su.ocp.system, su.ocp.phases
    assert exogenous_states(sys_, T.OCP_STATES, [*spec.variables, "hip.k_p"], ph) == ()
    assert exogenous_states(sys_, T.OCP_STATES, ["hip.k_p"], ph) == ()
    # a mode sign the gains could change (here: one of the body angle) cannot be dropped
    alpha = sys_.X[sys_.index("alpha")]
    assert exogenous_states(sys_, T.OCP_STATES, list(spec.variables), ph, (alpha,)) == ()
    # no run to start the translation from: every state is a variable
    bare = [dataclasses.replace(p, x_start=None) for p in ph]
    assert exogenous_states(sys_, T.OCP_STATES, list(spec.variables), bare) == ()


def test_the_cascade_is_the_full_nlp_on_the_runs_durations(short_locomotion):
    pf = load_problem(short_locomotion())
    spec = parse_tune(pf, "p.yaml")
    casc = T._setup(pf, spec).ocp
    full = T._setup(pf, dataclasses.replace(spec, formulation="full")).ocp
    assert not full.exogenous
    assert casc.w.numel() < 0.5 * full.w.numel()
    p0 = {n: v[2] for n, v in spec.variables.items()}
    nc = casc._unpack(casc.guess(None, p0))
    nf = full._unpack(full.guess([p.duration_guess for p in full.phases], p0))
    # the same RK4 steps over the same durations: in the first phase (no event restarts the
    # translation yet) the roll-outs are one computation, split in two
    assert np.allclose(np.asarray(nc[1]).ravel(), np.asarray(nf[1]).ravel(), rtol=0, atol=0)
    first_c, first_f = np.asarray(nc[2]), np.asarray(nf[2])
    assert np.max(np.abs(first_c - first_f) / np.maximum(1, np.abs(first_f))) < 1e-14
    # later, the cascade restarts the translation from the run's state at every event,
    # the full roll-out carries its own RK4 error on: they differ by that error alone
    last_c, last_f = np.asarray(nc[-1]), np.asarray(nf[-1])
    assert np.max(np.abs(last_c - last_f) / np.maximum(1, np.abs(last_f))) < 1e-5


def test_cascade_and_full_formulations_reach_one_optimum(short_locomotion):
    pf = load_problem(short_locomotion())
    spec = parse_tune(pf, "p.yaml")
    out = {f: T.tune(pf, dataclasses.replace(spec, formulation=f)) for f in T.FORMULATIONS}
    for o in out.values():
        assert o.ok, o.message
    c, f = out["cascade"], out["full"]
    assert c.solution.exogenous and not f.solution.exogenous
    # the full NLP locates the events itself (RK4's guard crossings), the cascade takes the
    # run's: the optima agree to that discretisation error (6e-10 here)
    for n in spec.variables:
        assert c.solution.params[n] == pytest.approx(f.solution.params[n], rel=1e-7)
    assert c.resim["criterion_sim"] == pytest.approx(f.resim["criterion_sim"], rel=1e-7)


@pytest.mark.parametrize("value", ["cascaded", "1", "true", "[full]"])
def test_the_formulation_is_one_of_two(value):
    path = ROOT / "problems/locomotion.yaml"
    pf = load_problem(path, [f"tune.formulation={value}"])
    with pytest.raises(ProblemFileError, match="tune.formulation: expected one of cascade, full"):
        parse_tune(pf, str(path))
    assert (
        parse_tune(load_problem(path, ["tune.formulation=full"]), str(path)).formulation == "full"
    )


def test_the_cascade_over_a_time_horizon(tmp_path):
    # standing: the horizon is a time from t = 0, the last phase ends there (no guard)
    data = yaml.safe_load((ROOT / "problems/standing.yaml").read_text())
    data["simulation"]["horizon"] = "1 s"
    data["tune"]["horizon"] = {"time": "0.6 s"}
    data["tune"]["discretisation"] = {"flight": 8, "stance": 30, "steps": 4}
    path = tmp_path / "standing_short.yaml"
    path.write_text(yaml.safe_dump(data))
    pf = load_problem(path)
    spec = parse_tune(pf, str(path))
    casc = T._setup(pf, spec).ocp
    full = T._setup(pf, dataclasses.replace(spec, formulation="full")).ocp
    assert set(casc.exogenous) == set(TRANSLATION) and not full.exogenous
    assert casc.phases[-1].end_guard is None
    p0 = {n: v[2] for n, v in spec.variables.items()}
    nc = casc._unpack(casc.guess(None, p0))
    nf = full._unpack(full.guess([p.duration_guess for p in full.phases], p0))
    assert float(np.sum(np.asarray(nc[1]))) == pytest.approx(0.6, rel=1e-12)
    first_c, first_f = np.asarray(nc[2]), np.asarray(nf[2])
    assert np.max(np.abs(first_c - first_f) / np.maximum(1, np.abs(first_f))) < 1e-14
    last_c, last_f = np.asarray(nc[-1]), np.asarray(nf[-1])
    assert np.max(np.abs(last_c - last_f) / np.maximum(1, np.abs(last_f))) < 1e-5


@pytest.mark.parametrize(
    "sets",
    [
        [],
        ["tune.stability.max_spectral_radius=0.6"],
        ["tune.horizon.strides=2", "tune.periodic=true"],
    ],
    ids=["one stride", "orbit bound", "periodic"],
)
def test_the_cascades_derivatives_by_intervals_are_the_whole_nlps(short_locomotion, sets):
    # IPOPT gets the cascade's Jacobian and Lagrangian Hessian assembled interval by interval;
    # CasADi's differentiation of the whole NLP at once must give the same matrices
    import casadi as ca

    path = short_locomotion()
    pf = load_problem(path, sets)
    su = T._setup(pf, parse_tune(pf, str(path)))
    ocp = su.ocp
    assert ocp.exogenous
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ocp.g.numel())
    L = lam_f * ocp.J + ca.dot(lam_g, ocp.g)
    H_ref = ca.Function("H", [ocp.w, lam_f, lam_g], [ca.triu(ca.hessian(L, ocp.w)[0])])
    J_ref = ca.Function("J", [ocp.w], [ocp.g, ca.jacobian(ocp.g, ocp.w)])
    rng = np.random.default_rng(1)
    w0 = ocp.guess(None, su.start)
    w1 = w0 + 1e-2 * rng.standard_normal(w0.shape) * np.maximum(1, np.abs(w0))
    w1[: len(su.start)] = rng.random(len(su.start))  # other gains, inside their bounds
    for w in (w0, w1):
        lg = rng.standard_normal(ocp.g.numel())
        H, Hr = ocp.lagrangian_hessian()(w, [], 0.7, lg), H_ref(w, 0.7, lg)
        assert H.sparsity() == Hr.sparsity()
        assert float(ca.mmax(ca.fabs(H - Hr))) <= 1e-13 * float(ca.mmax(ca.fabs(Hr)))
        (g, J), (gr, Jr) = ocp.constraint_jacobian()(w, []), J_ref(w)
        assert J.sparsity() == Jr.sparsity()
        assert float(ca.mmax(ca.fabs(J - Jr))) <= 1e-13 * float(ca.mmax(ca.fabs(Jr)))
        assert np.array_equal(np.asarray(g), np.asarray(gr))


def test_threads_compute_the_same_derivatives(short_locomotion):
    pf = load_problem(short_locomotion())
    spec = parse_tune(pf, "p.yaml")
    one, two = T._setup(pf, spec).ocp, T._setup(pf, spec, threads=2).ocp
    assert (one.options.threads, two.options.threads) == (1, 2)
    rng = np.random.default_rng(2)
    w, lg = one.guess(None, None), rng.standard_normal(one.g.numel())
    for a, b in ((one.lagrangian_hessian()(w, [], 1.0, lg), two.lagrangian_hessian()(w, [], 1.0, lg)),
                 (one.constraint_jacobian()(w, [])[1], two.constraint_jacobian()(w, [])[1])):  # fmt: skip
        assert a.sparsity() == b.sparsity()
        assert np.array_equal(np.asarray(a.nonzeros()), np.asarray(b.nonzeros()))


def test_compiled_derivatives_are_the_interpreted_ones(short_locomotion):
    # the interval derivatives compiled to C (tune.compile, the default) compute what CasADi's
    # virtual machine does, the same operations in the same order: bit for bit
    pf = load_problem(short_locomotion())
    spec = parse_tune(pf, "p.yaml")
    assert spec.compile
    native = T._setup(pf, spec).ocp
    vm = T._setup(pf, dataclasses.replace(spec, compile=False)).ocp
    assert native.derivatives() == vm.derivatives() == "casadi"  # none made yet
    rng = np.random.default_rng(3)
    w, lg = native.guess(None, None), rng.standard_normal(native.g.numel())
    for a, b in ((native.lagrangian_hessian()(w, [], 1.0, lg), vm.lagrangian_hessian()(w, [], 1.0, lg)),
                 (native.constraint_jacobian()(w, [])[1], vm.constraint_jacobian()(w, [])[1])):  # fmt: skip
        assert a.sparsity() == b.sparsity()
        assert np.array_equal(np.asarray(a.nonzeros()), np.asarray(b.nonzeros()))
    assert native.derivatives() == "interval, compiled"
    assert vm.derivatives() == "interval, interpreted"
    assert all(f.class_name() == "External" for d in native._interval_fns.values()
               for f, _, _ in d.values())  # fmt: skip


def test_without_a_compiler_the_derivatives_run_interpreted(
    short_locomotion, tmp_path, monkeypatch
):
    from hopper_opt import codegen

    pf = load_problem(short_locomotion())
    ocp = T._setup(pf, parse_tune(pf, "p.yaml")).ocp  # its integrators compiled before
    cache = tmp_path / "cache"
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(cache))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(codegen, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match="tune.compile: .*interval derivatives run interpreted"):
        ocp.constraint_jacobian()
    assert ocp.derivatives() == "interval, interpreted"
    assert not cache.exists() or not any(cache.iterdir())


def test_only_small_interval_derivatives_are_compiled(short_locomotion, tmp_path, monkeypatch):
    # a derivative of more than OcpOptions.compile_max_instructions SX instructions runs
    # interpreted, with no compiler started and no warning: its compilation would take longer
    # than it saves (minutes at the standing problem's 56 RK4 steps)
    pf = load_problem(short_locomotion())
    ocp = T._setup(pf, parse_tune(pf, "p.yaml")).ocp  # its integrators compiled before
    jac = {m: ocp._interval_derivative(m, "jac")[0].n_instructions() for m in ocp.system.modes}
    hess = {m: ocp._interval_derivative(m, "hess")[0].n_instructions() for m in ocp.system.modes}
    assert max(jac.values()) < min(hess.values())
    cache = tmp_path / "cache"
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(cache))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))  # a compile would warn
    ocp.options = dataclasses.replace(ocp.options, compile_max_instructions=0)
    ocp.constraint_jacobian()
    assert ocp.derivatives() == "interval, interpreted"
    assert not cache.exists()
    monkeypatch.delenv("CC")
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(cache))
    ocp.options = dataclasses.replace(ocp.options, compile_max_instructions=max(jac.values()))
    ocp.lagrangian_hessian()  # the Hessians above the limit: interpreted
    assert ocp.derivatives() == "interval, interpreted"
    assert not cache.exists()
    fresh = T._setup(pf, parse_tune(pf, "p.yaml")).ocp
    fresh.options = dataclasses.replace(fresh.options, compile_max_instructions=max(jac.values()))
    fresh.constraint_jacobian()
    fresh.lagrangian_hessian()
    assert fresh.derivatives() == "interval, partly compiled"
    assert all(f.class_name() == "External" for f, _, _ in fresh._interval_fns["jac"].values())
    assert all(f.class_name() != "External" for f, _, _ in fresh._interval_fns["hess"].values())
    assert len(list(cache.glob("jac_interval_*.so"))) == len(jac)


@pytest.mark.parametrize("value", ["compiled", "1", "[true]"])
def test_tune_compile_is_true_or_false(value):
    path = ROOT / "problems/locomotion.yaml"
    with pytest.raises(ProblemFileError, match="tune.compile: expected true or false"):
        parse_tune(load_problem(path, [f"tune.compile={value}"]), str(path))
    assert not parse_tune(load_problem(path, ["tune.compile=false"]), str(path)).compile


def test_the_nlps_threads_follow_where_the_starts_are_solved(short_locomotion, monkeypatch):
    # every CPU for the derivatives when this process solves the starts; one when workers
    # do (each has its own NLP), or when the caller says so (a sweep's points)
    from hopper_opt.workers import default_jobs

    pf = load_problem(short_locomotion())
    spec = parse_tune(pf, "p.yaml")
    seen = []

    def spy(problem_file, spec, orbit=None, threads=1):
        seen.append(threads)
        raise RuntimeError("set-up reached")

    monkeypatch.setattr(T, "_setup", spy)
    for starts, jobs, threads in ((1, 2, None), (2, 1, None), (2, 2, None), (1, 1, 1)):
        with pytest.raises(RuntimeError, match="set-up reached"):
            T.tune(pf, dataclasses.replace(spec, starts=starts), jobs=jobs, threads=threads)
    assert seen == [default_jobs(), default_jobs(), 1, 1]

"""Models against truths they did not produce.

Every reference here is built in the test itself: the monopod's Lagrangian, the
pendulum's Lagrangian (2.2)-(2.4), the SLIP-T leg force from the massless
leg's force and moment balance, the scaling of Table 3.4 and the
characteristic polynomials of the controller loops.  The package's
expressions are only the things under test.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from hopper_opt import controllers as ctl
from hopper_opt.closed_loop import monopod_system
from hopper_opt.models import (
    FLIGHT_UNKNOWNS,
    MONOPOD_PARAMS,
    MONOPOD_STATES,
    PENDULUM_PARAMS,
    STANCE_UNKNOWNS,
    Monopod,
    Pendulum,
    SlipT,
    SlipTDimensionless,
    controllability_matrix,
    leg_force_closed_form,
    slipt_dimensionless_params,
)
from hopper_opt.problem import load_problem

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
N_POINTS = 40  # random points per check
SEED = 20240611
SX = ca.SX


# ----------------------------------------------------------------------------
# random physical points
# ----------------------------------------------------------------------------


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def random_monopod_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "g": 9.81,
        "k": rng.uniform(1e3, 3e4),
        "d": rng.uniform(0.0, 300.0),
        "m_rw": _loguniform(rng, 0.1, 10.0),
        "m_b": _loguniform(rng, 0.1, 10.0),
        "m_t": _loguniform(rng, 0.1, 10.0),
        "I_rw": _loguniform(rng, 1e-4, 1.0),
        "I_b": _loguniform(rng, 1e-4, 1.0),
        "rho_0": rng.uniform(0.1, 0.5),
        "K_drag": rng.uniform(0.0, 1e-3),
    }


def random_monopod_state(rng: np.random.Generator, rho_0: float, phase: str) -> dict[str, float]:
    """A state with the body above the toe and rho in (0.5, 1.5) rho_0."""
    rho = rng.uniform(0.5, 1.5) * rho_0
    phi = rng.uniform(-1.2, 1.2)  # |phi| < 69 deg: body above the toe
    y_t = rng.uniform(-1.0, 1.0)
    z_t = 0.0 if phase == "stance" else rng.uniform(0.0, 0.5)
    s = {
        "y_t": y_t,
        "z_t": z_t,
        "y_b": y_t - rho * np.sin(phi),
        "z_b": z_t + rho * np.cos(phi),
        "beta": rng.uniform(-10, 10),
        "alpha": rng.uniform(-0.5, 0.5),
        "dy_b": rng.normal(0, 2),
        "dz_b": rng.normal(0, 2),
        "dy_t": 0.0 if phase == "stance" else rng.normal(0, 2),
        "dz_t": 0.0 if phase == "stance" else rng.normal(0, 2),
        "dbeta": rng.normal(0, 100),
        "dalpha": rng.normal(0, 5),
    }
    assert s["z_b"] > s["z_t"]
    return s


def random_points(rng, phase, n=N_POINTS):
    """(params, state, tau_hip, tau_rw) tuples."""
    out = []
    for _ in range(n):
        p = random_monopod_params(rng)
        s = random_monopod_state(rng, p["rho_0"], phase)
        out.append((p, s, rng.normal(0, 10), rng.normal(0, 10)))
    return out


def monopod_inputs(p, s, tau_hip, tau_rw):
    return (
        np.array([s[n] for n in MONOPOD_STATES]),
        np.array([p[n] for n in MONOPOD_PARAMS]),
        tau_hip,
        tau_rw,
    )


@pytest.fixture(scope="module")
def monopod() -> Monopod:
    return Monopod.build()


def _fn(model: Monopod, outs, name="f") -> ca.Function:
    return ca.Function(name, [model.x, model.p, model.tau_hip, model.tau_rw], outs)


# ----------------------------------------------------------------------------
# 1. block elimination solves M x = f
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("phase", ["flight", "stance"])
def test_elimination_solves_mass_matrix_system(monopod, phase):
    names = FLIGHT_UNKNOWNS if phase == "flight" else STANCE_UNKNOWNS
    M, f = monopod.mass_matrix(phase)
    elim = monopod.solve(phase)
    qr = monopod.solve(phase, method="qr")
    F = _fn(monopod, [M, f, ca.vertcat(*[elim[n] for n in names]),
                      ca.vertcat(*[qr[n] for n in names])])  # fmt: skip
    rng = np.random.default_rng(SEED)
    worst_res = worst_qr = 0.0
    for point in random_points(rng, phase):
        Mn, fn, xe, xq = (np.asarray(v, float) for v in F(*monopod_inputs(*point)))
        fn, xe, xq = fn.ravel(), xe.ravel(), xq.ravel()
        # backward error of the elimination as a solution of M x = f
        res = np.linalg.norm(Mn @ xe - fn, np.inf)
        scale = np.linalg.norm(Mn, np.inf) * np.linalg.norm(xe, np.inf) + np.linalg.norm(fn, np.inf)
        worst_res = max(worst_res, res / scale)
        # forward difference to the QR solution, allowing for the conditioning of M
        cond = np.linalg.cond(Mn, np.inf)
        worst_qr = max(
            worst_qr, np.linalg.norm(xe - xq, np.inf) / np.linalg.norm(xq, np.inf) / cond
        )
    # both are double-precision solutions of a 10x10 system: residuals are O(eps)
    assert worst_res < 1e-10, worst_res
    # forward error of two backward-stable solvers is bounded by cond(M)*O(eps)
    assert worst_qr < 1e-10, worst_qr


# ----------------------------------------------------------------------------
# 2. independent Lagrangian of the monopod
# ----------------------------------------------------------------------------


def _euler_lagrange(q, dq, T, V, Q):
    """q'' of d/dt dL/dq' - dL/dq = Q with L = T - V."""
    L = T - V
    dL_ddq = ca.gradient(L, dq)
    Mq = ca.jacobian(dL_ddq, dq)
    rhs = Q + ca.gradient(L, q) - ca.jacobian(dL_ddq, q) @ dq
    return ca.solve(Mq, rhs)


def lagrangian_monopod(phase: str) -> ca.Function:
    """(state 12, params, tau_hip, tau_rw) -> accelerations in MONOPOD_STATES order.

    Written from scratch: flight q = (y_b, z_b, alpha, beta, y_t, z_t), stance
    the toe pinned, q = (y_b, z_b, alpha, beta).
    """
    P = {n: SX.sym(n) for n in MONOPOD_PARAMS}
    tau_hip, tau_rw = SX.sym("tau_hip"), SX.sym("tau_rw")
    y_b, z_b, al, be, y_t, z_t = (SX.sym(n) for n in ("y_b", "z_b", "al", "be", "y_t", "z_t"))
    dy_b, dz_b, dal, dbe, dy_t, dz_t = (
        SX.sym(n) for n in ("dy_b", "dz_b", "dal", "dbe", "dy_t", "dz_t")
    )
    M_B = P["m_b"] + P["m_rw"]
    if phase == "flight":
        q = ca.vertcat(y_b, z_b, al, be, y_t, z_t)
        dq = ca.vertcat(dy_b, dz_b, dal, dbe, dy_t, dz_t)
    else:
        q = ca.vertcat(y_b, z_b, al, be)
        dq = ca.vertcat(dy_b, dz_b, dal, dbe)
    T = (
        0.5 * M_B * (dy_b**2 + dz_b**2)
        + 0.5 * P["I_b"] * dal**2
        + 0.5 * P["I_rw"] * (dal + dbe) ** 2
    )
    V = M_B * P["g"] * z_b
    if phase == "flight":
        T += 0.5 * P["m_t"] * (dy_t**2 + dz_t**2)
        V += P["m_t"] * P["g"] * z_t
    rho = ca.sqrt((y_b - y_t) ** 2 + (z_b - z_t) ** 2)
    V += 0.5 * P["k"] * (rho - P["rho_0"]) ** 2
    J_rho = ca.jacobian(rho, q)
    drho = J_rho @ dq
    phi = ca.atan2(y_t - y_b, z_b - z_t)
    wheel_abs = al + be
    w = dal + dbe  # the wheel's rate against the still air
    Q = (
        -P["d"] * drho * J_rho.T
        + tau_hip * ca.jacobian(phi - al, q).T
        + tau_rw * ca.jacobian(be, q).T
        - P["K_drag"] * ca.sign(w) * w**2 * ca.jacobian(wheel_abs, q).T
    )
    qdd = _euler_lagrange(q, dq, T, V, Q)
    zero = SX(0)
    if phase == "flight":
        acc = {"y_b": qdd[0], "z_b": qdd[1], "alpha": qdd[2], "beta": qdd[3],
               "y_t": qdd[4], "z_t": qdd[5]}  # fmt: skip
    else:
        acc = {"y_b": qdd[0], "z_b": qdd[1], "alpha": qdd[2], "beta": qdd[3],
               "y_t": zero, "z_t": zero}  # fmt: skip
    x = ca.vertcat(y_b, z_b, y_t, z_t, be, al, dy_b, dz_b, dy_t, dz_t, dbe, dal)
    p = ca.vertcat(*[P[n] for n in MONOPOD_PARAMS])
    order = ("y_b", "z_b", "y_t", "z_t", "beta", "alpha")
    # leg force on the body from Newton on body + wheel, ground force from the toe
    F_leg = ca.vertcat(M_B * acc["y_b"], M_B * (acc["z_b"] + P["g"]))
    F_ground = F_leg + ca.vertcat(0, P["m_t"] * P["g"])
    # closed form: axial spring-damper along e_r and the perpendicular part set by
    # the moment balance of the massless leg about the toe, rho * (e_r x F) = tau_hip
    e_r = ca.vertcat(y_b - y_t, z_b - z_t) / rho
    n_r = ca.vertcat(-e_r[1], e_r[0])  # e_r turned +90 deg: e_r x n_r = 1
    F_s = -P["k"] * (rho - P["rho_0"]) - P["d"] * drho
    F_closed = F_s * e_r + tau_hip / rho * n_r
    return ca.Function(
        f"lagrange_{phase}",
        [x, p, tau_hip, tau_rw],
        [ca.vertcat(*[acc[n] for n in order]), F_leg, F_ground, F_closed],
    )


def _rel_err(a, b, floor):
    """Component-wise |a-b| / max(|b|, floor)."""
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), floor))


@pytest.mark.parametrize("phase", ["flight", "stance"])
def test_monopod_against_independent_lagrangian(monopod, phase):
    ref = lagrangian_monopod(phase)
    sol = monopod.solve(phase)
    fy, fz = leg_force_closed_form(monopod)
    F = _fn(monopod, [monopod.rhs(phase)[6:],
                      ca.vertcat(sol["F_leg_y"], sol["F_leg_z"]),
                      ca.vertcat(sol["F_ground_y"], sol["F_ground_z"]),
                      ca.vertcat(fy, fz)])  # fmt: skip
    rng = np.random.default_rng(SEED + 1)
    worst = dict.fromkeys(("acc", "leg", "ground", "closed", "project"), 0.0)
    for point in random_points(rng, phase):
        args = monopod_inputs(*point)
        a_m, fl_m, fg_m, fc_m = (np.asarray(v, float).ravel() for v in F(*args))
        a_l, fl_l, fg_l, fc_l = (np.asarray(v, float).ravel() for v in ref(*args))
        # floor: a component that is ~0 is compared on the scale of the vector
        worst["acc"] = max(worst["acc"], _rel_err(a_m, a_l, 1e-3 * np.max(np.abs(a_l))))
        fscale = 1e-3 * np.max(np.abs(fl_l))
        worst["leg"] = max(worst["leg"], _rel_err(fl_m, fl_l, fscale))
        worst["closed"] = max(worst["closed"], _rel_err(fc_l, fl_l, fscale))
        worst["project"] = max(worst["project"], _rel_err(fc_m, fc_l, fscale))
        if phase == "stance":
            worst["ground"] = max(worst["ground"], _rel_err(fg_m, fg_l, fscale))
            # F_ground_z = F_leg_z + m_t g, the massless leg on the resting toe
            p = point[0]
            assert fg_m[1] == pytest.approx(fl_m[1] + p["m_t"] * p["g"], rel=1e-12, abs=1e-9)
        else:
            assert np.all(fg_m == 0.0)
    # the two derivations differ only by rounding (O(1e-15)); 1e-9 leaves room for
    # cancellation in beta'' = tau/I_rw - alpha'' with I_rw down to 1e-4
    assert worst["acc"] < 1e-9, worst
    # forces are products/sums of a few rounded terms: same argument
    assert max(worst["leg"], worst["ground"], worst["closed"], worst["project"]) < 1e-9, worst


# ----------------------------------------------------------------------------
# 3. pendulum (2.9), linearisation, controllability
# ----------------------------------------------------------------------------


def lagrangian_pendulum() -> ca.Function:
    """(x, p, tau, tau_d) -> x' from (2.2)-(2.4); generalized forces (tau_d, tau)."""
    P = {n: SX.sym(n) for n in PENDULUM_PARAMS}
    th, be, dth, dbe = SX.sym("th"), SX.sym("be"), SX.sym("dth"), SX.sym("dbe")
    tau, tau_d = SX.sym("tau"), SX.sym("tau_d")
    m = P["m_rw"] + P["m_p"]
    rho = (P["m_rw"] * P["rho_rw"] + P["m_p"] * P["rho_p"]) / m  # (2.5)
    inertia = P["I_p"] + P["m_rw"] * P["rho_rw"] ** 2 + P["m_p"] * P["rho_p"] ** 2  # (2.3)
    T = 0.5 * P["I_rw"] * (dbe + dth) ** 2 + 0.5 * inertia * dth**2  # (2.2)
    V = m * P["g"] * rho * (1 - ca.cos(th))  # (2.4)
    q, dq = ca.vertcat(th, be), ca.vertcat(dth, dbe)
    qdd = _euler_lagrange(q, dq, T, V, ca.vertcat(tau_d, tau))
    x = ca.vertcat(th, be, dth, dbe)
    p = ca.vertcat(*[P[n] for n in PENDULUM_PARAMS])
    return ca.Function("lagrange_pendulum", [x, p, tau, tau_d], [ca.vertcat(dq, qdd)])


def _pendulum_problem_params(case="pd"):
    prob = load_problem(PROBLEMS / "pendulum.yaml").case(case)
    return prob, np.array([prob.parameters[n] for n in PENDULUM_PARAMS])


def test_pendulum_against_its_lagrangian():
    pend = Pendulum.build()
    td = SX.sym("tau_d")
    model = ca.Function("pend", [pend.x, pend.p, pend.tau, td], [pend.rhs(tau_d=td)])
    ref = lagrangian_pendulum()
    rng = np.random.default_rng(SEED + 2)
    worst = 0.0
    for _ in range(N_POINTS):
        p = np.array([9.81, _loguniform(rng, 0.01, 5), _loguniform(rng, 0.01, 5),
                      _loguniform(rng, 1e-5, 1e-2), _loguniform(rng, 1e-4, 1e-1),
                      rng.uniform(0.05, 1.0), rng.uniform(0.05, 1.0)])  # fmt: skip
        x = np.array([rng.uniform(-7, 7), rng.uniform(-7, 7), rng.normal(0, 5), rng.normal(0, 200)])
        tau, tau_d = rng.normal(0, 1), rng.normal(0, 0.1)
        a = np.asarray(model(x, p, tau, tau_d)).ravel()
        b = np.asarray(ref(x, p, tau, tau_d)).ravel()
        worst = max(worst, _rel_err(a, b, 1e-3 * np.max(np.abs(b))))
    # same equations, different rounding: O(1e-15); 1e-10 is a wide margin
    assert worst < 1e-10, worst


def test_pendulum_linearisation_against_finite_differences():
    _, pnum = _pendulum_problem_params()
    pend = Pendulum.build()
    A_s, B_s = pend.linearisation()
    lin = ca.Function("lin", [pend.p], [A_s, B_s])
    A, B = (np.asarray(v, float) for v in lin(pnum))
    f = ca.Function("f", [pend.x, pend.p, pend.tau], [pend.rhs()])
    x0 = np.array([np.pi, 0.0, 0.0, 0.0])  # upright, at rest; state order of Pendulum.x
    h = 1e-6
    A_fd = np.zeros((4, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        A_fd[:, j] = (np.asarray(f(x0 + e, pnum, 0.0)) - np.asarray(f(x0 - e, pnum, 0.0))).ravel()
    A_fd /= 2 * h
    B_fd = (np.asarray(f(x0, pnum, h)) - np.asarray(f(x0, pnum, -h))).ravel() / (2 * h)
    # central differences: truncation h^2/6 |f'''| ~ 1e-12 |A|, rounding eps/h ~ 1e-10
    assert np.allclose(A, A_fd, rtol=1e-7, atol=1e-7 * np.abs(A).max())
    assert np.allclose(B.ravel(), B_fd, rtol=1e-7, atol=1e-7 * np.abs(B).max())


def test_pendulum_controllability_full_rank():
    _, pnum = _pendulum_problem_params()
    pend = Pendulum.build()
    A_s, B_s = pend.linearisation()
    A, B = (np.asarray(v, float) for v in ca.Function("lin", [pend.p], [A_s, B_s])(pnum))
    C = controllability_matrix(A, B)
    C_np = np.column_stack([np.linalg.matrix_power(A, i) @ B for i in range(4)])
    # the same products in the same order: identical up to rounding
    assert np.allclose(C, C_np, rtol=1e-14, atol=0)
    assert np.linalg.matrix_rank(C_np) == 4
    s = np.linalg.svd(C_np, compute_uv=False)
    # far from rank-deficient: the smallest singular value is not a rounding artefact
    assert s[-1] / s[0] > 1e-8, s


# ----------------------------------------------------------------------------
# 4. SLIP-T (3.4)/(3.5) and its dimensionless form (3.9)/(3.10)
# ----------------------------------------------------------------------------


def slipt_reference(x, p, tau, phase):
    """Accelerations from the leg force, derived here from the massless leg.

    F on the body: spring-damper F_s along e_r = (body - toe)/rho, and the part
    perpendicular to the leg fixed by the leg's moment balance, rho (e_r x F) = tau.
    Stance: body F/m_b - g, toe pinned; flight: toe -F/m_t - g, body ballistic.
    """
    g, k, d, m_b, m_t, rho_0 = p
    b, t = x[0:2], x[2:4]
    vb, vt = x[4:6], x[6:8]
    rho = np.linalg.norm(b - t)
    e_r = (b - t) / rho
    n_r = np.array([-e_r[1], e_r[0]])
    drho = e_r @ (vb - vt)
    F = (-k * (rho - rho_0) - d * drho) * e_r + tau / rho * n_r
    grav = np.array([0.0, -g])
    if phase == "stance":
        acc = np.concatenate([F / m_b + grav, [0.0, 0.0]])
    else:
        acc = np.concatenate([grav, -F / m_t + grav])
    return np.concatenate([vb, vt, acc])


def _random_slipt(rng, phase):
    p = np.array([9.81, rng.uniform(1e3, 3e4), rng.uniform(0, 300), _loguniform(rng, 0.1, 10),
                  _loguniform(rng, 0.1, 10), rng.uniform(0.1, 0.5)])  # fmt: skip
    rho = rng.uniform(0.5, 1.5) * p[5]
    phi = rng.uniform(-1.2, 1.2)
    t = np.array([rng.uniform(-1, 1), 0.0 if phase == "stance" else rng.uniform(0, 0.5)])
    b = t + rho * np.array([-np.sin(phi), np.cos(phi)])
    vb = rng.normal(0, 2, 2)
    vt = np.zeros(2) if phase == "stance" else rng.normal(0, 2, 2)
    return np.concatenate([b, t, vb, vt]), p, rng.normal(0, 10)


@pytest.mark.parametrize("phase", ["flight", "stance"])
def test_slipt_against_leg_force_closed_form(phase):
    m = SlipT.build()
    f = ca.Function("f", [m.x, m.p, m.tau], [m.rhs(phase)])
    rng = np.random.default_rng(SEED + 3)
    worst = 0.0
    for _ in range(N_POINTS):
        x, p, tau = _random_slipt(rng, phase)
        a = np.asarray(f(x, p, tau)).ravel()
        b = slipt_reference(x, p, tau, phase)
        worst = max(worst, _rel_err(a, b, 1e-3 * np.max(np.abs(b))))
    # two rounding-level evaluations of the same force balance
    assert worst < 1e-10, worst


@pytest.mark.parametrize("phase", ["flight", "stance"])
def test_slipt_dimensionless_matches_scaled_dimensional(phase):
    dim, nd = SlipT.build(), SlipTDimensionless.build()
    f = ca.Function("f", [dim.x, dim.p, dim.tau], [dim.rhs(phase)])
    fbar = ca.Function("fbar", [nd.x, nd.p, nd.tau], [nd.rhs(phase)])
    rng = np.random.default_rng(SEED + 4)
    worst = 0.0
    for _ in range(N_POINTS):
        x, p, tau = _random_slipt(rng, phase)
        g, k, d, m_b, m_t, rho_0 = p
        lam = np.sqrt(rho_0 / g)  # (3.7), the time scale
        q = slipt_dimensionless_params(g, k, d, m_b, m_t, rho_0)
        assert q["lambda"] == pytest.approx(lam, rel=1e-15)
        # Table 3.4 with m = m_b: lengths by rho_0, time by lambda, tau by m g rho_0
        xbar = np.concatenate([x[:4] / rho_0, x[4:] * lam / rho_0])
        taubar = tau / (m_b * g * rho_0)
        got = np.asarray(fbar(xbar, [q["kappa"], q["c"], q["n_t"]], taubar)).ravel()
        # d/dt_bar = lambda d/dt: positions' rates scale by lambda/rho_0, velocities' by lambda^2/rho_0
        want = np.asarray(f(x, p, tau)).ravel() * np.r_[[lam / rho_0] * 4, [lam**2 / rho_0] * 4]
        worst = max(worst, _rel_err(got, want, 1e-3 * np.max(np.abs(want))))
    # exact rescaling; differences are rounding in a handful of products
    assert worst < 1e-10, worst


# ----------------------------------------------------------------------------
# 5. controllers: the thesis's gains stabilise
# ----------------------------------------------------------------------------

I_B_TABLES = {"Table 4.4": 0.013, "Table 4.5": 0.23465, "Table 5.1": 0.0156}


def _attitude_jacobian(wheel_law: str, I_b: float, gains: dict[str, float]) -> np.ndarray:
    """d(alpha', alpha'', int_alpha')/d(alpha, alpha', int_alpha) of the closed loop."""
    sys = monopod_system(wheel_law, "none")
    ids = [sys.index(n) for n in ("alpha", "dalpha", "int_alpha")]
    rows = ca.vertcat(*[sys.rhs["stance"][i] for i in ids])
    J = ca.jacobian(rows, ca.vertcat(*[sys.X[i] for i in ids]))
    vals = {"g": 9.81, "k": 15000.0, "d": 100.0, "m_rw": 1.0, "m_b": 3.0, "m_t": 0.2,
            "I_rw": 0.002, "I_b": I_b, "rho_0": 0.3, "K_drag": 0.0}  # fmt: skip
    vals |= {n: 0.0 for n in sys.param_names if n not in vals} | gains
    P = np.array([vals[n] for n in sys.param_names])
    x = np.zeros(len(sys.state_names))
    x[sys.index("z_b")] = 0.3  # a valid stance state; the attitude block does not depend on it
    return np.asarray(ca.Function("J", [sys.X, sys.P], [J])(x, P), float)


@pytest.mark.parametrize("table", sorted(I_B_TABLES))
def test_wheel_pd_and_pid_stabilise_body_attitude(table):
    I_b = I_B_TABLES[table]
    J = _attitude_jacobian("pd", I_b, {"wheel.k_p": 40.0, "wheel.k_d": 20.0})[:2, :2]
    ev = np.linalg.eigvals(J)
    # I_b alpha'' = -tau_rw with tau_rw = k_p alpha + k_d alpha': s^2 + (k_d/I_b) s + k_p/I_b
    want = np.roots([1.0, 20.0 / I_b, 40.0 / I_b])
    assert np.all(ev.real < 0), ev
    # eigenvalues of a 2x2 matrix vs roots of its polynomial: rounding only
    assert np.allclose(np.sort_complex(ev), np.sort_complex(want), rtol=1e-9)
    J = _attitude_jacobian("pid", I_b, {"wheel.k_p": 40.0, "wheel.k_d": 20.0, "wheel.k_i": 100.0})
    ev = np.linalg.eigvals(J)
    want = np.roots([1.0, 20.0 / I_b, 40.0 / I_b, 100.0 / I_b])
    assert np.all(ev.real < 0), ev
    # 3x3 with widely spread roots (|s| from ~1 to ~1500): relative 1e-8 is rounding
    assert np.allclose(np.sort_complex(ev), np.sort_complex(want), rtol=1e-8)


def _pendulum_lumped(params):
    m = params["m_rw"] + params["m_p"]
    rho = (params["m_rw"] * params["rho_rw"] + params["m_p"] * params["rho_p"]) / m
    inertia = (
        params["I_p"]
        + params["m_rw"] * params["rho_rw"] ** 2
        + params["m_p"] * params["rho_p"] ** 2
    )
    return m, rho, inertia


@pytest.mark.parametrize(
    ("case", "poles"), [("pd", (-6.0, -8.0)), ("pd_wheel_speed", (-6.0, -8.0, -2.0))]
)
def test_pendulum_gains_place_claimed_poles(case, poles):
    prob, pnum = _pendulum_problem_params(case)
    c = prob.controllers["pendulum"]
    m, rho, inertia = _pendulum_lumped(prob.parameters)
    placed = ctl.pendulum_pole_placement(
        m, prob.parameters["g"], rho, inertia, prob.parameters["I_rw"], poles
    )
    for k, v in placed.items():
        # the file prints 9 significant digits
        assert c[k] == pytest.approx(v, rel=1e-7), (k, c[k], v)
    pend = Pendulum.build()
    A_s, B_s = pend.linearisation()
    A, B = (np.asarray(v, float) for v in ca.Function("lin", [pend.p], [A_s, B_s])(pnum))
    # state (theta - pi, beta, theta', beta'); tau on the reaction (controllers docstring)
    K = np.array([c["k_p"], 0.0, c["k_d"], 0.0])
    if case == "pd_wheel_speed":
        K += c["k_w"] * np.array([0.0, 0.0, 1.0, 1.0])  # k_w (beta' + theta')
    ev = np.sort(np.linalg.eigvals(A + B @ K[None, :]).real)
    # the wheel angle beta never acts back: one zero pole (two for the PD)
    want = np.sort(np.r_[poles, [0.0] * (4 - len(poles))])
    # gains rounded to 9 digits move the poles by ~1e-7 relative; the zero
    # eigenvalues of the decoupled wheel chain come out at ~sqrt(eps)*|A| at worst
    assert np.allclose(ev, want, rtol=1e-6, atol=1e-6), ev

"""The multiple-shooting NLP against a problem whose optimum is known in closed form."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from hopper_opt.closed_loop import HybridSystem
from hopper_opt.ocp import MultiPhaseOcp, OcpOptions, Phase


def double_integrator(r: float) -> tuple[HybridSystem, ca.SX]:
    """x'' = u with u = -k_p x - k_d x'; integrand x^2 + x'^2 + r u^2."""
    X = ca.SX.sym("X", 2)
    P = ca.SX.sym("P", 2)
    u = -P[0] * X[0] - P[1] * X[1]
    sys_ = HybridSystem(
        X=X, P=P, state_names=("x", "dx"), param_names=("k_p", "k_d"), modes=("free",),
        rhs={"free": ca.vertcat(X[1], u)}, guards=(), outputs={"u": {"free": u}},
    )  # fmt: skip
    return sys_, X[0] ** 2 + X[1] ** 2 + r * u**2


@pytest.mark.parametrize("r", [0.5, 2.0])
def test_pd_gains_recover_lqr_optimum(r):
    # LQR is optimal over all causal policies and is itself the static law
    # u = -K x, so over PD gains the optimum of the integral of x'Qx + r u^2 is
    # K = R^-1 B' P with P from the Riccati equation, for every start x0.
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Pr = solve_continuous_are(A, B, np.eye(2), np.array([[r]]))
    K = (B.T @ Pr / r).ravel()
    J_inf = float(np.array([1.0, 0.0]) @ Pr @ np.array([1.0, 0.0]))
    sys_, L = double_integrator(r)
    T = 40.0  # the tail beyond T weighs exp(-2*sigma*T) < 1e-20 here
    ph = Phase(mode="free", end_guard=None, params=np.zeros(2), duration_guess=T, fixed_duration=T)
    ocp = MultiPhaseOcp(
        sys_, ("x", "dx"), L, [ph],
        {"k_p": (0.01, 20.0, 1.0), "k_d": (0.01, 20.0, 1.0)}, np.array([1.0, 0.0]),
        options=OcpOptions(intervals={"free": 400}, steps=4),
    )  # fmt: skip
    sol = ocp.solve(ocp.guess([T]), {"ipopt.print_level": 0, "ipopt.tol": 1e-12})
    assert sol.success, sol.status
    # RK4 with h = 0.025 s: relative error ~ (h*|lambda|)^4 / 100 < 1e-7
    assert sol.params["k_p"] == pytest.approx(K[0], rel=1e-4)
    assert sol.params["k_d"] == pytest.approx(K[1], rel=1e-4)
    assert sol.objective * T == pytest.approx(J_inf, rel=1e-4)
    assert sol.history["objective"][-1] == pytest.approx(sol.objective, rel=1e-9)

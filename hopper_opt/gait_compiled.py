"""The gait planner's stride solve as one CasADi Function (compiled to C).

At an apex the planner of :mod:`hopper_opt.gait` solves two equations in the
stride commands u = (psi_td, xi_td): hip work = energy gap + loss estimate, and
predicted apex speed = target.  Each evaluation of those residuals runs the
approximate stance map, whose ``refinements + 1`` passes each find a liftoff
time T_i as the root of the spring force F_s(T_i) = 0 along the pass's
closed-form trajectory.  In pure Python that is ~0.25 ms per evaluation and
~0.9 ms per apex.

Here the same formulas (``gait._Trajectory``, ``gait._rest_length``,
``gait._spring_force``, written once for floats, arrays and CasADi symbols) make
one square system in (psi_td, xi_td, T_0, ..., T_r), r = refinements: the two
planner residuals and the r + 1 liftoff equations.  Newton's method with its
exact Jacobian (CasADi's automatic differentiation) solves it from the last
stride's solution (the warm start) or from the cold start's first guess:
2 evaluations of the system at a settled gait, up to 12 while the gait changes,
10 us each compiled (an 8 s locomotion run: the planner's 30 apexes in about
5 ms instead of 27 ms).  A root is accepted only if the Python stance map
would take the same liftoff times (each inside the scan bracket that
``gait._liftoff_time`` checks for a guessed root, between 0.4 and 1.5 pi/wd),
the stance is feasible (leg compressing at touchdown, underdamped, positive
liftoff kinetic energy) and the root is interior (the conditions of
``GaitController.commands``); otherwise the caller runs the Python solve from
the same start.  Where both converge they agree to the solvers' tolerances
(~1e-10).  Where the Python solve's Broyden steps do not converge, Newton with
the exact Jacobian may still find the interior root, and the commands are
that root instead of the clipped result of the Python fallback (the
alternation of 1-D solves); measured in 6 of 9,600 randomised apexes, all far
outside the shipped problems (toe masses of 2-5 kg of 7, springs of 6 and
25 kN/m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .codegen import FLAGS_LARGE, compiled_or_interpreted
from .gait import (
    _GL_W,
    _GL_X,
    ApexPrediction,
    _rest_length,
    _spring_force,
    _Trajectory,
    cartesian_from_polar,
)

SX = ca.SX

# Newton on the stride system: step tolerance (the Python solve's Broyden stops at
# 1e-10 on (psi_td, xi_td)) and iteration cap.
NEWTON_TOL = 1e-11
NEWTON_MAX_ITER = 30
# the liftoff times are settled (Newton on them alone) before a full step while their
# step is above this
SETTLE_TOL = 1e-6

PARAMS = ("z", "dy", "dz", "bias", "z_target", "dy_target", "kappa", "c", "toe_mass")


def stride_system(refinements: int = 2) -> ca.Function:
    """The planner's stride equations and their Jacobian as one CasADi Function (dimensionless).

    Inputs: u = (psi_td, xi_td, T_0..T_r) with r = ``refinements`` (n = r + 1
    passes), and the parameters PARAMS (apex z, dy, dz; loss bias; targets z*,
    dy*; kappa, c; m_t/m).  Outputs: R (n + 2: energy residual
    W - (E* - E + E_loss), speed residual dy_next - dy*, F_s(T_i) of each
    pass), the Newton step J^-1 R (J = dR/du),
    the Newton step of the liftoff times alone (psi_td, xi_td held), ``jac`` the
    total derivatives of the two planner residuals in (psi_td, xi_td) with the
    liftoff equations held (row-major, as ``gait._broyden``'s), and ``info``: the bracket
    values F_s(a_i), F_s(a_i + h) of each pass (a_i the scan point below T_i,
    h = 0.1*pi/wd), pi/wd, the compression rate rho' at touchdown, w^2 - sigma^2,
    the liftoff kinetic energy, and the prediction (z_next, dy_next, W,
    int rho'^2, E_lo, |v_td|).  Formulas of :func:`gait.predict_apex` and
    :func:`gait.slipt_stance_map`, the liftoff time of each pass an unknown.
    """
    n = refinements + 1
    u = SX.sym("u", 2 + n)
    q = SX.sym("q", len(PARAMS))
    psi, xi = u[0], u[1]
    z, dy, dz, bias, z_t, dy_t, kappa, c, mt = (q[i] for i in range(len(PARAMS)))
    # apex -> touchdown (gait.apex_to_touchdown), touchdown geometry (gait.touchdown_angle)
    h_td = xi * ca.cos(psi)
    dz_td = -ca.sqrt(dz * dz + 2.0 * (z - h_td))
    dy_td = dy
    theta = ca.sign(psi) * ca.acos(h_td)
    D = xi * ca.sin(psi) - ca.sin(theta)
    s, cps = ca.sin(psi), ca.cos(psi)
    dxi = -dy_td * s + dz_td * cps
    dpsi = -(dy_td * cps + dz_td * s) / xi
    slope_td = _rest_length(psi, D, ca)[1]
    compression = dxi - slope_td * dpsi
    p = xi * xi * dpsi
    w2 = kappa + 3.0 * p * p
    sig = 0.5 * c
    wd = ca.sqrt(w2 - sig * sig)
    l1 = slope_td * p
    half = math.pi / wd
    h_scan, t_scan = 0.1 * half, 0.4 * half  # gait._liftoff_time's scan
    liftoff, bracket = [], []
    for i in range(n):
        T = u[2 + i]
        traj = _Trajectory(psi, p, w2, sig, wd, xi, dxi, kappa, c, l1)
        liftoff.append(_spring_force(traj, T, D, kappa, c, ca)[0])
        a = t_scan + h_scan * ca.floor((T - t_scan) / h_scan)
        bracket += [_spring_force(traj, a, D, kappa, c, ca)[0],
                    _spring_force(traj, a + h_scan, D, kappa, c, ca)[0]]  # fmt: skip
        l1 = (_rest_length(traj.state(T, ca)[2], D, ca)[0] - xi) / T
    xi_lo, dxi_lo, psi_lo = traj.state(T, ca)
    dpsi_lo = p / (xi_lo * xi_lo)
    tq = T * ca.DM(_GL_X)
    fq, ldq, rdq = _spring_force(traj, tq, D, kappa, c, ca)
    wq = T * ca.DM(_GL_W)
    W = ca.dot(wq, fq * ldq)
    rate = ca.dot(wq, rdq * rdq)
    _, z_lo, vy_lo, vz_lo = cartesian_from_polar(xi_lo, psi_lo, dxi_lo, dpsi_lo, ca)
    # gait.predict_apex: liftoff speed from the energy balance, direction from the stance
    v_td2 = dy_td * dy_td + dz_td * dz_td
    e_apex = z + 0.5 * (dy * dy + dz * dz)
    e_lo = e_apex + W - bias - c * rate - 0.5 * mt * v_td2
    kin = e_lo - z_lo
    scale = ca.sqrt(2.0 * kin) / ca.sqrt(vy_lo * vy_lo + vz_lo * vz_lo)
    vy, vz = vy_lo * scale, vz_lo * scale
    z_next = z_lo + 0.5 * ca.fmax(vz, 0.0) ** 2
    # GaitController.commands: the two residuals
    e_gap = (z_t + 0.5 * dy_t * dy_t) - e_apex
    loss = c * rate + 0.5 * mt * v_td2 + bias
    R = ca.vertcat(W - (e_gap + loss), vy - dy_t, *liftoff)
    J = ca.jacobian(R, u)
    A, B, C, E = J[:2, :2], J[:2, 2:], J[2:, :2], J[2:, 2:]
    step = ca.solve(J, R)  # the Newton step
    settle = ca.solve(E, R[2:])  # the Newton step of the liftoff times alone
    total = A - ca.mtimes(B, ca.solve(E, C))  # d(planner residuals)/d(psi_td, xi_td)
    info = ca.vertcat(*bracket, half, compression, w2 - sig * sig, kin,
                      z_next, vy, W, rate, e_lo, ca.sqrt(v_td2))  # fmt: skip
    return ca.Function("gait_stride", [u, q], [R, step, settle, ca.vec(total.T), info],
                       ["u", "q"], ["R", "step", "settle", "jac", "info"])  # fmt: skip


@dataclass(frozen=True)
class StrideSolution:
    """A root of the stride system (dimensionless): commands, the prediction there.

    jac: the total derivatives of the two planner residuals in (psi_td, xi_td)
    with the liftoff times following (row-major, as ``gait._broyden``'s);
    prediction: :func:`gait.predict_apex` at the root (its liftoff times the
    root's); evaluations: of the system in this solve.
    """

    psi: float
    xi: float
    jac: tuple[float, float, float, float]
    prediction: ApexPrediction
    evaluations: int


_FUNCTIONS: dict[tuple[int, bool], ca.Function] = {}


class StrideSolver:
    """Newton on :func:`stride_system` from a start, compiled to C when possible.

    ``compile`` False (or no C compiler): CasADi's interpreter, the same numbers.
    ``evaluations`` counts the calls of the system (all solves).
    """

    def __init__(self, refinements: int = 2, compile: bool = True):
        key = (int(refinements), bool(compile))
        f = _FUNCTIONS.get(key)
        if f is None:  # built once per process: ~0.1 s (loading a compiled one included)
            f = stride_system(refinements)
            if compile:
                # 15.5k instructions of straight-line code: gcc -O1 builds it in 4.9 s, -O2 in
                # 6.6 s, for 10 us per evaluation against 9 us
                what = "the gait planner's solves"
                f = compiled_or_interpreted([f], "simulation.compile", what, FLAGS_LARGE)[0]
            _FUNCTIONS[key] = f
        self.n = n = refinements + 1
        self.f = f
        self._u = np.zeros(2 + n)
        self._q = np.zeros(len(PARAMS))
        self._R = np.zeros(2 + n)
        self._step = np.zeros(2 + n)
        self._settle = np.zeros(n)
        self._jac = np.zeros(4)
        self._info = np.zeros(2 * n + 10)
        self.buf, self._eval = f.buffer()
        for k, a in enumerate((self._u, self._q)):
            self.buf.set_arg(k, memoryview(a))
        for k, a in enumerate((self._R, self._step, self._settle, self._jac, self._info)):
            self.buf.set_res(k, memoryview(a))
        self.evaluations = 0

    def _call(self) -> bool:
        """Evaluate at the current u; True if the steps and the checks are all finite."""
        self._eval()
        self.evaluations += 1
        return all(map(math.isfinite, self._step.tolist() + self._info.tolist()))

    def solve(self, psi: float, xi: float, liftoff_times, q) -> StrideSolution | None:
        """Newton from (psi, xi, liftoff_times) on the apex and targets q (PARAMS order).

        Each iteration first brings the liftoff times to their roots for the
        current (psi_td, xi_td) (Newton steps of the liftoff equations alone, as
        the Python stance map solves each pass), then takes the full Newton step;
        a step into a region where the system is undefined is halved.  Converged
        when the full step is below NEWTON_TOL in every unknown.  Returns the
        root if every liftoff time is the one the Python stance map accepts
        (inside its checked scan bracket, before 1.5*pi/wd) and the stance is
        feasible; None otherwise (no convergence, an undefined system, or a root
        the Python solve would not take).
        """
        n = self.n
        if len(liftoff_times) != n:
            return None
        u, step, settle = self._u, self._step, self._settle
        first = self.evaluations
        u[:] = (psi, xi, *liftoff_times)
        self._q[:] = q
        if not self._call():
            return None
        delta = np.zeros(2 + n)
        for _ in range(NEWTON_MAX_ITER):
            if max(map(abs, settle.tolist())) > SETTLE_TOL:
                delta[:2] = 0.0
                delta[2:] = settle
            elif max(map(abs, step.tolist())) <= NEWTON_TOL:
                break
            else:
                delta[:] = step
            for _ in range(6):
                u -= delta
                if self._call():
                    break
                u += delta
                delta *= 0.5
            else:
                return None
        else:
            return None
        x, info = u.tolist(), self._info.tolist()
        half = info[2 * n]
        for i in range(n):
            T, fa, fb = x[2 + i], info[2 * i], info[2 * i + 1]
            if not (0.4 * half <= T < 1.5 * half and fa > 0.0 >= fb):
                return None
        compression, damping, kin, z_next, dy_next, W, rate, e_lo, v_td = info[2 * n + 1 :]
        if not (compression < 0.0 and damping > 0.0 and kin > 0.0):
            return None
        return StrideSolution(
            psi=x[0],
            xi=x[1],
            jac=tuple(self._jac.tolist()),
            prediction=ApexPrediction(z_next, dy_next, W, rate, e_lo, v_td, True, tuple(x[2:])),
            evaluations=self.evaluations - first,
        )

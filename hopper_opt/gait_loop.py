"""The gait controller in the hybrid loop: apex handler, strides table, apex metrics.

At every apex (and at the start of a run that begins in flight) the planner of
``gait.py`` receives the apex state in SI units and returns the stride
commands; theta_td and psi_td become the parameters ``gait.theta_td`` (flight
hip PD target) and ``gait.psi_td`` (the virtual toe placed at touchdown) of
the closed loop.  After each stride the planner sees the new apex and corrects
its damping-loss estimate.
"""

from __future__ import annotations

import bisect
from typing import Any

import numpy as np

from .errors import SimulationError
from .gait import GaitController
from .gait_compiled import StrideSolver
from .problem import Problem
from .simulate import Event, SimulationResult, SimulationResultBuilder, StopRun

APEX_KEYS = ("y_b", "z_b", "dy_b", "dz_b")


class GaitLoop:
    """Connects a GaitController to a simulation of one problem case."""

    def __init__(self, problem: Problem):
        p, g = problem.parameters, problem.controllers["gait"]
        self.problem = problem
        self.ctrl = GaitController(
            m=p["m_b"] + p["m_rw"], m_t=p["m_t"], rho_0=p["rho_0"], g=p["g"], k=p["k"], d=p["d"],
            apex_height=g["apex_height"], apex_speed=g["apex_speed"], loss_gain=g["loss_gain"],
            solver=StrideSolver(compile=problem.simulation.compile),
        )  # fmt: skip
        self.commands: list[tuple[float, Any]] = []  # (time issued, StrideCommands)
        self._last_apex: dict[str, float] | None = None

    @staticmethod
    def _apex(names: tuple[str, ...], x: np.ndarray) -> dict[str, float]:
        return {k: float(x[names.index(k)]) for k in APEX_KEYS}

    def _issue(self, t: float, apex: dict[str, float]) -> dict[str, float]:
        cmd = self.ctrl.commands(tuple(apex[k] for k in APEX_KEYS))
        self.commands.append((t, cmd))
        return {"gait.theta_td": float(cmd.theta_td), "gait.psi_td": float(cmd.psi_td)}

    def on_start(self, x: np.ndarray, builder: SimulationResultBuilder) -> dict[str, float]:
        """Commands for the first stride from the ballistic apex ahead of the start; StopRun
        if the planner has none (an apex below every touchdown height)."""
        names = builder.system.state_names
        s = self._apex(names, x)
        if self.problem.initial_phase != "flight":
            raise SimulationError("a gait-controlled run must start in flight")
        g = self.problem.parameters["g"]
        if s["dz_b"] > 0:  # the apex ahead, by the ballistic flight
            s = dict(s, z_b=s["z_b"] + s["dz_b"] ** 2 / (2 * g), dz_b=0.0)
        try:
            return self._issue(0.0, s)
        except ValueError as err:  # no stride possible from this start: the run ends there
            raise StopRun(f"gait planner: no first stride from the initial state ({err}; "
                          "initial_state.z_b against parameters.rho_0, both in m)") from None  # fmt: skip

    def on_apex(self, evt: Event, builder: SimulationResultBuilder) -> dict[str, float]:
        """The apex handler: the planner learns from the stride just ended (its loss estimate)
        and returns the next stride's commands as parameter overrides."""
        apex = self._apex(builder.system.state_names, evt.x_post)
        if self._last_apex is not None and self.commands:
            self.ctrl.observe(
                tuple(self._last_apex[k] for k in APEX_KEYS),
                tuple(apex[k] for k in APEX_KEYS),
                self.commands[-1][1],
            )
        self._last_apex = apex
        try:
            return self._issue(evt.t, apex)
        except ValueError as err:  # an apex from which no stride is possible ends the run
            raise StopRun(f"gait planner: no stride possible from the apex at t = {evt.t:.6g} s "
                          f"({err})") from None  # fmt: skip

    def handlers(self) -> dict:
        """The event handlers of the simulator: the planner at each apex."""
        return {"apex": self.on_apex}

    def _command_at(self, t: float):
        """The last command issued at or before t (commands are issued in time order)."""
        k = bisect.bisect_right([ti for ti, _ in self.commands], t + 1e-12)
        return self.commands[k - 1][1] if k else None

    def stride_rows(self, run: SimulationResult) -> list[dict[str, float]]:
        """One row per complete stride, apex to apex (SI units)."""
        names = run.system.state_names
        col = {n: names.index(n) for n in ("z_b", "dy_b", "dbeta", "W_hip", "E_damper", "E_impact")}
        events = run.events  # in time order
        at = [i for i, e in enumerate(events) if e.name == "apex"]
        rows = []
        for k in range(len(at) - 1):
            a, b = events[at[k]], events[at[k + 1]]
            inside = [e for e in events[at[k] + 1 : at[k + 1]] if a.t < e.t < b.t]
            td = [e.t for e in inside if e.name == "touchdown"]
            lo = [e.t for e in inside if e.name == "liftoff"]
            t_stance = (lo[-1] - td[0]) if td and lo else 0.0
            cmd = self._command_at(a.t)
            xa, xb = a.x_post, b.x_post
            lost = lambda x: x[col["E_damper"]] + x[col["E_impact"]]  # noqa: E731
            rows.append({
                "stride": k,
                "t_apex": a.t,
                "apex_height": xa[col["z_b"]],
                "apex_speed": xa[col["dy_b"]],
                "psi_td": cmd.psi_td,
                "xi_td": cmd.xi_td,
                "theta_td": cmd.theta_td,
                "t_stance": t_stance,
                "t_flight": (b.t - a.t) - t_stance,
                "E_injected": xb[col["W_hip"]] - xa[col["W_hip"]],
                "E_lost": lost(xb) - lost(xa),
                "dbeta_apex": xa[col["dbeta"]],
                "dE_required": cmd.dE_required,
                "E_loss_estimate": cmd.E_loss_estimate,
                "t_next_apex": b.t,
            })  # fmt: skip
        return rows

    def stride_metrics(
        self, strides: list[dict[str, float]], run: SimulationResult | None = None
    ) -> dict[str, Any]:
        """Apex regulation and wheel-speed growth over the last 5 strides."""
        g = self.problem.controllers["gait"]
        clipped = int(sum(bool(getattr(c, "clipped", False)) for _, c in self.commands))
        if len(strides) < 5:
            return {"apex_strides": len(strides), "clipped_commands": clipped}
        last = strides[-5:]
        h = np.array([s["apex_height"] for s in last])
        v = np.array([s["apex_speed"] for s in last])
        w = np.array([s["dbeta_apex"] for s in last])
        scale = max(float(np.mean(np.abs(w))), 1e-12)
        return {
            "apex_strides": len(strides),
            "apex_height_target": g["apex_height"],
            "apex_speed_target": g["apex_speed"],
            "apex_height_last5_mean": float(h.mean()),
            "apex_speed_last5_mean": float(v.mean()),
            "apex_height_last5_max_rel_err": float(np.max(np.abs(h / g["apex_height"] - 1))),
            "apex_speed_last5_max_rel_err": float(np.max(np.abs(v / g["apex_speed"] - 1))),
            "dbeta_apex_last5": [float(x) for x in w],
            "dbeta_apex_last5_growing": bool(np.all(np.diff(np.abs(w)) > 0)),
            "dbeta_apex_last5_variation_rel": float(np.ptp(w) / scale),
            "dbeta_growth_per_stride": float(np.mean(np.diff(w))),
            "apex_within_3pct": bool(
                np.max(np.abs(h / g["apex_height"] - 1)) < 0.03
                and np.max(np.abs(v / g["apex_speed"] - 1)) < 0.03
            ),
            "clipped_commands": clipped,
        }

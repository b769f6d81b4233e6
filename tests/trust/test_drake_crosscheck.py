"""hopper-opt against Drake: the same robots built as multibody plants, same controllers.

How the Drake models are built (pydrake MultibodyPlant, continuous time, time_step = 0;
the thesis's plane (y, z) is Drake's (x, y) with gravity along -y, so every planar angle
is a rotation about Drake's +z and counter-clockwise as in the README):

* pendulum: a revolute pivot (world -> pendulum, angle theta, hanging down at 0) and a
  revolute axle at rho_rw down the pendulum (pendulum -> wheel, angle beta relative to the
  pendulum).  The pendulum body has m_p and I_p at rho_p, the wheel m_rw and I_rw at its
  axle.  Actuators: the motor on the axle (tau on the wheel, -tau on the pendulum), the
  disturbance tau_d on the pivot.
* monopod in stance: the toe pinned: world -> revolute at (y_t, 0) (the absolute leg
  angle phi) -> toe body -> prismatic along the leg (rho) -> a massless slider at the hip
  -> revolute (alpha - phi) -> body -> revolute (beta) -> wheel.  The toe's mass m_t
  sits at the pin with no rotational inertia, so it neither moves nor adds inertia (the
  hopper's stance toe is at rest); its weight goes to the ground and shows in the joint
  reaction, which is compared with hopper-opt's F_ground.
* monopod in flight: world -> PlanarJoint (y_b, z_b, alpha) -> body -> revolute (theta)
  -> a massless leg -> prismatic along the leg (rho) -> toe, a point mass m_t with no
  rotational inertia; body -> revolute (beta) -> wheel.  Drake accepts the massless
  leg because it is not at the end of its chain and every generalised coordinate still
  moves mass (the mass matrix stays positive definite): no fictitious leg mass is used.

In both phases the leg spring is Drake's LinearSpringDamper between the toe and the
body origin (free length rho_0, stiffness k, damping d: F = k (l - l0) + d l' along the
line, the README's F_s with its sign), not a joint coordinate, so the leg geometry is
Drake's.  Body and wheel are disks centred on the hip (Ixx = Iyy = Izz/2); the hip
torque is an actuator on the leg-body revolute joint (+tau_hip on the leg), the wheel
motor an actuator on the wheel joint, the drag -K_drag w|w| an externally
applied torque on the wheel alone, w its absolute rate alpha' + beta' (the air takes the
reaction, (5.2)).  The
controllers are written here again from the README ((4.12)/(4.14)/(5.7) on the
reaction, (4.13), (5.6) on the error, (2.17) with k_w), with the PID integral as a
continuous state of the controller system.  Drake integrates with its error-controlled
Runge-Kutta 5 at a target accuracy of 1e-13; the state is read back through Drake's
own kinematics (body poses and spatial velocities).

hopper-opt runs hopper_opt.closed_loop.monopod_system / pendulum_system with
hopper_opt.simulate.Simulator at reltol = abstol = 1e-12 over 1 s, from states that
stay in one phase for that second (checked: no event).

Why 1e-8 holds: the two integrate the same ODE in different coordinates, each with a
local error controlled to ~1e-12..1e-13, along closed loops that are stable or
neutrally stable over 1 s (no events, no chaotic growth); the global error of either
is ~1e-11..1e-10 of each state's range (measured: pendulum 8e-13, stance 9e-11,
flight 1.4e-10), so 1e-8 leaves two orders of margin for integrator noise, while a
modelling difference fails it: a relative change of 1e-6 in K_drag alone moves the
states by 5e-7..9e-7 relative, one of 1e-6 in m_t the flight states by 3e-7..7e-7
(a wrong sign or a missing term is orders of magnitude beyond).  The comparison is per state:
max over the run of |x_Drake - x_hopper| over max over the run of |x_hopper| (1 for a
state that stays 0).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip(
    "pydrake", reason="Drake (pip install drake) is a test-only dependency of this cross-check"
)

from pydrake.common.value import AbstractValue  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.multibody.math import SpatialForce  # noqa: E402
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant  # noqa: E402
from pydrake.multibody.tree import (  # noqa: E402
    FixedOffsetFrame,
    LinearSpringDamper,
    PlanarJoint,
    PrismaticJoint,
    RevoluteJoint,
    RotationalInertia,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.analysis import ResetIntegratorFromFlags  # noqa: E402
from pydrake.systems.analysis import Simulator as DrakeSimulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder, LeafSystem  # noqa: E402

from hopper_opt.closed_loop import monopod_system, pendulum_system  # noqa: E402
from hopper_opt.models import MONOPOD_STATES  # noqa: E402
from hopper_opt.problem import load_problem  # noqa: E402
from hopper_opt.runner import parameter_values  # noqa: E402
from hopper_opt.simulate import SimulationOptions, Simulator  # noqa: E402

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
HORIZON = 1.0
TIMES = np.linspace(0.0, HORIZON, 101)
HOPPER_OPTIONS = SimulationOptions(horizon=HORIZON, dt=0.01, reltol=1e-12, abstol=1e-12)
DRAKE_ACCURACY = 1e-13
TOL = 1e-8
Z_AXIS = [0.0, 0.0, 1.0]


# ----------------------------------------------------------------------------
# Drake models
# ----------------------------------------------------------------------------


def disk(m: float, izz: float, at=(0.0, 0.0, 0.0)) -> SpatialInertia:
    """Mass m, planar inertia izz about its centre at ``at`` (Ixx = Iyy = Izz/2)."""
    return SpatialInertia.MakeFromCentralInertia(
        m, np.array(at, float), RotationalInertia(izz / 2, izz / 2, izz)
    )


def point_mass(m: float) -> SpatialInertia:
    return SpatialInertia(m, np.zeros(3), UnitInertia(0.0, 0.0, 0.0))


def integrate(diagram, context, sample, times):
    """Drake's RK5 at DRAKE_ACCURACY; ``sample()`` is called at each time."""
    sim = DrakeSimulator(diagram, context)
    integ = ResetIntegratorFromFlags(sim, "runge_kutta5", 1e-2)
    integ.set_target_accuracy(DRAKE_ACCURACY)
    # a first trial step of max_step can fold the leg through the hip (rho < 0), where
    # the articulated inertia is singular and Drake throws instead of shrinking the step
    integ.request_initial_step_size_target(1e-6)
    sim.Initialize()
    rows = []
    for t in times:
        sim.AdvanceTo(float(t))
        rows.append(sample())
    return rows


class PendulumControl(LeafSystem):
    """(2.11) or (2.17) on the reaction, and the disturbance torque on the pivot."""

    def __init__(self, c: dict, tau_d: float):
        super().__init__()
        self.c, self.tau_d = c, tau_d
        self.DeclareVectorInputPort("x", 4)
        self.DeclareVectorOutputPort("u", 2, self._u)

    def _u(self, ctx, out):
        th, _, dth, dbe = self.get_input_port(0).Eval(ctx)
        c = self.c
        tau = c["k_p"] * (th - math.pi) + c["k_d"] * dth
        if c["law"] == "pd_wheel_speed":
            tau += c["k_w"] * ((dbe + dth) - c["w_d"])
        out.SetFromVector([self.tau_d, tau])  # actuators: pivot, axle


def drake_pendulum(problem, times) -> np.ndarray:
    """Rows theta, beta, dtheta, dbeta at ``times``."""
    p = problem.parameters
    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, -p["g"], 0.0])
    pend = plant.AddRigidBody("pendulum", disk(p["m_p"], p["I_p"], (0.0, -p["rho_p"], 0.0)))
    wheel = plant.AddRigidBody("wheel", disk(p["m_rw"], p["I_rw"]))
    pivot = plant.AddJoint(RevoluteJoint("pivot", plant.world_frame(), pend.body_frame(), Z_AXIS))
    axle_frame = plant.AddFrame(
        FixedOffsetFrame("axle", pend.body_frame(), RigidTransform([0.0, -p["rho_rw"], 0.0]))
    )
    axle = plant.AddJoint(RevoluteJoint("axle", axle_frame, wheel.body_frame(), Z_AXIS))
    plant.AddJointActuator("disturbance", pivot)
    plant.AddJointActuator("motor", axle)
    plant.Finalize()
    b = DiagramBuilder()
    b.AddSystem(plant)
    ctl = b.AddSystem(
        PendulumControl(problem.controllers["pendulum"], problem.disturbance["tau_d"])
    )
    b.Connect(plant.get_state_output_port(), ctl.get_input_port(0))
    b.Connect(ctl.get_output_port(0), plant.get_actuation_input_port())
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    s = problem.initial_state
    pivot.set_angle(pc, s["theta"])
    pivot.set_angular_rate(pc, s["dtheta"])
    axle.set_angle(pc, s["beta"])
    axle.set_angular_rate(pc, s["dbeta"])
    rows = integrate(
        diagram, ctx,
        lambda: [pivot.get_angle(pc), axle.get_angle(pc),
                 pivot.get_angular_rate(pc), axle.get_angular_rate(pc)],
        times,
    )  # fmt: skip
    return np.array(rows)


class DrakeMonopod:
    """The monopod of one phase as a MultibodyPlant (see the module docstring)."""

    def __init__(self, p: dict, phase: str, y_pin: float = 0.0):
        self.p, self.phase = p, phase
        plant = self.plant = MultibodyPlant(0.0)
        plant.mutable_gravity_field().set_gravity_vector([0.0, -p["g"], 0.0])
        self.body = plant.AddRigidBody("body", disk(p["m_b"], p["I_b"]))
        self.wheel = plant.AddRigidBody("wheel", disk(p["m_rw"], p["I_rw"]))
        self.toe = plant.AddRigidBody("toe", point_mass(p["m_t"]))
        if phase == "stance":
            slider = plant.AddRigidBody("slider", SpatialInertia.Zero())
            pin = plant.AddFrame(
                FixedOffsetFrame("pin", plant.world_frame(), RigidTransform([y_pin, 0.0, 0.0]))
            )
            self.j_phi = plant.AddJoint(RevoluteJoint("phi", pin, self.toe.body_frame(), Z_AXIS))
            # body - toe = rho (-sin phi, cos phi): +y of the toe frame
            self.j_rho = plant.AddJoint(PrismaticJoint(
                "rho", self.toe.body_frame(), slider.body_frame(), [0.0, 1.0, 0.0]))  # fmt: skip
            self.j_hip = plant.AddJoint(
                RevoluteJoint("hip", slider.body_frame(), self.body.body_frame(), Z_AXIS)
            )
        else:
            self.j_float = plant.AddJoint(
                PlanarJoint("floating", plant.world_frame(), self.body.body_frame())
            )
            leg = plant.AddRigidBody("leg", SpatialInertia.Zero())
            self.j_hip = plant.AddJoint(
                RevoluteJoint("hip", self.body.body_frame(), leg.body_frame(), Z_AXIS)
            )
            # toe - body = rho (sin phi, -cos phi): -y of the leg frame
            self.j_rho = plant.AddJoint(PrismaticJoint(
                "rho", leg.body_frame(), self.toe.body_frame(), [0.0, -1.0, 0.0]))  # fmt: skip
        self.j_wheel = plant.AddJoint(
            RevoluteJoint("wheel", self.body.body_frame(), self.wheel.body_frame(), Z_AXIS)
        )
        plant.AddForceElement(LinearSpringDamper(
            self.toe, [0.0, 0.0, 0.0], self.body, [0.0, 0.0, 0.0], p["rho_0"], p["k"], p["d"]))  # fmt: skip
        plant.AddJointActuator("hip", self.j_hip)
        plant.AddJointActuator("wheel", self.j_wheel)
        plant.Finalize()

    def angles(self, x: np.ndarray) -> tuple[float, float, float, float, float]:
        """phi, phi', alpha, alpha', beta' from the plant state (joint coordinates)."""
        nq = self.plant.num_positions()
        q, v = x[:nq], x[nq:]
        h, dh = q[self.j_hip.position_start()], v[self.j_hip.velocity_start()]
        if self.phase == "stance":
            phi, dphi = q[self.j_phi.position_start()], v[self.j_phi.velocity_start()]
            alpha, dalpha = phi + h, dphi + dh
        else:
            alpha = q[self.j_float.position_start() + 2]
            dalpha = v[self.j_float.velocity_start() + 2]
            phi, dphi = alpha + h, dalpha + dh
        return phi, dphi, alpha, dalpha, v[self.j_wheel.velocity_start()]

    def set_state(self, pc, s: dict) -> None:
        """Joint coordinates from the hopper's named state."""
        ly, lz = s["y_t"] - s["y_b"], s["z_t"] - s["z_b"]
        dly, dlz = s["dy_t"] - s["dy_b"], s["dz_t"] - s["dz_b"]
        rho, phi = math.hypot(ly, lz), math.atan2(ly, -lz)
        drho, dphi = (ly * dly + lz * dlz) / rho, (-lz * dly + ly * dlz) / rho**2
        if self.phase == "stance":
            self.j_phi.set_angle(pc, phi)
            self.j_phi.set_angular_rate(pc, dphi)
            self.j_hip.set_angle(pc, s["alpha"] - phi)
            self.j_hip.set_angular_rate(pc, s["dalpha"] - dphi)
        else:
            self.j_float.set_translation(pc, [s["y_b"], s["z_b"]])
            self.j_float.set_rotation(pc, s["alpha"])
            self.j_float.set_translational_velocity(pc, [s["dy_b"], s["dz_b"]])
            self.j_float.set_angular_velocity(pc, s["dalpha"])
            self.j_hip.set_angle(pc, phi - s["alpha"])
            self.j_hip.set_angular_rate(pc, dphi - s["dalpha"])
        self.j_rho.set_translation(pc, rho)
        self.j_rho.set_translation_rate(pc, drho)
        self.j_wheel.set_angle(pc, s["beta"])
        self.j_wheel.set_angular_rate(pc, s["dbeta"])

    def hopper_state(self, pc) -> dict[str, float]:
        """The hopper's 12 states from Drake's kinematics (poses, spatial velocities)."""
        pl = self.plant
        Xb, Vb = (
            pl.EvalBodyPoseInWorld(pc, self.body),
            pl.EvalBodySpatialVelocityInWorld(pc, self.body),
        )
        Xt, Vt = (
            pl.EvalBodyPoseInWorld(pc, self.toe),
            pl.EvalBodySpatialVelocityInWorld(pc, self.toe),
        )
        R = Xb.rotation().matrix()
        pb, pt, vb, vt = Xb.translation(), Xt.translation(), Vb.translational(), Vt.translational()
        return {
            "y_b": pb[0], "z_b": pb[1], "y_t": pt[0], "z_t": pt[1],
            "beta": self.j_wheel.get_angle(pc), "alpha": math.atan2(R[1, 0], R[0, 0]),
            "dy_b": vb[0], "dz_b": vb[1], "dy_t": vt[0], "dz_t": vt[1],
            "dbeta": self.j_wheel.get_angular_rate(pc), "dalpha": Vb.rotational()[2],
        }  # fmt: skip

    def ground_force(self, pc) -> np.ndarray:
        """Stance: the force of the ground on the toe (the pin joint's reaction), world."""
        F = self.plant.get_reaction_forces_output_port().Eval(pc)[int(self.j_phi.index())]
        R = self.plant.EvalBodyPoseInWorld(pc, self.toe).rotation().matrix()
        return (R @ F.translational())[:2]


class MonopodControl(LeafSystem):
    """Hip and wheel laws (README), the PID integral as a state, the drag on the wheel."""

    def __init__(self, m: DrakeMonopod, ctl: dict):
        super().__init__()
        self.m, self.ctl = m, ctl
        n = m.plant.num_positions() + m.plant.num_velocities()
        self.DeclareVectorInputPort("x", n)
        self.DeclareContinuousState(1)  # int alpha dt
        self.DeclareVectorOutputPort("u", 2, self._u)
        self.DeclareAbstractOutputPort(
            "drag", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._drag
        )

    def _u(self, ctx, out):
        phi, dphi, alpha, dalpha, _ = self.m.angles(self.get_input_port(0).Eval(ctx))
        int_alpha = ctx.get_continuous_state_vector().GetAtIndex(0)
        w, h = self.ctl["wheel"], self.ctl["hip"]
        tau_rw = 0.0
        if w["law"] in ("pd", "pid"):
            tau_rw = w["k_p"] * alpha + w["k_d"] * dalpha
        if w["law"] == "pid":
            tau_rw += w["k_i"] * int_alpha
        tau_hip = {
            "none": 0.0,
            "standing_pd": -h["k_p"] * phi - h["k_d"] * dphi,
            "constant_angle_pd": -h["k_p"] * (phi - h["angle"]) - h["k_d"] * dphi,
        }[h["law"]]
        # a joint actuator acts on its child body: the leg in flight, the body in stance
        out.SetFromVector([tau_hip if self.m.phase == "flight" else -tau_hip, tau_rw])

    def _drag(self, ctx, out):
        _, _, _, dalpha, dbeta = self.m.angles(self.get_input_port(0).Eval(ctx))
        w = dalpha + dbeta
        f = ExternallyAppliedSpatialForce()
        f.body_index = self.m.wheel.index()
        f.p_BoBq_B = np.zeros(3)
        f.F_Bq_W = SpatialForce([0.0, 0.0, -self.m.p["K_drag"] * w * abs(w)], [0.0, 0.0, 0.0])
        out.set_value([f])

    def DoCalcTimeDerivatives(self, ctx, derivatives):
        alpha = self.m.angles(self.get_input_port(0).Eval(ctx))[2]
        derivatives.get_mutable_vector().SetAtIndex(0, alpha)


def drake_monopod(p: dict, ctl: dict, phase: str, s: dict, times) -> list[dict]:
    """Hopper-named states (and int_alpha, and in stance the ground force) at ``times``."""
    m = DrakeMonopod(p, phase, s["y_t"])
    b = DiagramBuilder()
    b.AddSystem(m.plant)
    c = b.AddSystem(MonopodControl(m, ctl))
    b.Connect(m.plant.get_state_output_port(), c.get_input_port(0))
    b.Connect(c.GetOutputPort("u"), m.plant.get_actuation_input_port())
    b.Connect(c.GetOutputPort("drag"), m.plant.get_applied_spatial_force_input_port())
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    pc = m.plant.GetMyMutableContextFromRoot(ctx)
    cc = c.GetMyMutableContextFromRoot(ctx)
    m.set_state(pc, s)
    cc.SetContinuousState([s.get("int_alpha", 0.0)])

    def sample():
        row = m.hopper_state(pc)
        row["int_alpha"] = cc.get_continuous_state_vector().GetAtIndex(0)
        if phase == "stance":
            row["F_ground_y"], row["F_ground_z"] = m.ground_force(pc)
        return row

    return integrate(diagram, ctx, sample, times)


# ----------------------------------------------------------------------------
# the comparison
# ----------------------------------------------------------------------------


def relative_differences(reference: dict[str, np.ndarray], other: dict[str, np.ndarray]):
    """Per name: max |other - reference| / max |reference| (1 where reference is all 0)."""
    out = {}
    for k, ref in reference.items():
        scale = float(np.max(np.abs(ref)))
        out[k] = float(np.max(np.abs(np.asarray(other[k]) - ref))) / (scale if scale > 0 else 1.0)
    return out


def hopper_run(system, problem, values: dict, x0: dict, phase: str):
    system = replace(system, values=values)
    x = np.zeros(len(system.state_names))
    for k, v in x0.items():
        x[system.index(k)] = v
    run = Simulator(system, HOPPER_OPTIONS).run(x, phase, {})
    assert run.stop_reason == "horizon", run.stop_reason
    assert run.events == [], [e.name for e in run.events]  # one phase for the whole second
    assert np.allclose(run.t, TIMES, rtol=0, atol=1e-12)
    return run


@pytest.mark.parametrize("case", ["pd", "pd_wheel_speed_disturbed"])
def test_pendulum_matches_drake(case):
    problem = load_problem(PROBLEMS / "pendulum.yaml").case(case)
    law = problem.controllers["pendulum"]["law"]
    run = hopper_run(pendulum_system(law), problem, parameter_values(problem),
                     problem.initial_state, "free")  # fmt: skip
    names = ("theta", "beta", "dtheta", "dbeta")
    drake = drake_pendulum(problem, TIMES)
    rel = relative_differences({n: run.column(n) for n in names},
                               {n: drake[:, j] for j, n in enumerate(names)})  # fmt: skip
    # the run does move: 10 deg to upright, the wheel spun up to O(100) rad/s
    assert np.ptp(run.column("theta")) > 0.1 and np.max(np.abs(run.column("dbeta"))) > 10
    # measured: max 8.1e-13 (pd), 2.5e-13 (pd_wheel_speed_disturbed)
    assert max(rel.values()) < TOL, rel


def _monopod_case(problem_name: str, case: str, phase: str):
    """Problem, parameter values and initial state of one cross-check."""
    problem = load_problem(PROBLEMS / f"{problem_name}.yaml").case(case)
    values = parameter_values(problem)
    s = {n: 0.0 for n in MONOPOD_STATES} | dict(problem.initial_state)
    if problem_name == "standing":
        values["K_drag"] = 4e-4  # the drag wheel of Sec. 5.4 on the standing robot
    rho_0 = values["rho_0"]
    if phase == "stance" and problem_name == "standing":
        # on the toe, leg at 10 deg, the spring at its static compression, the body
        # moving and tilted (the ground force stays >= 18 N: no liftoff)
        w = (values["m_b"] + values["m_rw"]) * values["g"]
        rho, phi = rho_0 - w / values["k"], math.radians(10)
        s.update(y_t=0.0, z_t=0.0, y_b=-rho * math.sin(phi), z_b=rho * math.cos(phi),
                 dy_b=0.4, dz_b=-0.1, dy_t=0.0, dz_t=0.0, alpha=0.05, dalpha=-0.5, dbeta=20.0)  # fmt: skip
    if phase == "flight":
        # dropped from 6 m, falling from the start (so no apex), leg at 0.3 rad and
        # compressed 10 %, the toe moving relative to the body, body and wheel spinning
        rho, phi = 0.9 * rho_0, 0.3
        s.update(y_b=0.0, z_b=6.0, y_t=rho * math.sin(phi), z_t=6.0 - rho * math.cos(phi),
                 dy_b=1.0, dz_b=-0.5, dy_t=1.5, dz_t=-0.2, alpha=0.1, dalpha=2.0, dbeta=30.0)  # fmt: skip
    return problem, values, s


MONOPOD_CASES = [
    ("constant_angle", "drag_wheel", "stance"),  # PID wheel, (5.6) hip, K_drag: the shipped start
    ("standing", "reaction_wheel", "stance"),  # PD wheel, (4.13) hip, K_drag 4e-4
    ("constant_angle", "drag_wheel", "flight"),
    ("standing", "reaction_wheel", "flight"),
]


@pytest.mark.parametrize(("problem_name", "case", "phase"), MONOPOD_CASES,
                         ids=[f"{p}-{c}-{ph}" for p, c, ph in MONOPOD_CASES])  # fmt: skip
def test_monopod_matches_drake(problem_name, case, phase):
    problem, values, s = _monopod_case(problem_name, case, phase)
    c = problem.controllers
    system = monopod_system(c["wheel"]["law"], c["hip"]["law"])
    run = hopper_run(system, problem, values, s, phase)
    p = {
        k: values[k]
        for k in ("g", "k", "d", "m_rw", "m_b", "m_t", "I_rw", "I_b", "rho_0", "K_drag")
    }
    rows = drake_monopod(p, c, phase, s, TIMES)
    names = MONOPOD_STATES + ("int_alpha",)
    ref = {n: run.column(n) for n in names}
    other = {n: np.array([r[n] for r in rows]) for n in names}
    if phase == "stance":
        out = run.outputs()
        for n in ("F_ground_y", "F_ground_z"):
            ref[n], other[n] = out[n], np.array([r[n] for r in rows])
    rel = relative_differences(ref, other)
    # the run exercises what is compared: the leg, the wheel, the drag
    assert np.ptp(run.outputs()["rho"]) > 1e-3 * values["rho_0"]
    assert np.max(np.abs(run.column("dbeta"))) > 10.0
    assert np.max(np.abs(run.column("E_drag"))) > 1e-3
    # measured max: stance 9.2e-11 (constant_angle, dz_b), 4.2e-12 (standing, dalpha);
    # flight 1.4e-10 (constant_angle, int_alpha), 3.0e-11 (standing, int_alpha)
    assert max(rel.values()) < TOL, {k: f"{v:.2e}" for k, v in rel.items()}

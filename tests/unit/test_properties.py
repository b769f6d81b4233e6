"""Property-based tests (hypothesis): M x = f, a finite closed loop, a loader that only
ever raises ProblemFileError.

Seeded (derandomize), no deadline, no example database written, few examples: the
whole file runs in a few seconds.  The loader bugs these properties found (PyYAML
scalar-constructor ValueErrors, overflowing units and dt, multi-line reader errors) are
pinned by the tests at the end.
"""

from __future__ import annotations

import math
import tempfile
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from hopper_opt.closed_loop import HIP_LAWS, WHEEL_LAWS, monopod_system
from hopper_opt.errors import ProblemFileError
from hopper_opt.models import (
    FLIGHT_UNKNOWNS,
    MONOPOD_PARAMS,
    MONOPOD_STATES,
    STANCE_UNKNOWNS,
    Monopod,
)
from hopper_opt.problem import load_problem, resolve

ROOT = Path(__file__).resolve().parents[2]
GOOD = ROOT / "tests" / "data" / "good_minimal.yaml"
PROPERTY = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
    # no 'explain' phase: it imports mypy_extensions, whose DeprecationWarning the
    # suite's filterwarnings = error turns into an INTERNALERROR on any failure
    phases=[Phase.explicit, Phase.generate, Phase.shrink],
)


def loguniform(lo: float, hi: float):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


# ----------------------------------------------------------------------------
# physical parameters and states
# ----------------------------------------------------------------------------


@st.composite
def monopod_params(draw) -> dict[str, float]:
    return {
        "g": draw(st.floats(1.0, 30.0)),
        "k": draw(loguniform(10.0, 1e6)),
        "d": draw(st.floats(0.0, 1e3)),
        "m_rw": draw(loguniform(1e-2, 100.0)),
        "m_b": draw(loguniform(1e-2, 100.0)),
        "m_t": draw(loguniform(1e-3, 10.0)),
        "I_rw": draw(loguniform(1e-6, 10.0)),
        "I_b": draw(loguniform(1e-5, 10.0)),
        "rho_0": draw(loguniform(0.02, 2.0)),
        "K_drag": draw(st.one_of(st.just(0.0), loguniform(1e-6, 1e-1))),
    }


@st.composite
def physical_state(draw, rho_0: float, phase: str) -> dict[str, float]:
    """Body above the toe (|phi| < pi/2), rho in (0.3, 2) rho_0, finite velocities."""
    rho = draw(st.floats(0.3, 2.0, exclude_min=True, exclude_max=True)) * rho_0
    phi = draw(st.floats(-1.55, 1.55))
    y_t = draw(st.floats(-100.0, 100.0))
    z_t = 0.0 if phase == "stance" else draw(st.floats(0.0, 10.0))
    vel = st.floats(-1e3, 1e3)
    s = {
        "y_t": y_t,
        "z_t": z_t,
        "y_b": y_t - rho * math.sin(phi),
        "z_b": z_t + rho * math.cos(phi),
        "beta": draw(st.floats(-1e4, 1e4)),
        "alpha": draw(st.floats(-math.pi, math.pi)),
        "dy_b": draw(vel),
        "dz_b": draw(vel),
        "dy_t": 0.0 if phase == "stance" else draw(vel),
        "dz_t": 0.0 if phase == "stance" else draw(vel),
        "dbeta": draw(st.floats(-1e4, 1e4)),
        "dalpha": draw(st.floats(-100.0, 100.0)),
    }
    assume(s["z_b"] > s["z_t"])
    return s


@cache
def mass_matrix_function(phase: str) -> ca.Function:
    m = Monopod.build()
    names = FLIGHT_UNKNOWNS if phase == "flight" else STANCE_UNKNOWNS
    M, f = m.mass_matrix(phase)
    sol = m.solve(phase)
    return ca.Function(
        f"Mxf_{phase}",
        [m.x, m.p, m.tau_hip, m.tau_rw],
        [M, f, ca.vertcat(*[sol[n] for n in names])],
    )


@PROPERTY
@given(data=st.data(), phase=st.sampled_from(["flight", "stance"]))
def test_mass_matrix_solution_satisfies_mx_equals_f(data, phase):
    p = data.draw(monopod_params(), "params")
    s = data.draw(physical_state(p["rho_0"], phase), "state")
    torques = st.floats(-1e4, 1e4)
    tau_hip, tau_rw = data.draw(torques, "tau_hip"), data.draw(torques, "tau_rw")
    M, f, x = (
        np.asarray(v, float)
        for v in mass_matrix_function(phase)(
            [s[n] for n in MONOPOD_STATES], [p[n] for n in MONOPOD_PARAMS], tau_hip, tau_rw
        )
    )
    f, x = f.ravel(), x.ravel()
    assert np.all(np.isfinite(x))
    # the backward error, row by row against that row's own scale (|M||x| + |f|)
    scale = np.abs(M) @ np.abs(x) + np.abs(f)
    residual = np.abs(M @ x - f)
    assert np.all(residual <= 1e-10 * np.maximum(scale, np.max(scale) * 1e-300)), residual / scale


# ----------------------------------------------------------------------------
# the closed loop is finite wherever the state is physical
# ----------------------------------------------------------------------------


@cache
def closed_loop_function(wheel: str, hip: str, mode: str, saturated: bool = False):
    sys = monopod_system(wheel, hip, saturated=saturated)
    outs = ca.vertcat(*[sys.outputs[n][mode] for n in sys.outputs])
    guards = ca.vertcat(*[g.expr for g in sys.guards if g.mode == mode])
    return sys, ca.Function(
        f"cl_{wheel}_{hip}_{mode}", [sys.X, sys.P], [sys.rhs[mode], outs, guards]
    )


@st.composite
def gains(draw) -> dict[str, float]:
    g = st.floats(0.0, 1e4)
    angle = st.floats(-1.5, 1.5)
    return {
        "wheel.k_p": draw(g), "wheel.k_d": draw(g), "wheel.k_i": draw(g),
        "wheel.tau_sat": draw(g), "hip.k_p": draw(g), "hip.k_d": draw(g), "hip.angle": draw(angle),
        "gait.theta_td": draw(angle), "gait.psi_td": draw(angle),
        "crit.w_alpha": draw(g), "crit.w_omega": draw(g), "crit.w_tau": draw(g),
        "crit.w_drag": draw(g), "crit.omega_max": draw(loguniform(1e-3, 1e4)),
        "crit.tau_max": draw(loguniform(1e-3, 1e4)),
    }  # fmt: skip


@PROPERTY
@given(
    data=st.data(),
    wheel=st.sampled_from(WHEEL_LAWS),
    hip=st.sampled_from(HIP_LAWS),
    mode=st.sampled_from(["flight", "stance"]),
    saturated=st.booleans(),
)
def test_closed_loop_finite_where_physical(data, wheel, hip, mode, saturated):
    sys, F = closed_loop_function(wheel, hip, mode, saturated)
    p = data.draw(monopod_params(), "params") | data.draw(gains(), "gains")
    s = data.draw(physical_state(p["rho_0"], mode), "state")
    extra = st.floats(-1e6, 1e6)
    for n in sys.state_names[len(MONOPOD_STATES) :]:  # int_alpha, y_v, the accounts, J
        s[n] = data.draw(extra, n)
    x = np.array([s[n] for n in sys.state_names])
    pv = np.array([p[n] for n in sys.param_names])
    rhs, outs, guards = (np.asarray(v, float).ravel() for v in F(x, pv))
    assert np.all(np.isfinite(rhs)), dict(zip(sys.state_names, rhs))
    assert np.all(np.isfinite(outs)), dict(zip(sys.outputs, outs))
    assert np.all(np.isfinite(guards)), guards


# ----------------------------------------------------------------------------
# the loader raises ProblemFileError and nothing else
# ----------------------------------------------------------------------------


def only_problem_file_errors(call) -> None:
    try:
        call()
    except ProblemFileError as e:
        msg = str(e)
        assert "\n" not in msg and msg, msg  # one line


YAML_TOKENS = st.sampled_from([
    "version: 1\n", "name: x\n", "model: monopod\n", "model: pendulum\n", "parameters:\n",
    "  k: 15000\n", "  rho_0: 30 cm\n", "cases:\n", "  a:\n", "    simulation: {horizon: 1}\n",
    "initial_state: {phase: stance}\n", "controllers: {wheel: {law: pd}}\n",
    "  ", "\n", "- ", "{", "}", "[", "]", ": ", ", ", "&a ", "*a ", "*b ", "<<: *a\n", "? ",
    "|\n", ">\n", "%YAML 1.1\n", "%TAG ! tag:x,2000:\n", "---\n", "...\n", "\t", "'", '"',
    "# c\n", "\\", "\x00", "\ufeff", "\x85", "!!python/object:os.system ", "!!binary ",
    "!!str ", "!!map ", "!!seq ", "!local ", "30 deg", "1e-4 N m s^2", ".nan", ".inf",
    "-.inf", "~", "null", "true", "1e400", "0x1F", "0o17", "1_000", "2001-01-01",
    "12:30:00", "1:20", "=", "%", "@", "`", "é", "\U0001f600",
])  # fmt: skip


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("yaml")


@PROPERTY
@given(
    text=st.one_of(
        st.text(max_size=300),
        st.lists(YAML_TOKENS, max_size=40).map("".join),
        st.lists(st.one_of(YAML_TOKENS, st.text(max_size=5)), max_size=40).map("".join),
    )
)
def test_load_problem_on_random_text(scratch, text):
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", dir=scratch, delete=False,
                                     encoding="utf-8", errors="surrogatepass") as fh:  # fmt: skip
        fh.write(text)
    only_problem_file_errors(lambda: load_problem(fh.name))


@PROPERTY
@given(raw=st.binary(max_size=200))
def test_load_problem_on_random_bytes(scratch, raw):
    with tempfile.NamedTemporaryFile("wb", suffix=".yaml", dir=scratch, delete=False) as fh:
        fh.write(raw)
    only_problem_file_errors(lambda: load_problem(fh.name))


def _keys() -> list[str]:
    from hopper_opt import problem as P

    keys = set(P.TOP) | set(P.CASE_SECTIONS)
    for schema in (P.MONOPOD_PARAMETERS, P.PENDULUM_PARAMETERS, P.MONOPOD_INITIAL,
                   P.PENDULUM_INITIAL, P.WHEEL, P.HIP, P.GAIT, P.PENDULUM_CTRL,
                   P.DISTURBANCE, P.SIMULATION, P.OUTPUTS):  # fmt: skip
        keys |= set(schema)
    return sorted(keys | {"wheel", "hip", "gait", "pendulum", "a", "default", ""})


KEYS = st.sampled_from(_keys())
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["monopod", "pendulum", "flight", "stance", "pd", "pid", "gait", "none",
                     "standing_pd", "constant_angle_pd", "pd_wheel_speed", "30 deg",
                     "4e-4 N m s^2", "1 ms", "60 rpm", "-3 kg", "1 m/s/s", "1 kg^x",
                     "2 N m/rad", "1e-4", "nan", "1 parsec"]),
)  # fmt: skip


def _containers(inner):
    # a named function: hypothesis checks from the source that extend uses its
    # argument, which fails for a lambda spread over several lines
    dict_keys = st.one_of(KEYS, st.integers(), st.none(), st.booleans())
    return st.one_of(st.lists(inner, max_size=4), st.dictionaries(dict_keys, inner, max_size=5))


VALUES = st.recursive(SCALARS, _containers, max_leaves=12)


@PROPERTY
@given(data=st.dictionaries(st.one_of(KEYS, st.integers()), VALUES, max_size=8))
def test_resolve_on_random_nested_data(data):
    only_problem_file_errors(lambda: resolve(data, "random.yaml"))


@st.composite
def mutated_good_document(draw):
    """The valid tests/data/good_minimal.yaml with 1-3 random edits at plausible key paths."""
    doc = yaml.safe_load(GOOD.read_text())
    doc["cases"] = {"a": {}, "b": {"parameters": {"K_drag": 1e-4}}}
    for _ in range(draw(st.integers(1, 3))):
        node = doc
        depth = draw(st.integers(0, 3))
        for _ in range(depth):
            if not isinstance(node, dict) or not node:
                break
            key = draw(st.sampled_from(sorted(node, key=str)))
            if not isinstance(node[key], dict):
                break
            node = node[key]
        if isinstance(node, dict):
            key = (
                draw(st.one_of(st.sampled_from(sorted(node, key=str)), KEYS))
                if node
                else draw(KEYS)
            )
            if draw(st.booleans()) or key not in node:
                node[key] = draw(VALUES)
            else:
                del node[key]
    return doc


@PROPERTY
@given(doc=mutated_good_document())
def test_resolve_on_mutated_valid_documents(doc):
    only_problem_file_errors(lambda: resolve(doc, "mutated.yaml"))


def test_mutations_reach_the_deep_checks():
    """The mutation strategy is not only rejected at the top: the good file does resolve."""
    pf = resolve(yaml.safe_load(GOOD.read_text()), str(GOOD))
    assert pf.cases


# ----------------------------------------------------------------------------
# the known loader bugs, pinned (strict: a fix turns them into failures to delete)
# ----------------------------------------------------------------------------

BASE = GOOD.read_text()
BAD_SCALAR_TEXTS = {
    "timestamp": BASE + "description: 2001-13-01\n",
    "int_tag": BASE.replace("k: 15000", "k: !!int abc"),
    "float_tag": BASE.replace("k: 15000", "k: !!float abc"),
    "unit_exponent": BASE.replace("rho_0: 0.2236068", "rho_0: 1 cm^-400"),
    "dt_underflow": BASE.replace("horizon: 1}", "horizon: 1, dt: 1.0e-310}"),
}


@pytest.mark.parametrize("name", sorted(BAD_SCALAR_TEXTS))
def test_scalar_constructor_errors_are_problem_file_errors(tmp_path, name):
    path = tmp_path / f"{name}.yaml"
    path.write_text(BAD_SCALAR_TEXTS[name], encoding="utf-8")
    with pytest.raises(ProblemFileError):
        load_problem(path)


def test_reader_error_message_is_one_line(tmp_path):
    path = tmp_path / "control_character.yaml"
    path.write_text("version: 1\x1f\n", encoding="utf-8")
    with pytest.raises(ProblemFileError) as e:
        load_problem(path)
    assert "\n" not in str(e.value), str(e.value)


def test_set_value_errors_are_problem_file_errors():
    with pytest.raises(ProblemFileError):
        load_problem(GOOD, ["parameters.k=2001-13-01"])


# ------------------------------------------------------------------ CSV writer by columns

# (no "\r": the csv module quotes only the line terminator "\n", and no name here holds one)
CELLS = st.one_of(
    st.text(st.characters(blacklist_characters="\r"), max_size=6),
    st.sampled_from(["flight", "stance", "a,b", ' "q" ']),
)


@PROPERTY
@given(
    floats=st.lists(
        st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=8
    ),
    data=st.data(),
)
def test_csv_by_columns_is_the_row_writers_text(floats, data):
    """csv_columns_text writes what the csv module's row writer (csv_text) does, and the
    csv module reads the floats back exactly."""
    import csv
    import io

    from hopper_opt.results import csv_columns_text, csv_text

    n = len(floats)
    names = data.draw(st.lists(CELLS, min_size=n, max_size=n))
    ints = data.draw(st.lists(st.integers(-(10**12), 10**12), min_size=n, max_size=n))
    cols = ("x", "name", "k")
    text = csv_columns_text(cols, [np.array(floats), names, np.array(ints)])
    assert text == csv_text(cols, [list(r) for r in zip(floats, names, ints)])
    back = list(csv.reader(io.StringIO(text, newline="")))[1:]
    assert [r[1] for r in back] == names
    for r, x in zip(back, floats):
        assert float(r[0]) == x if math.isfinite(x) else r[0] == "nan"


@pytest.mark.parametrize("columns, data", [
    (("a", "b"), [np.array([True, False]), np.array([1.0, 2.0])]),  # numpy bools: 1.0, 0.0
    (("a", "b"), [[0, 0.5], ["x", ""]]),  # a list of an int and a float
    (("a", "b"), [np.array([0.0, -0.0], dtype=object), [1, 1.0]]),  # equal, not the same text
    (("a", "b"), [[1, 1.0, True], ["", "a,b", 'q"']]),
    (("a",), [["", "x"]]),  # a row of one empty cell
    (("a", "b"), [np.array([1.5, np.nan], dtype=np.float32), np.array([5e-324, -0.0])]),
    (("a", "b"), [np.array([], float), []]),
])  # fmt: skip
def test_csv_by_columns_matches_the_row_writer_on_odd_columns(columns, data):
    from hopper_opt.results import csv_columns_text, csv_text

    assert csv_columns_text(columns, data) == csv_text(columns, [list(r) for r in zip(*data)])


@pytest.mark.parametrize("data", [[[1.0, 2.0], [1.0]], [np.zeros((2, 1)), [1, 2]]])
def test_csv_by_columns_refuses_ragged_or_2d_columns(data):
    from hopper_opt.results import csv_columns_text

    with pytest.raises(ValueError, match="1-D, all of one length"):
        csv_columns_text(("a", "b"), data)

"""Bad input of every public entry point gives ``ConfigError`` naming the field, fast.

Nothing here simulates: each case must be refused before a run starts (and before
anything is compiled, except the initial-state checks that evaluate M(q0) and the
energy). A case is (id, callable, text the message must contain).
"""

import math
import subprocess
import sys
import time

import jax.numpy as jnp
import pytest

import flexcontact as fc
from flexcontact import lcp, scenarios
from flexcontact import sweep as sw
from flexcontact.integrate import MoreauJean
from flexcontact.model import (
    ContactSystem,
    FlexibleJointModel,
    FunctionConstraint,
    LagrangianModel,
    PlanarArm,
    PointMass,
    floor,
    wall,
)

NAN, INF = math.nan, math.inf


@pytest.fixture(scope="module")
def ball():
    return scenarios.load("bouncing-ball", t_final=0.01)


def _simulate(**kw):
    return lambda ball: fc.simulate(ball, **kw)


SIMULATE = [
    ("t0=nan", _simulate(t0=NAN), "t0"),
    ("t0=inf", _simulate(t0=INF), "t0"),
    ("t0=str", _simulate(t0="a"), "t0"),
    ("t0=vector", _simulate(t0=[0.0, 1.0]), "t0"),
    ("q0=nan", _simulate(q0=[0.0, NAN]), "q0"),
    ("q0=inf", _simulate(q0=[INF, 1.0]), "q0"),
    ("q0=shape", _simulate(q0=[0.0, 1.0, 2.0]), "q0"),
    ("q0=str", _simulate(q0="a"), "q0"),
    ("v0=nan", _simulate(v0=[NAN, 0.0]), "v0"),
    ("v0=inf", _simulate(v0=[0.0, -INF]), "v0"),
    ("v0=1e300", _simulate(v0=[0.0, -1e300]), "kinetic energy"),
    ("t_final=nan", _simulate(t_final=NAN), "t_final"),
    ("t_final=inf", _simulate(t_final=INF), "t_final"),
    ("t_final=1e300", _simulate(t_final=1e300), "t_final"),
    ("t_final=str", _simulate(t_final="a"), "t_final"),
    ("t_final=vector", _simulate(t_final=[1.0, 2.0]), "t_final"),
    ("n_steps=1e12", _simulate(n_steps=10**12), "n_steps"),
    ("n_steps=nan", _simulate(n_steps=NAN), "n_steps"),
    ("n_steps=2.5", _simulate(n_steps=2.5), "n_steps"),
    ("n_steps=0", _simulate(n_steps=0), "n_steps"),
    ("save_every=0", _simulate(n_steps=10, save_every=0), "save_every"),
    ("t0=1e308", _simulate(t0=1.79e308, stepper=MoreauJean(h=1e307), n_steps=10), "t0"),
    ("t0=True", _simulate(t0=True, n_steps=5), "t0 must be a number, not a boolean"),
    ("stepper=str", _simulate(stepper="x", n_steps=5), "stepper must be a MoreauJean"),
    ("stepper=system", lambda ball: fc.simulate(ball, stepper=ball.system, n_steps=5),
     "stepper must be a MoreauJean"),
    ("controller=str", _simulate(controller="x", n_steps=5), "controller must be"),
    ("controller=function", _simulate(controller=lambda t, q, v: q, n_steps=5),
     "controller must be"),
    ("meta=str", _simulate(meta="x", n_steps=5), "meta must be a dict"),
    ("target=str", lambda ball: fc.simulate("bouncing-ball", q0=[0.0, 1.0], v0=[0.0, 0.0],
                                            n_steps=5), "target must be"),
    ("target=model", lambda ball: fc.simulate(PointMass(), q0=[0.0, 1.0], v0=[0.0, 0.0],
                                              n_steps=5), "target must be"),
]


@pytest.mark.parametrize("case", SIMULATE, ids=[c[0] for c in SIMULATE])
def test_simulate_refuses(case, ball):
    _, call, field = case
    with pytest.raises(fc.ConfigError, match=field):
        call(ball)


def _mass_3x3(q, p):
    return jnp.eye(3)


def _vector_potential(q, p):
    return q


def _scalar_potential(q, p):
    return q[1]


def _identity_mass(q, p):
    return jnp.eye(2)


def _broken_mass(q, p):
    return p["missing"] * jnp.eye(2)


def _complex_mass(q, p):
    return jnp.eye(2) * (1.0 + 1.0j)


def _complex_potential(q, p):
    return q[1] * (1.0 + 1.0j)


CONSTRUCTORS = [
    ("MoreauJean h=str", lambda: MoreauJean(h="a"), "h"),
    ("MoreauJean h=-1", lambda: MoreauJean(h=-1), "h must be > 0"),
    ("MoreauJean h=nan", lambda: MoreauJean(h=NAN), "h"),
    ("MoreauJean h=vector", lambda: MoreauJean(h=[1e-3, 2e-3]), "h must be a single"),
    ("MoreauJean h=None", lambda: MoreauJean(h=None), "h"),
    ("MoreauJean theta=2", lambda: MoreauJean(theta=2.0), "theta"),
    ("MoreauJean newton_max_iter", lambda: MoreauJean(newton_max_iter=10**9), "newton_max_iter"),
    ("MoreauJean lcp_method", lambda: MoreauJean(lcp_method=3), "lcp_method"),
    ("lcp.solve str", lambda: lcp.solve("a", "b"), "M"),
    ("lcp.solve ragged q", lambda: lcp.solve([[1.0]], [[1.0], [2.0, 3.0]]), "q"),
    ("lcp.solve shapes", lambda: lcp.solve([[1.0, 0.0]], [1.0]), "M.shape"),
    ("lcp.solve method", lambda: lcp.solve([[1.0]], [1.0], method="x"), "method"),
    ("lcp.solve tol", lambda: lcp.solve([[1.0]], [1.0], tol=NAN), "tol"),
    ("FlexibleJointModel rigid=str",
     lambda: FlexibleJointModel(rigid="x", stiffness=1.0, motor_inertia=1.0), "rigid"),
    ("FlexibleJointModel stiffness=str",
     lambda: FlexibleJointModel(PointMass(), stiffness="a", motor_inertia=[1.0, 1.0]),
     "stiffness"),
    ("LagrangianModel mass 3x3",
     lambda: LagrangianModel(_mass_3x3, _scalar_potential, n=2), "mass function _mass_3x3"),
    ("LagrangianModel vector potential",
     lambda: LagrangianModel(_identity_mass, _vector_potential, n=2),
     "potential function _vector_potential"),
    ("LagrangianModel mass fails",
     lambda: LagrangianModel(_broken_mass, _scalar_potential, n=2, params={}),
     "mass function _broken_mass"),
    ("LagrangianModel mass not callable",
     lambda: LagrangianModel("M", _scalar_potential, n=2), "mass_fn"),
    ("LagrangianModel n=str", lambda: LagrangianModel(_identity_mass, _scalar_potential, n="2"),
     "n"),
    ("PointMass dim=str", lambda: PointMass(dim="x"), "dim"),
    ("ContactSystem model=str", lambda: ContactSystem("m", [floor()]), "model"),
    ("ContactSystem restitution=str",
     lambda: ContactSystem(PointMass(), [floor()], restitution="a"), "restitution"),
    ("MoreauJean h=True", lambda: MoreauJean(h=True), "h must be a number, not a boolean"),
    ("PointMass mass=True", lambda: PointMass(mass=True), "mass must be a number"),
    ("PointMass mass=vector", lambda: PointMass(mass=[1.0, 2.0]), "mass must be a single"),
    ("PointMass gravity=vector", lambda: PointMass(gravity=[0.0, 9.81]),
     "gravity must be a single"),
    ("PlanarArm gravity=vector", lambda: PlanarArm([0.5, 0.5], [1.0, 1.0], gravity=[9.8, 9.8]),
     "gravity must be a single"),
    ("LagrangianModel complex mass",
     lambda: LagrangianModel(_complex_mass, _scalar_potential, n=2),
     "mass function _complex_mass must return real numbers"),
    ("LagrangianModel complex potential",
     lambda: LagrangianModel(_identity_mass, _complex_potential, n=2),
     "potential function _complex_potential must return real numbers"),
    ("wall x_max=vector", lambda: wall(x_max=[1.0, 2.0]), "wall x_max must be a single"),
    ("floor height=vector", lambda: floor(height=[0.0, 1.0]), "floor height must be a single"),
    ("ContactSystem constraints=None", lambda: ContactSystem(PointMass(), None),
     "constraints must be a list"),
    ("ContactSystem constraints=one constraint", lambda: ContactSystem(PointMass(), floor()),
     "constraints must be a list"),
    ("ContactSystem restitution=True",
     lambda: ContactSystem(PointMass(), [floor()], restitution=True), "restitution e must be"),
    ("FunctionConstraint wrong size",
     lambda: ContactSystem(PointMass(), [FunctionConstraint(lambda x, p: x, 1, name="mine")]),
     "mine"),
]


@pytest.mark.parametrize("case", CONSTRUCTORS, ids=[c[0] for c in CONSTRUCTORS])
def test_constructors_refuse(case):
    _, call, field = case
    with pytest.raises(fc.ConfigError, match=field):
        call()


BATCH = [
    ("q0 str", dict(q0="a"), "q0"),
    ("stepper str", dict(stepper="x"), "stepper must be a MoreauJean"),
    ("q0 nan", dict(q0=[[0.0, NAN], [0.0, 1.0]]), "q0 .* of batch member 0 must be finite"),
    ("v0 inf", dict(v0=[[0.0, 0.0], [0.0, -INF]]), "v0 .* of batch member 1 must be finite"),
    ("q0 below the floor", dict(q0=[[0.0, 1.0], [0.0, -1.0]]),
     "q0 of batch member 1: the initial state violates constraint 1"),
]


@pytest.mark.parametrize("case", BATCH, ids=[c[0] for c in BATCH])
def test_simulate_batch_refuses(case, ball):
    _, kw, field = case
    args = {**dict(q0=[[0.0, 1.0], [0.0, 1.0]], v0=[[0.0, 0.0], [0.0, 0.0]], n_steps=5), **kw}
    systems = fc.integrate.stack_trees([ball.system, ball.system])
    with pytest.raises(fc.ConfigError, match=field):
        fc.integrate.simulate_batch(systems, args.pop("q0"), args.pop("v0"), **args)


def test_lcp_errors_are_config_errors():
    assert issubclass(fc.ConfigError, ValueError)  # old `except ValueError` still works
    with pytest.raises(fc.ConfigError, match="m <= 12"):
        lcp.solve(jnp.eye(13), jnp.ones(13), method="enumeration")


OVERRIDES = [
    ("paper-8.1", {"rounds": INF}, "'rounds'"),
    ("paper-8.1", {"rounds": NAN}, "'rounds'"),
    ("paper-8.1", {"rounds": "inf"}, "'rounds'"),  # as --set rounds=inf gives it
    ("paper-8.1", {"rounds": 1e12}, "'rounds'"),
    ("paper-8.1", {"rounds": 2.5}, "'rounds'"),
    ("paper-8.1", {"rigid_feedback": "x" * 100_000}, "'rigid_feedback'"),
    ("bouncing-ball", {"t_final": 1e300}, "'t_final'"),
    ("bouncing-ball", {"t_final": NAN}, "'t_final'"),
    ("bouncing-ball", {"h": 1e-300}, "h = 1e-300"),
    ("bouncing-ball", {"t_final": 1e6, "h": 1e-6}, "steps"),
    ("bouncing-ball", {"g": 1e300}, "'g'"),
    ("bouncing-ball", {"e": NAN}, "'e'"),
    ("bouncing-ball", {"height": -INF}, "'height'"),
    ("flexible-arm-corner", {"wall_x": INF}, "'wall_x'"),
    ("flexible-arm-corner", {"X0": [NAN, 0.0]}, r"'X0\[0\]'"),
    ("flexible-arm-corner", {"K": 1e300}, "'K'"),
]


@pytest.mark.parametrize("case", OVERRIDES, ids=[f"{c[0]} {list(c[1])[0]}={c[1]}"[:60]
                                                 for c in OVERRIDES])
def test_scenario_overrides_refuse(case):
    name, overrides, field = case
    with pytest.raises(fc.ConfigError, match=field):
        scenarios.load(name, **overrides)


# ------------------------------------------------------------------ sweep specs

BALL = 'scenario = "bouncing-ball"\n'


def _deep(n):
    return BALL + "[grid]\ne = " + "[" * n + "0.5" + "]" * n + "\n"


SPECS = [
    ("nan in a list", BALL + "[grid]\ne = [nan, 0.5]\n", "'e'"),
    ("inf in fixed", BALL + "[fixed]\ng = inf\n", "'g'"),
    ("num 1e12 (float)", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, num = 1e12}\n", "num"),
    ("num 1e12 (int)",
     BALL + "[grid]\ne = {start = 0.0, stop = 1.0, num = 1000000000000}\n", "num"),
    ("range to inf", BALL + "[grid]\ne = {start = 0.0, stop = inf, step = 0.1}\n", r"\[grid\] e"),
    ("tiny step", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, step = 1e-300}\n", r"\[grid\] e"),
    ("samples 1e12", BALL + "[random]\nsamples = 1000000000000\nseed = 0\n"
     "e = {uniform = [0.0, 1.0]}\n", "runs"),
    ("nested 20", _deep(20), "nested too deeply"),
    ("nested 5000", _deep(5000), "nested too deeply"),
    ("name 100k", f'name = "{"x" * 100_000}"\n' + BALL + "[grid]\ne = [0.1]\n", "name"),
    ("description 1M", f'description = "{"x" * 999_000}"\n' + BALL, "description"),
    ("file 2 MB", BALL + "# " + "x" * 2_000_000 + "\n", "larger than"),
]


@pytest.mark.parametrize("case", SPECS, ids=[c[0] for c in SPECS])
def test_sweep_specs_refuse_fast(case, tmp_path):
    _, text, field = case
    path = tmp_path / "spec.toml"
    path.write_text(text)
    start = time.perf_counter()
    with pytest.raises(fc.ConfigError, match=field):
        sw.expand(sw.load_spec(path), max_runs=None)  # None: as with --yes
    assert time.perf_counter() - start < 5.0


def test_binary_spec_file(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_bytes(b"scenario = \"bouncing-ball\"\n\xff\xfe\x00\x81")
    with pytest.raises(fc.ConfigError, match="not a text file"):
        sw.load_spec(path)


def test_spec_that_is_a_folder(tmp_path):
    with pytest.raises(fc.ConfigError, match="is a folder; give a TOML file"):
        sw.load_spec(tmp_path)


def test_deeply_nested_dict_spec():
    data = {"scenario": "bouncing-ball", "fixed": {}}
    inner = data["fixed"]
    for _ in range(10_000):
        inner["x"] = {}
        inner = inner["x"]
    with pytest.raises(fc.ConfigError, match="nested too deeply"):
        sw.parse_spec(data)


def test_cli_sweep_bad_specs_exit_2_without_traceback(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    deep = tmp_path / "deep.toml"
    deep.write_text(_deep(5000))
    for path, field in [(binary, "not a text file"), (deep, "nested too deeply")]:
        res = subprocess.run([sys.executable, "-m", "flexcontact.cli", "sweep", str(path),
                              "--dry-run"], capture_output=True, text=True, timeout=120)
        assert res.returncode == 2, res.stderr
        assert res.stderr.startswith(f"error: {path}: ") and field in res.stderr, res.stderr


@pytest.mark.parametrize("item", ["rounds=inf", "rounds=nan", "t_final=1e300", "h=1e-300",
                                  "g=1e300", "wall_x=inf"])
def test_cli_set_refuses(item, tmp_path):
    name = "paper-8.1" if item.startswith("rounds") else (
        "flexible-arm-corner" if item.startswith("wall_x") else "bouncing-ball")
    res = subprocess.run([sys.executable, "-m", "flexcontact.cli", "run", name, "--out",
                          str(tmp_path / "x"), "--set", item], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stderr
    key = item.split("=")[0]
    assert res.stderr.startswith("error: ") and key in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("name, overrides, field", [
    ("paper-8.1", {"corner_time": 0.0}, "corner_time"),  # unused with corner = approach
    ("paper-8.1", {"takeoff_time": -1.0}, "takeoff_time"),
    ("arm-obstacle", {"release_time": 0.0}, "release_time"),
    ("arm-obstacle", {"rounds": -1}, "rounds"),
    ("three-link-floor", {"h": -1.0}, "h"),
    ("flexible-joint-stop", {"rounds": 0}, "rounds"),
    ("flexible-joint-stop", {"persist_steps": 0}, "persist_steps"),
    ("flexible-joint-stop", {"persist_time": -0.1}, "persist_time"),
    ("arm-obstacle", {"theta": 1.5}, "theta"),
    ("three-link-floor", {"theta": 0.0}, "theta"),
])
def test_common_parameters_are_checked_before_the_builder(name, overrides, field,
                                                          monkeypatch):
    """Times > 0 and counts >= 1 are refused by load() before the scenario's builder runs
    (nothing is built or compiled), with a message naming the parameter."""
    import dataclasses

    from flexcontact import scenarios
    from flexcontact.scenarios import _base

    called = []
    spy = dataclasses.replace(scenarios.spec(name), builder=lambda p: called.append(p))
    monkeypatch.setattr(_base, "spec", lambda n: spy)
    with pytest.raises(fc.ConfigError, match=rf"^{field} must (be|lie in)"):
        scenarios.load(name, **overrides)
    assert not called

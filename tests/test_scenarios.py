"""flexcontact.scenarios: every registered scenario builds from its TOML, overrides are
checked and reach the right parameter, and the initial states and a short free flight
agree with closed forms.

Every scenario is built once (module fixture; the closed-loop ones take a few seconds
each); the checks of parameters go through ``resolve_params`` (nothing built).
Individual bad values of a few scenarios are in ``test_bad_input.py``; here every
parameter of every scenario is tried.
"""

import dataclasses
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

import flexcontact as fc
from flexcontact import scenarios

NAMES = scenarios.names()


def _toml(name):
    return tomllib.loads(resources.files("flexcontact.scenarios").joinpath(f"{name}.toml")
                         .read_text())


@pytest.fixture(scope="module")
def built():
    return {name: scenarios.load(name) for name in NAMES}


def test_names_are_the_shipped_toml_files():
    shipped = sorted(p.name[:-5] for p in resources.files("flexcontact.scenarios").iterdir()
                     if p.name.endswith(".toml"))
    assert NAMES == shipped
    assert "bouncing-ball" in NAMES and len(NAMES) >= 8


@pytest.mark.parametrize("name", NAMES)
def test_every_scenario_builds_from_its_defaults(name, built):
    sc = built[name]
    data = _toml(name)
    assert sc.name == name
    assert sc.description == data["scenario"]["description"] != ""
    assert sc.params == data["params"] == scenarios.resolve_params(name, {})
    assert set(data["help"]) == set(data["params"])  # every parameter is documented
    assert scenarios.spec(name).help == data["help"]
    p = sc.params
    n = sc.system.ndof
    assert np.shape(sc.q0) == np.shape(sc.v0) == (n,)
    assert np.all(np.isfinite(sc.q0)) and np.all(np.isfinite(sc.v0))
    assert np.all(np.asarray(sc.system.gap(sc.q0)) >= 0)  # an admissible start
    m = sc.system.n_constraints
    assert len(sc.meta()["constraints"]) == m and sc.meta()["params"] == p
    np.testing.assert_array_equal(np.asarray(sc.system.restitution), np.full(m, p["e"]))
    assert sc.stepper.h == p["h"] and sc.stepper.theta == p["theta"]
    if "rounds" in p:
        assert sc.t_final == p["rounds"] * p["period"]
        assert {k: sc.extras[k] for k in ("rounds", "period")} == {
            "rounds": p["rounds"], "period": p["period"]}
        assert set(sc.extras) <= {"rounds", "period", "figures"}
    else:
        assert sc.t_final == p["t_final"]
    closed_loop = "gamma1" in p
    assert (sc.controller is not None) == closed_loop
    ctx = sc.meta()
    assert (ctx["task"] is not None) == closed_loop == ("task" in ctx["figures"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.t_final = 1.0


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(fc.ConfigError, match="unknown scenario 'bouncing_ball'") as info:
        scenarios.load("bouncing_ball")
    assert all(name in str(info.value) for name in NAMES)


# --------------------------------------------------------------------- parameters


def _numbers(defaults):
    """(key, path, default) of every float parameter and float list element."""
    for key, value in defaults.items():
        if isinstance(value, float):
            yield key, key, None
        elif isinstance(value, list):
            for i, v in enumerate(value):
                if isinstance(v, float):
                    yield key, f"{key}[{i}]", i


@pytest.mark.parametrize("name", NAMES)
def test_unknown_and_non_finite_values_name_the_field(name):
    defaults = scenarios.spec(name).defaults
    with pytest.raises(fc.ConfigError, match="no parameter 'colour'") as info:
        scenarios.resolve_params(name, {"colour": 1.0})
    assert all(key in str(info.value) for key in defaults)  # the allowed ones are listed
    n = 0
    for key, path, i in _numbers(defaults):
        for bad in (math.nan, math.inf, "nan", 1e13):
            value = bad if i is None else [bad if j == i else v
                                           for j, v in enumerate(defaults[key])]
            with pytest.raises(fc.ConfigError) as info:
                scenarios.resolve_params(name, {key: value})
            assert f"parameter {path!r}" in str(info.value), (path, bad, str(info.value))
            n += 1
    assert n >= 4 * 5


@pytest.mark.parametrize("name", NAMES)
def test_wrong_types_name_the_field(name):
    defaults = scenarios.spec(name).defaults
    wrong = {bool: 1.0, int: 2.5, float: "abc", str: 3.0, list: [1.0]}
    for key, value in defaults.items():
        bad = wrong[type(value)]
        if isinstance(value, list) and len(value) == 1:
            bad = [1.0, 2.0]
        with pytest.raises(fc.ConfigError, match=f"parameter '{key}'"):
            scenarios.resolve_params(name, {key: bad})
    for key in [k for k, v in defaults.items() if type(v) is int]:
        with pytest.raises(fc.ConfigError, match=f"parameter '{key}'"):
            scenarios.resolve_params(name, {key: True})  # a boolean is not an integer


@pytest.mark.parametrize("name", NAMES)
def test_an_override_changes_only_its_parameter(name):
    defaults = scenarios.spec(name).defaults
    for key, value in defaults.items():
        if isinstance(value, bool):
            new = not value
        elif isinstance(value, (int, float)):
            new = value + 1 if value != 0 else 0.5
        elif isinstance(value, list):
            new = [v + 0.25 for v in value]
        else:
            continue
        params = scenarios.resolve_params(name, {key: new})
        assert params[key] == new and type(params[key]) is type(value)
        assert {k: v for k, v in params.items() if k != key} == {
            k: v for k, v in defaults.items() if k != key}
    assert scenarios.spec(name).defaults == _toml(name)["params"]  # defaults untouched


def test_values_as_the_command_line_gives_them():
    opts = scenarios.parse_set_options(["e = 0.25", "t_final=1", "X0=[1.0, -1]"])
    assert opts == {"e": "0.25", "t_final": "1", "X0": "[1.0, -1]"}
    p = scenarios.resolve_params("bouncing-ball", {"e": "0.25", "t_final": "1"})
    assert p["e"] == 0.25 and p["t_final"] == 1.0 and type(p["t_final"]) is float
    p = scenarios.resolve_params("flexible-arm-corner", {"X0": "[1.0, -1]"})
    assert p["X0"] == [1.0, -1.0] and all(type(x) is float for x in p["X0"])
    p = scenarios.resolve_params("paper-8.1", {"rounds": 2.0, "smooth_start": "true",
                                              "corner": "aim"})
    assert p["rounds"] == 2 and type(p["rounds"]) is int
    assert p["smooth_start"] is True and p["corner"] == "aim"
    with pytest.raises(fc.ConfigError, match="key=value"):
        scenarios.parse_set_options(["e"])


def test_params_of_a_scenario_do_not_alias_the_defaults():
    p = scenarios.resolve_params("flexible-arm-corner", {})
    p["X0"][0] = 99.0
    try:
        assert scenarios.spec("flexible-arm-corner").defaults["X0"] == [1.29, -1.56]
    finally:
        scenarios.spec("flexible-arm-corner").defaults["X0"][:] = [1.29, -1.56]


# --------------------------------------------------------------------- built objects


def test_ball_overrides_reach_the_system():
    sc = scenarios.load("bouncing-ball", e=0.25, height=2.5, g=3.7, mass=0.2, h=2e-3,
                        theta=0.75, t_final=0.5)
    model = sc.system.model
    assert float(model.mass) == 0.2 and float(model.gravity) == 3.7
    np.testing.assert_array_equal(sc.q0, [0.0, 2.5])
    np.testing.assert_array_equal(sc.v0, [0.0, 0.0])
    assert np.asarray(sc.system.restitution).tolist() == [0.25]
    assert (sc.stepper.h, sc.stepper.theta, sc.t_final) == (2e-3, 0.75, 0.5)
    assert sc.system.constraint_names() == ["floor y >= 0"]


def _tip(lengths, x):
    a = np.cumsum(x)
    return np.array([np.sum(lengths * np.cos(a)), np.sum(lengths * np.sin(a))])


def test_arm_overrides_reach_the_model_and_the_wall():
    sc = scenarios.load("flexible-arm-corner", K=1500.0, J=0.2, g=9.0, X0=[1.2, -1.5],
                        wall_x=0.8)
    model = sc.system.model
    np.testing.assert_array_equal(model.stiffness, 1500.0 * np.eye(2))
    np.testing.assert_array_equal(model.motor_inertia, 0.2 * np.eye(2))
    assert float(model.rigid.gravity) == 9.0
    np.testing.assert_array_equal(sc.q0, [1.2, -1.5, 1.2, -1.5])  # motors at the links
    tip = _tip(np.array([0.5, 0.5]), [1.2, -1.5])
    np.testing.assert_allclose(sc.system.gap(sc.q0), [tip[1], 0.8 - tip[0]], atol=1e-15)
    assert sc.system.constraint_names() == ["floor y >= 0", "wall x <= 0.8"]


def test_flexible_joint_stop_starts_on_its_path_at_the_static_deflection(built):
    """q = stop - X = offset + amplitude at t = 0, at rest (cosine path); the motor is
    ahead of the link by the spring deflection that holds gravity: K (theta - X) =
    d/dX (m g lc sin X) = m g lc cos X."""
    sc = built["flexible-joint-stop"]
    p = sc.params
    x0 = p["stop"] - p["offset"] - p["amplitude"]
    theta0 = x0 + p["m"] * p["g"] * p["lc"] * math.cos(x0) / p["K"]
    np.testing.assert_allclose(sc.q0, [x0, theta0], atol=1e-12)
    np.testing.assert_allclose(sc.v0, [0.0, 0.0], atol=1e-12)


def _gravity_force(lengths, masses, g, x, eps=1e-6):
    """d/dX of g sum m_i y_i (centres of mass at mid-link), by central differences."""
    def potential(x):
        a = np.cumsum(x)
        joints = np.r_[0.0, np.cumsum(lengths * np.sin(a))]
        return g * np.sum(masses * (joints[:-1] + lengths / 2 * np.sin(a)))

    out = np.zeros(len(x))
    for i in range(len(x)):
        d = np.zeros(len(x))
        d[i] = eps
        out[i] = (potential(x + d) - potential(x - d)) / (2 * eps)
    return out


def test_three_link_floor_starts_on_its_circle(built):
    sc = built["three-link-floor"]
    p = sc.params
    lengths = np.array(p["lengths"])
    x0, th0 = np.asarray(sc.q0[:3]), np.asarray(sc.q0[3:])
    xd0 = np.asarray(sc.v0[:3])
    # the circle at phase pi/2: the top point, moving in -x at 2 pi r / period
    np.testing.assert_allclose(_tip(lengths, x0), [p["centre"][0], p["centre"][1] + p["radius"]],
                               atol=1e-9)
    assert np.sum(x0) == pytest.approx(p["link3_angle"], abs=1e-9)
    a, ad = np.cumsum(x0), np.cumsum(xd0)
    tip_velocity = [np.sum(-lengths * np.sin(a) * ad), np.sum(lengths * np.cos(a) * ad)]
    np.testing.assert_allclose(tip_velocity, [-2 * np.pi * p["radius"] / p["period"], 0.0],
                               atol=1e-9)
    assert ad[2] == pytest.approx(0.0, abs=1e-9)  # link 3 held at its angle
    np.testing.assert_allclose(sc.v0[3:], xd0, atol=1e-15)  # motors move with the links
    grav = _gravity_force(lengths, np.array(p["masses"]), p["g"], x0)
    np.testing.assert_allclose(p["K"] * (th0 - x0), grav, atol=1e-6)


def test_arm_obstacle_starts_above_the_obstacle(built):
    """d(0) = mean + amplitude above the surface at the angle pi/2; the angle moves at
    sweep 2 pi / period, so the tip moves in -x at (r + d) times that rate."""
    sc = built["arm-obstacle"]
    p = sc.params
    lengths = np.array([0.5, 0.5])
    x0, xd0 = np.asarray(sc.q0[:2]), np.asarray(sc.v0[:2])
    d0 = p["distance_mean"] + p["distance_amplitude"]
    np.testing.assert_allclose(_tip(lengths, x0),
                               [p["centre"][0], p["centre"][1] + p["radius"] + d0], atol=1e-9)
    assert float(sc.system.gap(sc.q0)[0]) == pytest.approx(d0, abs=1e-9)
    a, ad = np.cumsum(x0), np.cumsum(xd0)
    tip_velocity = [np.sum(-lengths * np.sin(a) * ad), np.sum(lengths * np.cos(a) * ad)]
    rate = p["angle_amplitude"] * 2 * np.pi / p["period"]
    np.testing.assert_allclose(tip_velocity, [-(p["radius"] + d0) * rate, 0.0], atol=1e-9)


@pytest.mark.parametrize("name", ["paper-8.1", "paper-8.3"])
def test_report_studies_start_at_rest_at_x0(name, built):
    sc = built[name]
    x0 = sc.params["X0"]
    np.testing.assert_array_equal(sc.q0, x0 + x0)
    np.testing.assert_array_equal(sc.v0, np.zeros(4))


# --------------------------------------------------------------------- a short run


def test_ball_free_flight_is_the_parabola():
    """Before the floor, y_k of the theta-method is the parabola shifted by the scheme's
    (theta - 1/2) g h t_k; v_k = -g t_k exactly (constant force)."""
    h, g, height, mass, theta = 1 / 256, 3.7, 2.0, 2.5, 0.500001
    sc = scenarios.load("bouncing-ball", height=height, g=g, mass=mass, h=h, theta=theta)
    traj = fc.simulate(sc, n_steps=100)
    assert traj.first_failure() is None
    t = np.asarray(traj.t)
    np.testing.assert_array_equal(t, np.arange(101) * h)
    y, vy = np.asarray(traj.q[:, 1]), np.asarray(traj.v[:, 1])
    parabola = height - g * t**2 / 2
    np.testing.assert_allclose(y, parabola - (theta - 0.5) * g * h * t, atol=1e-12, rtol=0)
    assert np.max(np.abs(y - parabola)) < 1e-8
    np.testing.assert_allclose(vy, -g * t, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(np.asarray(traj.q[:, 0]), 0.0)
    np.testing.assert_allclose(traj.kinetic_energy, mass * (g * t) ** 2 / 2, atol=1e-12)
    np.testing.assert_allclose(traj.gaps[:, 0], y, atol=1e-15)
    assert not np.any(traj.impulses) and not np.any(traj.active)
    assert traj.meta["scenario"] == "bouncing-ball" and traj.meta["params"]["g"] == g

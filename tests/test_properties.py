"""Property-based tests (hypothesis) over scenario parameters and bad inputs.

In-range parameter sets run to an OK status or a recorded failure, never to silent
non-finite values; out-of-range or mistyped values are always a ``ConfigError``
raised before anything is compiled.
"""

import math
import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import flexcontact as fc  # noqa: E402

RUNS = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])
INPUTS = settings(max_examples=60, deadline=None, derandomize=True)


def _check_run(traj):
    status = np.asarray(traj.status)
    ok = status == int(fc.integrate.STEP_STATUS.OK)
    first = traj.first_failure()
    if first is None:
        assert np.all(ok)
    else:
        assert traj.failure_message()  # a failure is named
    # every OK point is finite
    for name in ("q", "v", "gaps"):
        arr = np.asarray(getattr(traj, name))
        rows = ok[: arr.shape[0]]
        assert np.all(np.isfinite(arr[rows])), name


@RUNS
@given(e=st.floats(0.0, 1.0), height=st.floats(0.01, 5.0), g=st.floats(0.0, 50.0),
       mass=st.floats(0.01, 100.0), h=st.floats(1e-4, 2e-2))
def test_bouncing_ball_in_range_runs_ok_or_records_its_failure(e, height, g, mass, h):
    sc = fc.scenarios.load("bouncing-ball", e=e, height=height, g=g, mass=mass, h=h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # coarse-step warnings
        traj = fc.simulate(sc, n_steps=300)
    _check_run(traj)
    # no energy from nowhere: the total energy never exceeds the initial one by more
    # than round-off (e <= 1, gravity only)
    total = traj.energy(sc.system)["total"]
    ok = np.asarray(traj.status) == int(fc.integrate.STEP_STATUS.OK)
    assert np.max(total[ok]) <= total[0] + 1e-9 * max(1.0, abs(total[0]))


@RUNS
@given(e=st.floats(0.0, 0.99), K=st.floats(50.0, 5000.0), J=st.floats(0.01, 1.0),
       h=st.floats(5e-4, 4e-3))
def test_flexible_arm_in_range_runs_ok_or_records_its_failure(e, K, J, h):
    sc = fc.scenarios.load("flexible-arm-corner", e=e, K=K, J=J, h=h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        traj = fc.simulate(sc, n_steps=400)
    _check_run(traj)


BAD_VALUES = st.one_of(
    st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.just("x"), st.just(None),
    st.just([1.0, 2.0]), st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False))


@INPUTS
@given(field=st.sampled_from(["e", "height", "mass", "h", "t_final"]), value=BAD_VALUES)
def test_bad_ball_parameters_are_config_errors(field, value):
    if field == "height" and isinstance(value, float) and math.isfinite(value):
        value = -1.0 - abs(value)  # a finite height below the floor
    with pytest.raises(fc.ConfigError) as info:
        fc.scenarios.load("bouncing-ball", **{field: value})
    assert field in str(info.value)


@INPUTS
@given(field=st.sampled_from(["h", "theta", "newton_tol", "gamma", "newton_max_iter"]),
       value=BAD_VALUES)
def test_bad_stepper_parameters_are_config_errors(field, value):
    with pytest.raises(fc.ConfigError) as info:
        fc.integrate.MoreauJean(**{field: value})
    assert field in str(info.value)


@INPUTS
@given(e=st.one_of(st.floats(1.0 + 1e-9, 1e6), st.floats(-1e6, -1e-9), st.just(math.nan)))
def test_restitution_outside_0_1_is_a_config_error(e):
    arm = fc.model.paper_arm()
    with pytest.raises(fc.ConfigError, match="restitution"):
        fc.model.ContactSystem(arm, [fc.model.floor(arm)], restitution=e)

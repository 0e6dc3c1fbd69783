"""Energy at impacts: with e < 1 an impact step does not add energy (issue reproducer:
a flexible arm in a corner, e = 0.96, whose springs slow the approach within a step)."""

import numpy as np
import pytest

import flexcontact as fc

PARAMS = dict(e=0.9609080882398785, K=242.16778637811257, J=0.026189031517416115,
              h=0.0035110676638251018)


def _energy_steps(impact_law):
    sc = fc.scenarios.load("flexible-arm-corner", **PARAMS)
    stepper = fc.integrate.MoreauJean(h=sc.stepper.h, theta=sc.stepper.theta,
                                      impact_law=impact_law)
    traj = fc.simulate(sc, n_steps=2000, stepper=stepper)
    assert traj.first_failure() is None, traj.failure_message()
    total = traj.energy(sc.system)["total"]
    gain = np.diff(total) / abs(total[0])
    impact = np.any(np.asarray(traj.impulses)[1:] > 0, axis=1)
    assert impact.sum() >= 5
    return gain[impact], gain[~impact]


def test_dissipative_impact_law_never_adds_energy_at_an_impact():
    at_impacts, elsewhere = _energy_steps("dissipative")
    # the smooth steps drift by the theta-method's error (theta = 1/2 + 1e-6): < 1e-6
    assert np.max(np.abs(elsewhere)) < 1e-6
    assert np.max(at_impacts) <= 1e-6


def test_textbook_law_gains_energy_where_the_springs_slow_the_approach():
    at_impacts, _ = _energy_steps("newton")
    assert np.max(at_impacts) > 1e-3  # measured: +0.55 % of the initial energy


def test_impact_law_checked():
    with pytest.raises(fc.ConfigError, match="impact_law must be one of"):
        fc.integrate.MoreauJean(impact_law="elastic")

"""The discretization floor of (b): measured at two time steps, refused for a jump.

The runs are synthetic: V decays at rate 2, plus a ripple whose size falls as h^2 (the
mark of a sampled loop with a held input); the ripple makes V grow once the decaying part
is small. The floor's order is then 2 by construction, and a jump planted on top keeps
its size at both steps.
"""

from types import SimpleNamespace

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import discretization_floor, weak_stability


def _run(h, jump_at=None, factor=50.0, ripple=10.0):
    t = np.arange(0.0, 3.0 + h / 2, h)
    v = 0.5 * np.exp(-2.0 * t) + ripple * h**2 * (1.0 + 0.5 * np.sin(40.0 * t))
    if jump_at is not None:
        v = np.where(t >= jump_at, factor * v, v)
    n = t.size
    return SimpleNamespace(t=t, h=h, save_every=1, impulses=np.zeros((n, 1)),
                           records={"V": v, "mode": np.zeros(n, dtype=int)})


def test_a_floor_that_falls_as_h2_is_measured_and_b_holds_above_it():
    coarse, fine = _run(0.01), _run(0.005)
    # Without the refined run the ripple is a growth of V: (b) fails.
    assert not weak_stability(coarse).b.holds
    fl = discretization_floor(coarse, fine)
    assert fl.accepted
    assert fl.order == pytest.approx(2.0, abs=0.25)  # sampled maxima: 1.84
    # V grows only where its decaying part is below 10 x the ripple: level <= 11.5 x 10 h^2.
    assert 10.0 * 0.01**2 < fl.level <= 11.5 * 10.0 * 0.01**2
    res = weak_stability(coarse, refined=fine)
    assert res.b.holds and res.b.floor.accepted
    assert res.b.gamma_hat > 0
    # Every checked step ends above the floor and decays.
    v = coarse.records["V"]
    assert np.all(v[1:][(v[:-1] > fl.level) & (v[1:] > fl.level)]
                  < v[:-1][(v[:-1] > fl.level) & (v[1:] > fl.level)])


def test_a_planted_jump_is_never_put_under_the_floor():
    coarse, fine = _run(0.01, jump_at=1.5), _run(0.005, jump_at=1.5)
    fl = discretization_floor(coarse, fine)
    assert not fl.accepted
    assert fl.order == pytest.approx(0.0, abs=0.05)
    assert fl.t == pytest.approx(1.5, abs=0.011)
    res = weak_stability(coarse, refined=fine)
    assert not res.b.holds
    assert res.b.worst_t == pytest.approx(1.5, abs=0.011)
    assert "floor was refused" in res.verdict


def test_floor_needs_a_smaller_step():
    with pytest.raises(fc.ConfigError, match="smaller step"):
        discretization_floor(_run(0.005), _run(0.01))
    no_h = _run(0.01)
    no_h.h = None
    with pytest.raises(fc.ConfigError, match="h = None"):
        discretization_floor(no_h, _run(0.005))


@pytest.mark.parametrize("design", ["certified", "report"])
def test_the_floor_on_real_runs(design):
    """three-link-floor at h and h/2: under the certified design (the default) the rises of
    V fall with h (order 2.4 measured) and Proposition 2 holds above the floor; under the
    report's design the jump of V at tau_0 (2.433 s) keeps its size (0.023 at h, 0.020 at
    h/2) and the floor is refused there, so (b) fails."""
    h = 1e-3
    runs = [fc.simulate(fc.scenarios.load("three-link-floor", design=design, h=hh),
                        progress=False) for hh in (h, h / 2)]
    res = weak_stability(runs[0], impact_speed=1e-6, refined=runs[1])
    fl = res.b.floor
    if design == "certified":
        assert fl.accepted and fl.order > 1.5
        assert res.holds and res.b.gamma_hat > 0.5 and res.delta_holds
    else:
        assert not fl.accepted and abs(fl.order) < 0.5
        assert fl.t == pytest.approx(2.433, abs=2e-3)
        assert not res.b.holds

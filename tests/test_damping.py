"""The damping of (20): gamma1 s1 in task coordinates (the report's (20), the scenarios'
default) or gamma1 Pi^T Pi s1 (``damping="links"``, the reproduction study's setting).

References: the model's own mass matrix M(X) (the damping rates of ``links`` are those of
gamma1 M(X)^-1 whatever the task coordinates), and the report's Section 8.3 (Figure 7: with
a tangential approach the arm stays in the transition phase, no impact).
"""

import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact.control import MODE
from flexcontact.integrate import STEP_STATUS


def _rates(ctrl, x):
    """Eigenvalues of M(q)^-1 Gamma1 at the link configuration x (at rest)."""
    _, _, mq, _, _, pi = ctrl.coords.transformed(jnp.asarray(x), jnp.zeros(2))
    g1 = np.asarray(ctrl._gamma1(pi))
    g1 = g1 * np.eye(2) if g1.ndim == 0 else g1
    return np.sort(np.linalg.eigvals(np.linalg.solve(np.asarray(mq), g1)).real)


@pytest.mark.parametrize("name", ["paper-8.1", "paper-8.3"])
def test_links_damping_rates_do_not_depend_on_the_task_coordinates(name):
    """M(q)^-1 gamma1 Pi^T Pi = Pi^-1 (gamma1 M(X)^-1) Pi: its eigenvalues are gamma1 times
    those of M(X)^-1, in metres or in link units; with gamma1 s1 they are not."""
    rng = np.random.default_rng(3)
    links = fc.scenarios.load(name, damping="links").controller
    scaled = fc.scenarios.load(name, damping="links", task_scale="links").controller
    task = fc.scenarios.load(name).controller
    gamma1 = float(links.gains.gamma1)
    for _ in range(8):
        x = np.array([rng.uniform(0.3, 1.5), rng.uniform(-2.9, -0.4)])
        mass = np.asarray(links.coords.rigid.mass_matrix(jnp.asarray(x)))
        want = np.sort(gamma1 / np.linalg.eigvalsh(mass))
        np.testing.assert_allclose(_rates(links, x), want, rtol=1e-9)
        np.testing.assert_allclose(_rates(scaled, x), want, rtol=1e-9)
    # At 8.3's folded arm (tip 0.095 m from the base) the tip's y weighs 125 kg in M(q):
    # gamma1 s1 in metres damps that direction at about 0.08 / s.
    x = np.array([1.4755, -2.9509])
    assert _rates(task, x)[0] < 0.1
    assert _rates(links, x)[0] > 5.0


def test_tangential_approach_stays_in_the_transition_with_links_damping():
    """Section 8.3 (Figures 7-8): nu = 0, the C^3 start: with damping = links the tip
    approaches the floor without touching it, the task stays in the transition before
    its first impact and V falls by five decades in 7.5 s; with gamma1 s1 in metres the slow
    s1 mode carries the tip onto the floor (about 7.06 s). The transition that never
    touches is named: TRANSITION_STALLED half a period (5 s) after tau_0, its only
    failure."""
    out = {}
    for damping in ("links", "task"):
        sc = fc.scenarios.load("paper-8.3", smooth_start=True, damping=damping, design="report")
        traj = fc.simulate(sc, t_final=12.0, progress=False)
        out[damping] = traj
    assert out["task"].first_failure() is None, out["task"].failure_message()
    status = np.asarray(out["links"].status)
    failed = np.nonzero(status != STEP_STATUS.OK)[0]
    assert failed.size == 1 and status[failed[0]] == STEP_STATUS.TRANSITION_STALLED
    tau0_links = float(np.asarray(out["links"].records["tau0"])[-1])
    assert float(out["links"].t[failed[0] - 1]) == pytest.approx(tau0_links + 5.0, abs=1.5e-3)
    links = out["links"]
    gap = np.asarray(links.gaps)[:, 0]
    assert np.all(gap > 0.0), gap.min()
    mode = np.asarray(links.records["mode"])
    assert mode[-1] == MODE.PRE
    t = np.asarray(links.t)
    v = np.asarray(links.records["V"])
    tau0 = float(np.asarray(links.records["tau0"])[-1])
    k0 = int(np.searchsorted(t, tau0))
    assert v[-1] < 1e-5 * v[k0]  # five decades in the 7.5 s after tau_0 = 4.46 s
    touched = np.asarray(out["task"].gaps)[:, 0] <= 0.0
    assert touched.any()
    assert 6.5 < float(t[np.argmax(touched)]) < 7.5


def test_unknown_damping_is_refused():
    with pytest.raises(fc.ConfigError, match="damping"):
        fc.scenarios.load("paper-8.1", damping="metres")

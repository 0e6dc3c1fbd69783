"""The certified design resumes a transition whose contact opens after t_f.

On flexible-joint-stop at h = 5e-4 s with the authors' t_f (3 steps of contact,
``persist_time = 0``) the link rebounds off the stop after the first transition's t_f (the
motor still swings after the impact): a constrained phase without contact. The transition
resumes (mode 3 -> 2), the link comes back with a second impact, and t_f is reached again;
the analysis counts one transition, whose impact window holds the second impact.
"""

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import weak_stability
from flexcontact.analysis._transitions import transitions
from flexcontact.control import MODE


@pytest.fixture(scope="module")
def runs():
    out = {}
    for design in ("certified", "report"):
        sc = fc.scenarios.load("flexible-joint-stop", design=design, persist_steps=3,
                               persist_time=0.0, h=5e-4)
        out[design] = fc.simulate(sc, t_final=6.2)
    return out


def _changes(traj):
    mode = np.asarray(traj.records["mode"])
    k = np.nonzero(np.diff(mode))[0] + 1
    return [(float(traj.t[i]), int(mode[i - 1]), int(mode[i])) for i in k]


def test_contact_lost_after_t_f_resumes_the_transition(runs):
    traj = runs["certified"]
    ch = _changes(traj)
    back = [c for c in ch if (c[1], c[2]) == (MODE.CONSTRAINED, MODE.POST)]
    assert len(back) == 1  # measured: at 1.3195 s, once the t_f blend (0.1 s) is over
    t_back = back[0][0]
    i = int(np.searchsorted(traj.t, t_back))
    # The stop was open at the step that resumed: gap > 0 and no percussion.
    assert np.asarray(traj.gaps)[i, 0] > 0.0
    assert np.asarray(traj.impulses)[i, 0] == 0.0
    # ... and a constrained phase follows again, after a second impact.
    again = [c for c in ch if c[0] > t_back and (c[1], c[2]) == (MODE.POST, MODE.CONSTRAINED)]
    assert again
    t_f2 = again[0][0]
    imp = np.asarray(traj.impulses)[:, 0]
    assert np.any(imp[(traj.t > t_back) & (traj.t < t_f2)] > 0)
    # One transition per round, not a third one for the resumption.
    ws = weak_stability(traj, impact_speed=1e-6)
    assert len(ws.transitions) == 2
    k = next(i for i, tr in enumerate(ws.transitions) if tr.tau0 < t_back < (tr.t_f or 1e9))
    assert ws.transitions[k].t_f == pytest.approx(t_f2)
    assert t_back < ws.transitions[k].t_inf < t_f2
    summary = transitions(traj)
    assert len(summary) == 2 and summary[k].end == pytest.approx(t_f2)


def test_the_report_design_does_not_resume(runs):
    ch = _changes(runs["report"])
    assert not [c for c in ch if (c[1], c[2]) == (MODE.CONSTRAINED, MODE.POST)]

"""weak_stability: Proposition 2 (a)-(d) measured on synthetic closed-loop records."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from flexcontact._checks import ConfigError
from flexcontact.analysis import WeakStability, format_weak_stability, weak_stability

DT = 0.125
GAMMA = math.log(2.0)  # V halves every 8 steps
N1 = 40

# Layout of the synthetic run (indices of t_j = j DT):
#   0-3 free, 4-5 PRE (tau_0^0 = t_4), 6-9 POST (t_0^0 = t_6), impacts at 6 and 8
#   (t_inf^0 = t_8), 10-12 constrained (t_f^0 = t_10), 13-14 release, 15-17 free,
#   18-19 PRE (tau_0^1 = t_18), 20-24 POST (t_0^1 = t_20, single impact: t_inf^1 = t_20),
#   25-39 constrained (t_f^1 = t_25).
S0, I0, II0, F0 = 4, 6, 8, 10
S1, I1, II1, F1 = 18, 20, 20, 25
# V just before each tau_0 (index S-1) and right after each last impact (index II+1):
A0, B0 = 0.5, 4.0  # transition 0 jumps by 3.5
A1, B1 = 2.0, 5.0  # transition 1 jumps by 3.0


def _modes():
    mode = np.zeros(N1, dtype=int)
    mode[S0:I0] = 1
    mode[I0:F0] = 2
    mode[F0:13] = 3
    mode[13:15] = 4
    mode[S1:I1] = 1
    mode[I1:F1] = 2
    mode[F1:] = 3
    return mode


def _values(a0=A0, b0=B0, a1=A1, b1=B1):
    t = DT * np.arange(N1)
    v = np.empty(N1)
    # Each decaying piece is anchored at an exact value; V = anchor exp(-GAMMA (t - t_anchor)).
    v[:I0] = a0 * np.exp(-GAMMA * (t[:I0] - t[S0 - 1]))
    v[I0:II0 + 1] = [3.0, 1.0, 3.5]  # inside [t_0^0, t_inf^0]: anything
    v[II0 + 1:I1] = b0 * np.exp(-GAMMA * (t[II0 + 1:I1] - t[II0 + 1]))
    v[I1] = 6.0
    v[II1 + 1:] = b1 * np.exp(-GAMMA * (t[II1 + 1:] - t[II1 + 1]))
    # 8 steps of DT from t_9 to t_17 halve V: set the anchors exactly.
    assert S1 - 1 - (II0 + 1) == 8
    assert a1 == b0 / 2
    v[S0 - 1], v[II0 + 1], v[S1 - 1], v[II1 + 1] = a0, b0, a1, b1
    imp = np.zeros((N1, 2))
    imp[I0, 0] = 0.3
    imp[II0, 1] = 0.1
    imp[I1, 0] = 0.2
    return t, v, imp


def make(t=None, v=None, mode=None, imp=None, **extra):
    t0, v0, imp0 = _values()
    records = {"V": v0 if v is None else v, "mode": _modes() if mode is None else mode}
    records.update(extra)
    return SimpleNamespace(t=t0 if t is None else t, impulses=imp0 if imp is None else imp,
                           records=records)


def excluded_steps():
    """Steps [t_j, t_j+1] touching [t_0^k, t_inf^k]: j = I0-1..II0 and I1-1..II1."""
    out = set(range(I0 - 1, II0 + 1)) | set(range(I1 - 1, II1 + 1))
    return out


# ---------------------------------------------------------------------------


def test_nominal_run_all_conditions():
    res = weak_stability(make(), gamma_theory=0.5, rho_bar=0.25)
    assert isinstance(res, WeakStability)
    t = DT * np.arange(N1)
    # Transitions found where the layout put them.
    tr = res.transitions
    assert [x.tau0 for x in tr] == [t[S0], t[S1]]
    assert [x.t_impact for x in tr] == [t[I0], t[I1]]
    assert [x.t_inf for x in tr] == [t[II0], t[II1]]
    assert [x.t_f for x in tr] == [t[F0], t[F1]]
    # (a)
    assert res.a.holds
    assert res.a.lengths == ((F0 - S0) * DT, (F1 - S1) * DT)
    assert res.a.max_length == (F1 - S1) * DT
    # (b)
    assert res.b.holds
    assert res.b.gamma_hat == pytest.approx(GAMMA, rel=1e-9)
    assert res.b.n_checked == (N1 - 1) - len(excluded_steps())
    assert res.b.n_impact_window == len(excluded_steps())
    assert res.b.frac_increasing == 0.0
    assert res.b.theory_met is True
    # (c)
    assert res.c.holds and res.c.V_tau0 == A0 and res.c.tau0 == t[S0]
    # (d): rho* = 1 gives xi = the largest jump, exactly.
    assert res.d.holds
    assert res.d.V_tau0 == (A0, A1) and res.d.V_inf == (B0, B1)
    assert res.d.rho_theorem == 1.0
    assert res.d.xi_theorem == max(B0 - A0, B1 - A1) == 3.5
    # LP: at rho = 0 the line of k = 1 (slope A1 = 2 > 1) is active, so rho grows until the
    # two lines B_k - rho A_k cross: rho = (B1 - B0) / (A1 - A0) = 2/3, xi = B0 - rho A0 = 11/3.
    rho = (B1 - B0) / (A1 - A0)
    assert res.d.rho_lp == pytest.approx(rho, rel=1e-12)
    assert res.d.xi_lp == pytest.approx(B0 - rho * A0, rel=1e-12)
    assert res.d.rho_lp + res.d.xi_lp < 1.0 + res.d.xi_theorem
    # delta and R.
    decay = max(math.exp(-GAMMA * (F0 - II0) * DT), math.exp(-GAMMA * (F1 - II1) * DT))
    delta = decay * (1.0 + 3.5)
    assert res.delta == pytest.approx(delta, rel=1e-9)
    assert res.V_tau0_max_later == A1
    assert A1 <= delta and res.delta_holds is True
    assert res.R == pytest.approx(math.sqrt(delta / 0.25), rel=1e-9)
    assert res.holds
    assert res.verdict.startswith("Proposition 2 met")


def test_lp_is_optimal_against_a_grid():
    res = weak_stability(make())
    a, b = np.array([A0, A1]), np.array([B0, B1])
    rho = np.linspace(0, 3, 30001)
    best = np.min(rho + np.maximum(0, np.max(b[None] - rho[:, None] * a[None], axis=1)))
    assert res.d.rho_lp + res.d.xi_lp == pytest.approx(best, abs=1e-4)
    assert np.all(b <= res.d.rho_lp * a + res.d.xi_lp + 1e-12)


def test_lp_trivial_when_all_v_tau0_below_one():
    # All V(tau_0^k) < 1: every line has slope < 1, the optimum is rho* = 0, xi = max V_inf.
    t, v, imp = _values()
    v = v.copy()
    v[S1 - 1] = 0.75
    res = weak_stability(make(v=v))
    assert res.d.rho_lp == 0.0 and res.d.xi_lp == B1


def test_to_dict_is_plain_json():
    res = weak_stability(make())
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert set(back) >= {"a", "b", "c", "d", "delta", "R", "verdict"}
    assert back["R"] is None
    assert back["b"]["holds"] is True
    assert back["d"]["V_inf"] == [B0, B1]
    # No transitions: missing numbers become None, still valid JSON.
    empty = weak_stability(make(mode=np.zeros(N1, dtype=int)))
    back = json.loads(json.dumps(empty.to_dict(), allow_nan=False))
    assert back["delta"] is None and back["c"]["V_tau0"] is None
    assert back["d"]["holds"] is False and back["c"]["holds"] is False
    assert back["a"]["holds"] is True


def test_format_lines():
    text = format_weak_stability(weak_stability(make(), rho_bar=1.0))
    lines = text.splitlines()
    assert lines[0].startswith("(a) ok") and lines[1].startswith("(b) ok")
    assert "R = " in lines[4]
    assert lines[-1].startswith("Proposition 2 met")


# ---------------------------------------------------------------------------
# (a)


@pytest.mark.parametrize("cut", [22, 19])  # inside POST of k = 1, inside PRE of k = 1
def test_unfinished_transition_fails_a(cut):
    t, v, imp = _values()
    traj = make(t=t[:cut], v=v[:cut], mode=_modes()[:cut], imp=imp[:cut])
    res = weak_stability(traj)
    assert not res.a.holds
    assert res.a.n_started == 2 and res.a.n_ended == 1
    assert res.a.lengths == ((F0 - S0) * DT, None)
    assert res.transitions[1].t_f is None
    assert res.transitions[1].t_impact == (t[I1] if cut > I1 else None)
    # (d) uses the finished transition only.
    assert res.d.V_tau0 == (A0,) and res.d.xi_theorem == B0 - A0
    assert "(a)" in res.verdict and not res.holds


# ---------------------------------------------------------------------------
# (b)


def test_increase_outside_windows_fails_b_and_is_located():
    t, v, imp = _values()
    v = v.copy()
    j = 13  # first release step: V(t_13) = 3 x the decay
    v[j] *= 3.0
    res = weak_stability(make(v=v))
    assert not res.b.holds
    # Step [t_12, t_13]: log ratio = log 3 - GAMMA DT.
    assert res.b.gamma_hat == pytest.approx(-(math.log(3.0) - GAMMA * DT) / DT, rel=1e-9)
    assert res.b.worst_t == t[j] and res.b.worst_interval == (t[j - 1], t[j])
    assert res.b.worst_mode == 4 and res.b.worst_mode_start == 3
    assert res.b.frac_increasing == pytest.approx(1 / ((N1 - 1) - len(excluded_steps())))
    assert "(b)" in res.verdict and f"{t[j]:.6g}" in res.verdict


def test_jump_at_a_switching_instant_counts_against_b():
    # V jumps up at tau_0^0 (the deformation of q_d); that step is outside [t_0, t_inf].
    t, v, imp = _values()
    v = v.copy()
    v[S0:I0] *= 1.5
    res = weak_stability(make(v=v))
    assert not res.b.holds
    assert res.b.worst_t == t[S0] and res.b.worst_mode == 1 and res.b.worst_mode_start == 0


def test_increase_inside_impact_window_is_ignored():
    t, v, imp = _values()
    v = v.copy()
    v[II0] = 100.0  # inside [t_0^0, t_inf^0]: steps [t_7, t_8] and [t_8, t_9] are skipped
    v[I1] = 1e3  # the impact step of k = 1
    res = weak_stability(make(v=v))
    assert res.b.holds and res.b.gamma_hat == pytest.approx(GAMMA, rel=1e-9)


def test_floor_skips_round_off_noise():
    t, v, imp = _values()
    v = v.copy()
    v[-2], v[-1] = 1e-25, 3e-25  # an "increase" at the round-off level
    res = weak_stability(make(v=v))
    assert res.b.holds and res.b.gamma_hat == pytest.approx(GAMMA, rel=1e-9)
    assert res.b.v_floor == 1e-18 * float(np.max(v))
    assert res.b.n_below_floor == 2  # [t_37, t_38] and [t_38, t_39]
    strict = weak_stability(make(v=v), v_floor=0.0)
    assert not strict.b.holds and strict.b.worst_t == t[-1]
    assert strict.b.gamma_hat == pytest.approx(-math.log(3.0) / DT, rel=1e-9)


def test_gamma_theory_comparison():
    assert weak_stability(make(), gamma_theory=GAMMA).b.theory_met is True
    assert weak_stability(make(), gamma_theory=1.01 * GAMMA).b.theory_met is False
    assert weak_stability(make()).b.theory_met is None


# ---------------------------------------------------------------------------
# (c)


def test_v_tau0_of_two_fails_c():
    t, v, imp = _values()
    v = v.copy()
    v[:I0] = 2.0 * np.exp(-GAMMA * (t[:I0] - t[S0 - 1]))
    v[S0 - 1] = 2.0
    res = weak_stability(make(v=v))
    assert not res.c.holds and res.c.V_tau0 == 2.0
    assert res.a.holds and res.b.holds and res.d.holds
    # xi grows with the smaller V(tau_0^0): B0 - 2 = 2 < B1 - A1 = 3.
    assert res.d.xi_theorem == B1 - A1
    assert "(c)" in res.verdict and not res.holds


def test_conclusion_can_fail_when_c_fails():
    # V(tau_0^0) = 8, a jump of 8 to V(t_inf^0) = 16, halved to V(tau_0^1) = 8 by t_17; the
    # second transition lowers V (5 < 8). xi = 8, delta = 2^(-1/4) (1 + 8) < 8 = V(tau_0^1).
    t, v, imp = _values(a0=8.0, b0=16.0, a1=8.0, b1=5.0)
    res = weak_stability(make(v=v))
    assert not res.c.holds and res.d.xi_theorem == 8.0
    delta = max(math.exp(-GAMMA * (F0 - II0) * DT), math.exp(-GAMMA * (F1 - II1) * DT)) * 9.0
    assert res.delta == pytest.approx(delta, rel=1e-9)
    assert delta < 8.0 and res.delta_holds is False


# ---------------------------------------------------------------------------
# impacts vs persistent contact


def test_impact_speed_separates_persistent_contact():
    t, v, imp = _values()
    imp = imp.copy()
    imp[II0 + 1:F0 + 1, 0] = 0.05  # contact force after the last impact, up to t_f^0
    u = np.zeros_like(imp)
    u[I0 - 1, 0] = -1.0  # approaching before the first impact
    u[II0 - 1, 1] = -0.5  # and before the second
    traj = make(imp=imp)
    plain = weak_stability(traj)
    assert plain.transitions[0].t_inf == t[F0]  # any positive impulse counts
    traj.normal_velocity = u
    res = weak_stability(traj, impact_speed=1e-6)
    assert res.transitions[0].t_inf == t[II0]
    assert res.transitions[1].t_inf == t[I1]  # no approach velocity there: t_inf = t_0
    with pytest.raises(ConfigError, match="normal_velocity"):
        weak_stability(make(), impact_speed=1e-6)


def test_post_without_pre_starts_a_transition():
    mode = _modes()
    mode[S1:I1] = 0  # PRE not saved
    res = weak_stability(make(mode=mode))
    assert res.a.n_started == 2
    assert res.transitions[1].tau0 == res.transitions[1].t_impact == DT * I1


def test_real_trajectory_object():
    from flexcontact.integrate import Trajectory

    t, v, imp = _values()
    z = np.zeros((N1, 2))
    traj = Trajectory(t=t, q=z, v=z, impulses=imp, gaps=z, normal_velocity=z,
                      active=z.astype(bool), kinetic_energy=np.zeros(N1),
                      newton_iterations=np.zeros(N1, int), status=np.zeros(N1, int),
                      u=z, records={"V": v, "mode": _modes()}, h=DT)
    res = weak_stability(traj)
    assert res.holds and res.d.xi_theorem == 3.5


# ---------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("drop", ["V", "mode"])
def test_missing_record(drop):
    traj = make()
    del traj.records[drop]
    with pytest.raises(ConfigError, match=f"'{drop}'"):
        weak_stability(traj)


def test_missing_attribute():
    with pytest.raises(ConfigError, match="records"):
        weak_stability(SimpleNamespace(t=np.arange(3.0), impulses=np.zeros((3, 1))))


@pytest.mark.parametrize("field,value,match", [
    ("V", np.ones(N1 - 1), r"records\['V'\]"),
    ("mode", np.zeros((N1, 1), int), r"records\['mode'\]"),
    ("mode", np.full(N1, 7), r"records\['mode'\]"),
    ("V", np.r_[1.0, np.nan, np.ones(N1 - 2)], r"records\['V'\] must be finite"),
])
def test_bad_records(field, value, match):
    traj = make()
    traj.records[field] = value
    with pytest.raises(ConfigError, match=match):
        weak_stability(traj)


def test_bad_shapes_and_arguments():
    t, v, imp = _values()
    with pytest.raises(ConfigError, match="impulses"):
        weak_stability(make(imp=imp[:, 0]))
    with pytest.raises(ConfigError, match="impulses"):
        weak_stability(make(imp=imp[1:]))
    with pytest.raises(ConfigError, match="increasing"):
        weak_stability(make(t=t[::-1].copy()))
    with pytest.raises(ConfigError, match="rho_bar"):
        weak_stability(make(), rho_bar=0.0)
    with pytest.raises(ConfigError, match="v_floor"):
        weak_stability(make(), v_floor=-1.0)


def test_a_failed_run_is_checked_up_to_the_failure():
    """A non-finite V from some step on (a failed run): the hypotheses are checked on the
    run before it, and the verdict names the time (as closed_loop_summary does)."""
    traj = make()
    k = N1 - 4
    full = weak_stability(traj)
    traj.records["V"] = np.where(np.arange(N1) >= k, np.nan, traj.records["V"])
    res = weak_stability(traj)
    assert res.checked_until == pytest.approx(traj.t[k])
    assert f"not finite from t = {traj.t[k]:.6g} s" in res.verdict
    assert res.b.n_checked < full.b.n_checked
    assert res.c.V_tau0 == full.c.V_tau0


def test_delta_not_applicable_without_decay():
    """With gamma_hat <= 0 (V grows on a checked step) there is no delta, hence no R: the
    result says "not applicable" instead of printing exp(+...) as a bound."""
    traj = make()
    v = traj.records["V"].copy()
    v[5:] *= 3.0  # a jump in free motion, before the first transition
    traj.records["V"] = v
    res = weak_stability(traj, rho_bar=0.5)
    assert res.b.gamma_hat < 0 and not res.b.holds
    assert res.delta is None and res.R is None and not res.delta_applicable
    assert res.delta_holds is None
    text = format_weak_stability(res)
    assert "delta = not applicable" in text and "R = not applicable" in text
    assert "e+" not in text.split("delta")[1].split(",")[0]

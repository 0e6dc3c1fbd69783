"""The controller's loop rate along its desired path: at the samples of ``check_path``.

``SwitchingController.loop_rate(q)`` is the fastest decay rate of the loops the input
closes at a configuration (gamma1 / lambda_min(J) on the motors, the largest eigenvalue
of M(q)^-1 Gamma1 on the links). ``simulate`` warns when h times it exceeds 1 (the input
is held over each step; beyond about 1.5 the sampled loop diverged in the runs measured).
M(q) changes along the path, so the rate at the initial state alone can miss where the
loop is fastest (a new user's arm: 1405 1/s at t = 0, 1885 1/s later, diverging).

``check_path`` already follows the desired motion with Newton's method, sample by
sample, in one compiled program; that program also gives ``loop_rate_terms`` at each of
its configurations (``path_rate_terms``: one scan, no LAPACK call), and ``check_path``
keeps their rates here (``record_path_rates``: a batched NumPy eigensolve), under the
controller. ``simulate`` then warns at the worst of the initial state and the samples
its run reaches (``path_rates_of``, ``worst_rate``), with the time and the largest
gamma1 that keeps h x rate within the bound (``integrate._simulate._gamma1_within``).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PathLoopRate", "path_rate_terms", "path_rates_of", "rates_of_terms",
           "record_path_rates", "worst_rate"]


def path_rate_terms(ctrl, xs):
    """``ctrl.loop_rate_terms`` at each configuration (row) of ``xs``, stacked: a tuple of
    pairs (A, B), each of shape (samples, k, k). One scan, jittable, without a LAPACK
    call (the C emitter expresses it)."""

    def body(c, x):
        return c, ctrl.loop_rate_terms(x)

    return jax.lax.scan(body, jnp.zeros(()), xs)[1]


def _largest_batched(a, b) -> np.ndarray:
    """Per sample, the largest eigenvalue of a^-1 b (``_linalg.largest_generalized_
    eigenvalue``, batched over the first axis); NaN where a is not positive definite or
    a value is not finite."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = np.full(a.shape[0], np.nan)
    if a.shape[-1] == 0:
        return np.full(a.shape[0], -np.inf)
    ok = np.all(np.isfinite(a), axis=(1, 2)) & np.all(np.isfinite(b), axis=(1, 2))
    try:
        li = np.linalg.inv(np.linalg.cholesky(a[ok]))
    except np.linalg.LinAlgError:  # one is not positive definite: each on its own
        for k in np.flatnonzero(ok):
            try:
                li = np.linalg.inv(np.linalg.cholesky(a[k]))
            except np.linalg.LinAlgError:
                continue
            out[k] = np.max(np.linalg.eigvalsh(li @ (0.5 * (b[k] + b[k].T)) @ li.T))
        return out
    bs = 0.5 * (b[ok] + np.swapaxes(b[ok], 1, 2))
    out[ok] = np.max(np.linalg.eigvalsh(li @ bs @ np.swapaxes(li, 1, 2)), axis=-1)
    return out


def rates_of_terms(terms) -> np.ndarray:
    """The loop rate at each sample from ``path_rate_terms``: the largest eigenvalue of
    A^-1 B over its pairs, by one batched NumPy pass per pair; NaN where an A is not
    positive definite (as ``integrate._simulate.control_rate``)."""
    rates = [_largest_batched(a, b) for a, b in terms]
    return np.maximum.reduce(rates) if rates else np.zeros(0)  # NaN wins, as jnp.maximum


@dataclass(frozen=True)
class PathLoopRate:
    """The loop rate at the samples of ``check_path``."""

    times: np.ndarray
    """The sample times (s, the task's time)."""
    configurations: np.ndarray
    """Newton's link configuration X at each sample (q_nc projected on the domain)."""
    rates: np.ndarray
    """``loop_rate`` at each configuration (1/s; NaN where it has none)."""
    gamma1: float
    """The gains' gamma1 the rates were computed with."""


#: ``id(controller) -> (weak reference, PathLoopRate)`` of the last ``check_path``.
_RECORDS: dict[int, tuple[weakref.ref, PathLoopRate]] = {}


def record_path_rates(ctrl, times, xs, terms) -> PathLoopRate:
    """Keep, under ``ctrl`` (while it lives), the loop rates of its path check at the
    sample times ``times`` and configurations ``xs`` from ``path_rate_terms`` ``terms``."""
    rec = PathLoopRate(np.asarray(times, float), np.asarray(xs, float),
                       rates_of_terms(terms), float(ctrl.gains.gamma1))
    key = id(ctrl)
    _RECORDS[key] = (weakref.ref(ctrl, lambda _ref, k=key: _RECORDS.pop(k, None)), rec)
    return rec


def path_rates_of(controller) -> PathLoopRate | None:
    """The ``PathLoopRate`` that ``check_path`` kept for this controller (or for the one
    it wraps, ``controller.inner``), None where it was not checked. A controller changed
    after its check (``eqx.tree_at``, other gains) is another object and has none."""
    for ctrl in (controller, getattr(controller, "inner", None)):
        entry = _RECORDS.get(id(ctrl)) if ctrl is not None else None
        if entry is not None and entry[0]() is ctrl:
            return entry[1]
    return None


def worst_rate(record: PathLoopRate, until: float = math.inf):
    """(t, rate) of the sample with the largest finite rate among those at times <=
    ``until`` (the end of a run), None where there is none."""
    reach = (record.times <= until) & np.isfinite(record.rates)
    if not np.any(reach):
        return None
    k = int(np.argmax(np.where(reach, record.rates, -np.inf)))
    return float(record.times[k]), float(record.rates[k])

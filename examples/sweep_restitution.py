"""A parameter study through the sweep API: the bouncing ball for five restitution
coefficients, batched in one process, read back as a table (pandas).

A ball dropped from rest at height h0 first hits the floor at t1 = sqrt(2 h0 / g) with
speed v1 = g t1; its k-th impact comes at t1 + (2 v1 / g)(e + e^2 + ... + e^(k-1)). The
script counts the impacts each run recorded within its 1.2 s and compares them with
that law, for the coefficients whose impacts do not accumulate within the window
(e >= 0.5 here; for smaller e the bounces accumulate before 1.2 s and the ball rests).

    python examples/sweep_restitution.py [OUT]
"""

import sys
import tempfile
from pathlib import Path

from flexcontact import sweep

spec = {
    "name": "ball-restitution",
    "scenario": "bouncing-ball",
    "save_every": 1,
    "fixed": {"t_final": 1.2, "height": 1.0},
    "grid": {"e": [0.1, 0.3, 0.5, 0.7, 0.9]},
}
tmp = None if len(sys.argv) > 1 else tempfile.TemporaryDirectory()
out = Path(sys.argv[1]) if tmp is None else Path(tmp.name) / "ball"
sweep.run_sweep(spec, out, workers=0, progress=False)
table = sweep.read_results(out)
print(f"{len(table)} runs written to {out}" + (" (a temporary folder)" if tmp else ""))

g, h0, t_end = 9.81, 1.0, 1.2
t1 = (2 * h0 / g) ** 0.5
v1 = g * t1


def impacts_by_law(e):
    """Impacts within [0, t_end] by the law above; None where they accumulate there."""
    if t1 + 2 * v1 / g * e / (1 - e) <= t_end:
        return None
    t, k, step = t1, 0, 2 * v1 / g
    while t <= t_end:
        k += 1
        t += step * e**k
    return k


ok = True
for _, row in table.sort_values("e").iterrows():
    law = impacts_by_law(row["e"])
    agree = law is None or row["n_impacts"] == law
    print(f"  e = {row['e']:.1f}: status {row['status']}, impacts {row['n_impacts']}"
          f" (law: {'accumulate' if law is None else law})")
    ok &= row["status"] == "ok" and agree
print("status:", "ok" if ok else "failed")
assert ok
if tmp is not None:
    tmp.cleanup()

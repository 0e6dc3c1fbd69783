"""The README's main job, ``flexcontact run paper-8.1`` (6 rounds), as a user runs it.

    python benchmarks/cli_time.py                  # 2 cold, 5 warm and 5 served runs
    python benchmarks/cli_time.py --cold 1 --repeats 3

Every run is the console script in a new process (``python -m flexcontact run paper-8.1
--out DIR --no-progress``), timed from its start to its exit:

- **cold**: empty caches (a new ``XDG_CACHE_HOME``: no JAX compilation cache, no C
  object, no warm-start entry);
- **warm**: a new process with the caches that a cold run left (``FLEXCONTACT_SERVER=0``);
- **served**: the same command with this environment's server running
  (``flexcontact server start``), after one command that the server ran first.

Warm and served runs alternate, so that both see the same load of the machine, with a
pause of 2 s before each (the server starts the next command's figure worker after a
command). Medians
printed and written as JSON (``benchmarks/results/cli_time.json``) with every time and the
load average before and after.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

from _common import environment, median, write_json_atomic

COMMAND = ["run", "paper-8.1", "--no-progress"]


def run(env, out: str) -> float:
    """Seconds of one ``flexcontact run paper-8.1 --out OUT`` in a new process."""
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "flexcontact", *COMMAND, "--out", out],
                         env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if res.returncode != 0:
        raise SystemExit(f"the command failed ({res.returncode}):\n{res.stderr}")
    return wall


def server(env, action: str) -> str:
    res = subprocess.run([sys.executable, "-m", "flexcontact", "server", action], env=env,
                         capture_output=True, text=True)
    return res.stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cold", type=int, default=2, help="cold runs (each with new caches)")
    ap.add_argument("--repeats", type=int, default=5, help="warm and served runs each")
    ap.add_argument("--out", default="benchmarks/results/cli_time.json")
    args = ap.parse_args()
    root = tempfile.mkdtemp(prefix="fc-cli-")
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
    path = os.environ.get("PYTHONPATH")
    base = {**os.environ, "PYTHONPATH": os.path.abspath(src) + (os.pathsep + path if path else "")}
    for name in ("FLEXCONTACT_SERVER", "FLEXCONTACT_JAX_CACHE", "FLEXCONTACT_C_CACHE",
                 "FLEXCONTACT_WARM", "FLEXCONTACT_C_WARM"):
        base.pop(name, None)
    out = os.path.join(root, "out")
    load_before = os.getloadavg()
    cold = []
    for k in range(args.cold):
        env = {**base, "XDG_CACHE_HOME": os.path.join(root, f"cache{k}"),
               "XDG_RUNTIME_DIR": os.path.join(root, "rt")}
        cold.append(run(env, out))
        print(f"cold {k + 1}: {cold[-1]:.2f} s", flush=True)
    os.makedirs(os.path.join(root, "rt"), mode=0o700, exist_ok=True)
    env = {**base, "XDG_CACHE_HOME": os.path.join(root, "cache0"),
           "XDG_RUNTIME_DIR": os.path.join(root, "rt")}
    if not cold:
        run(env, out)  # the caches of the warm runs
    print(server(env, "start"), flush=True)
    try:
        first_served = run(env, out)
        print(f"served, first command: {first_served:.2f} s", flush=True)
        warm, served = [], []
        for _ in range(args.repeats):
            # a pause before each: the server starts the next command's figure worker
            # after a command, which the next run must not share the cores with
            time.sleep(2)
            warm.append(run({**env, "FLEXCONTACT_SERVER": "0"}, out))
            time.sleep(2)
            served.append(run(env, out))
            print(f"warm {warm[-1]:.2f} s, served {served[-1]:.2f} s", flush=True)
        status = server(env, "status")
    finally:
        print(server(env, "stop"), flush=True)
    result = {
        "machine": environment(), "command": "flexcontact " + " ".join(COMMAND) + " --out DIR",
        "load_average_before": load_before, "load_average_after": os.getloadavg(),
        "cold_s": cold, "warm_s": warm, "served_s": served, "served_first_s": first_served,
        "median_cold_s": median(cold) if cold else None, "median_warm_s": median(warm),
        "median_served_s": median(served), "server_status": status,
    }
    write_json_atomic(args.out, result)
    shutil.rmtree(root, ignore_errors=True)
    print(f"median: cold {result['median_cold_s']} s, warm {result['median_warm_s']:.2f} s, "
          f"served {result['median_served_s']:.2f} s; wrote {args.out}")


if __name__ == "__main__":
    main()

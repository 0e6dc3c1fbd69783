"""Where a step of the C backend goes, per function of flexcontact: its C statements (what
the compiler compiles) and, with valgrind, the instructions it executes (what a step
costs, whatever the machine's load).

    python benchmarks/step_profile.py                       # paper-8.1, 3,000 steps
    python benchmarks/step_profile.py --scenario paper-8.3 --save-every 10 --top 30

The scenario's optimised step (``fc_step`` and ``fc_step_inner``) is emitted inside
``flexcontact._scalarize.source_tags()``: every C statement carries the stack of
flexcontact's frames it was traced from. The statements are counted per innermost
function. Where ``valgrind`` is installed, the object is compiled again with ``-g``
(same flags otherwise), its ``fc_run`` is called from a small C harness for ``--steps``
steps from the scenario's initial carry, under ``valgrind --tool=cachegrind``, and the
instructions of each tagged line are summed per innermost function, per call site
(``--site`` frames) and for the C library's functions (sine and cosine). Nothing is
read from or written to the user's caches (a temporary cache folder, warm starts off).
Written to ``benchmarks/results/step_profile.json``.
"""

from __future__ import annotations

import os
import tempfile

_CACHE = tempfile.mkdtemp(prefix="fc-profile-")
os.environ["XDG_CACHE_HOME"] = _CACHE
os.environ["FLEXCONTACT_WARM"] = "0"

import argparse  # noqa: E402
import collections  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
from pathlib import Path  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import flexcontact as fc  # noqa: E402
from _common import environment, write_json_atomic  # noqa: E402
from flexcontact._scalarize import CFLAGS, compiler, source_tags  # noqa: E402
from flexcontact._scalarize._c import ffi_include_dir  # noqa: E402
from flexcontact.integrate import _cbackend, _loop  # noqa: E402

_HARNESS = r"""
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
typedef int (*run_t)(const double *, double *, int64_t, int64_t, double *, const int64_t *);
static double *load(const char *path, long *n) {
  FILE *f = fopen(path, "rb");
  if (!f) { perror(path); exit(2); }
  fseek(f, 0, SEEK_END); *n = ftell(f) / 8; rewind(f);
  double *b = malloc(*n * 8);
  if (fread(b, 8, *n, f) != (size_t) *n) exit(3);
  fclose(f);
  return b;
}
int main(int argc, char **argv) {  /* object params carry n_windows save_every n_row */
  void *h = dlopen(argv[1], RTLD_NOW);
  if (!h) { fprintf(stderr, "%s\n", dlerror()); return 1; }
  run_t run = (run_t) dlsym(h, "fc_run");
  long n_par, n_car;
  double *par = load(argv[2], &n_par), *car = load(argv[3], &n_car);
  long n_w = atol(argv[4]), every = atol(argv[5]), row = atol(argv[6]);
  double *saved = malloc(sizeof(double) * n_w * row);
  run(par, car, n_w, every, saved, NULL);  /* the rows one after the other */
  printf("%.17g\n", car[0]);
  return 0;
}
"""

_TAG = re.compile(r"/\*@(\d+)\*/")
_NO_FRAME = "(no flexcontact frame)"


def _function_body(source: str, name: str) -> str:
    return source.split(f"void {name}(", 1)[1].split("\n}\n", 1)[0]


def _label(frame) -> str:
    return f"{frame[0]}:{frame[1]}"


def _site(stack, depth: int) -> str:
    return " < ".join(f"{f[1].split('.')[-1]}:{f[2]}" for f in stack[:depth]) or _NO_FRAME


def static_counts(source: str, stacks: list, name: str) -> collections.Counter:
    """Tagged C statements of function ``name`` per innermost flexcontact function."""
    counts: collections.Counter = collections.Counter()
    for line in _function_body(source, name).splitlines():
        m = _TAG.search(line)
        if m:
            stack = stacks[int(m.group(1))]
            counts[_label(stack[0]) if stack else _NO_FRAME] += 1
    return counts


def instruction_counts(annotated: str, stacks: list, depth: int):
    """(per innermost function, per call site, per C function) from cg_annotate's text."""
    by_fn: collections.Counter = collections.Counter()
    by_site: collections.Counter = collections.Counter()
    c_fns: collections.Counter = collections.Counter()
    section = None
    for line in annotated.splitlines():
        if line.startswith("Ir") and "file:function" in line:
            section = "functions"
            continue
        if line.startswith("-- Auto-annotated source"):
            section = "source"
            continue
        m = re.match(r"\s*([\d,]+)\s+(.*)$", line)
        if not m:
            continue
        n = int(m.group(1).replace(",", ""))
        if section == "functions" and ":" in m.group(2):
            c_fns[m.group(2).split(":")[-1].strip()] += n
        elif section == "source":
            tag = _TAG.search(m.group(2))
            if tag:
                stack = stacks[int(tag.group(1))]
                by_fn[_label(stack[0]) if stack else _NO_FRAME] += n
                by_site[_site(stack, depth)] += n
    return by_fn, by_site, c_fns


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper-8.1")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--save-every", type=int, default=1)
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--site", type=int, default=4, help="frames shown per call site")
    ap.add_argument("--out", default="benchmarks/results/step_profile.json")
    args = ap.parse_args()
    if compiler() is None:
        raise SystemExit("no C compiler found (CC, cc, gcc or clang)")
    if args.steps % args.save_every:
        raise SystemExit(f"--steps ({args.steps}) must be a multiple of --save-every "
                         f"({args.save_every})")
    sc = fc.scenarios.load(args.scenario)
    system, stepper, ctrl = sc.system, sc.stepper, sc.controller
    t0 = jnp.asarray(0.0)
    k_end = jnp.asarray(args.steps, jnp.int64)
    carry = _loop._init_jit(system, stepper, ctrl, t0, jnp.asarray(sc.q0), jnp.asarray(sc.v0))
    with source_tags() as stacks:
        runner = _cbackend.chunk_runner(system, stepper, ctrl, t0, carry, k_end, quick=False)
    source = runner.source
    res = {"machine": environment(), "scenario": args.scenario, "steps": args.steps,
           "save_every": args.save_every, "cflags": list(CFLAGS)}
    print(f"{args.scenario}: emitted step {source.count(chr(10))} lines")
    for name in ("fc_step", "fc_step_inner"):
        if f"void {name}(" not in source:
            continue
        counts = static_counts(source, stacks, name)
        res[f"{name}_statements"] = dict(counts.most_common())
        print(f"\n{name}: {sum(counts.values())} tagged statements, by innermost function")
        for label, n in counts.most_common(args.top):
            print(f"  {n:7d}  {label}")
    valgrind = shutil.which("valgrind")
    if valgrind is None or shutil.which("cg_annotate") is None:
        print("\nvalgrind (cachegrind) not found: no instruction counts")
        write_json_atomic(args.out, res)
        return
    work = Path(_CACHE)
    (work / "step.c").write_text(source)
    (work / "harness.c").write_text(_HARNESS)
    include = ffi_include_dir()
    cc = compiler()
    subprocess.run([cc, "-g", *CFLAGS, *(["-I", include] if include else []),
                    "-o", str(work / "step.so"), str(work / "step.c"), "-lm"], check=True)
    subprocess.run([cc, "-O1", "-o", str(work / "harness"), str(work / "harness.c"), "-ldl"],
                   check=True)
    params = runner.parameters_of(system, stepper, ctrl, t0, k_end)
    np.asarray(params, np.float64).tofile(work / "par.bin")
    runner.carry_buffer(carry).astype(np.float64).tofile(work / "car.bin")
    n_windows = args.steps // args.save_every
    out_file = work / "cg.out"
    subprocess.run([valgrind, "--tool=cachegrind", "--cache-sim=no",
                    f"--cachegrind-out-file={out_file}", str(work / "harness"),
                    str(work / "step.so"), str(work / "par.bin"), str(work / "car.bin"),
                    str(n_windows), str(args.save_every), str(runner._row)],
                   check=True, capture_output=True)
    annotated = subprocess.run(["cg_annotate", "--auto=yes", "--show-percs=no", str(out_file)],
                               check=True, capture_output=True, text=True).stdout
    by_fn, by_site, c_fns = instruction_counts(annotated, stacks, args.site)
    total = sum(c_fns.values())
    per_step = {k: v / args.steps for k, v in c_fns.most_common()}
    res["instructions_per_step"] = total / args.steps
    res["c_functions_per_step"] = per_step
    res["flexcontact_functions_per_step"] = {k: v / args.steps for k, v in by_fn.most_common()}
    res["call_sites_per_step"] = {k: v / args.steps for k, v in by_site.most_common(100)}
    print(f"\ninstructions: {total / args.steps:,.0f} per step ({args.steps} steps, "
          f"save_every={args.save_every}), by C function")
    for label, n in list(per_step.items())[: min(args.top, 10)]:
        print(f"  {n:9,.0f}  {label}")
    print("\nby innermost flexcontact function (the step's own code)")
    for label, n in by_fn.most_common(args.top):
        print(f"  {n / args.steps:9,.0f}  {label}")
    print(f"\nby call site ({args.site} frames, innermost first)")
    for label, n in by_site.most_common(args.top):
        print(f"  {n / args.steps:9,.0f}  {label}")
    write_json_atomic(args.out, res)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()

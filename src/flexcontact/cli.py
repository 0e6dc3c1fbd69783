"""Command line: ``flexcontact run | reproduce | sweep | plot-sweep``.

Benchmarks are the scripts in ``benchmarks/``, not a command. ``reproduce`` and ``sweep``
are imported by their commands (they bring Matplotlib and Dask, which ``run`` does not
need in its own process: its figures are drawn by a worker, ``flexcontact._drawing``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import rich
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import _drawing, _server, scenarios
from ._checks import ConfigError, check_output_dir, check_output_file
from .analysis import summary_lines
from .compilation_cache import enable
from .workflow import run_scenario

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Simulate and control flexible-joint systems with impacts.")
"""The Typer application of the ``flexcontact`` command (``app()`` runs it on sys.argv)."""
# Messages are never wrapped or reflowed (users grep and paste them, paths included); no
# emoji codes either (a path may hold ":name:").
console = Console(soft_wrap=True, emoji=False)
"""Rich console of the commands' results (stdout)."""
err_console = Console(stderr=True, soft_wrap=True, emoji=False)
"""Rich console of warnings and progress (stderr)."""


def new_consoles() -> None:
    """New ``console``, ``err_console`` and Rich's own console (that of the progress bars),
    which find the terminal (its width, its colours) anew: the resident server
    (``flexcontact._server_process``) calls this for each command, which runs on its
    client's streams."""
    global console, err_console
    console = Console(soft_wrap=True, emoji=False)
    err_console = Console(stderr=True, soft_wrap=True, emoji=False)
    rich.reconfigure()


@app.callback()
def _main() -> None:
    """flexcontact: simulation and passivity-based switching control with impacts.

    Compiled programs are kept in ~/.cache/flexcontact/jax between commands
    (FLEXCONTACT_JAX_CACHE=DIR picks another folder, =none turns the cache off).
    """
    try:
        enable()
    except ConfigError as exc:
        _fail(str(exc))


def _fail(message: str) -> None:
    """Print ``error: MESSAGE`` to stderr as plain text (no markup, no wrapping); exit 2."""
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise typer.Exit(code=2)


def _path(path) -> str:
    return escape(str(path))


@app.command()
def run(
    scenario: str = typer.Argument(None, help="scenario name (see --list)"),
    out: str = typer.Option(None, "--out", help="output folder"),
    set_: list[str] = typer.Option([], "--set", help="override a parameter: key=value"),
    list_: bool = typer.Option(False, "--list", help="list the scenarios and exit"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
    refine: int = typer.Option(2, "--refine", help="closed loops: run again at h/N to measure "
                               "the discretization floor of Proposition 2's (b) (0: no)"),
):
    """Run SCENARIO and write OUT/trajectory.h5 and OUT/summary.json."""
    if list_:
        _list_scenarios()
        return
    if scenario is None:
        _fail("give a scenario name (flexcontact run --list shows them)")
    if out is None:
        _fail("give an output folder with --out DIR")
    _drawing.prestart()  # the figure worker imports Matplotlib while the scenario loads
    try:
        overrides = scenarios.parse_set_options(set_)
        sc = scenarios.load(scenario, **overrides)
        out = check_output_dir("--out", out)  # before anything is simulated
    except ConfigError as exc:
        _fail(str(exc))
    try:
        result = run_scenario(sc, out, progress=progress, refine=refine)
    except ConfigError as exc:
        _fail(str(exc))
    summary = result.summary
    for line in summary_lines(summary):
        print(line, flush=True)
    figures = [Path(p).name for k, p in result.files.items() if k not in ("trajectory",
                                                                         "summary")]
    console.print(f"[green]wrote[/] {_path(out / 'trajectory.h5')}, "
                  f"{_path(out / 'summary.json')}"
                  + (f" and the figures {', '.join(figures)}" if figures else ""))
    if summary.get("status") != "ok":
        err_console.print(f"[yellow]run status:[/] {summary.get('status')}")
        raise typer.Exit(code=1)


@app.command()
def reproduce(
    out: str = typer.Option(None, "--out", help="output folder"),
    only: list[str] = typer.Option([], "--only", help="study id (8.1 ... 8.5); repeatable"),
    quick: bool = typer.Option(False, "--quick", help="shortened runs (marked as quick)"),
    redraw: Path = typer.Option(None, "--redraw",
                                help="redraw figures, tables, claims and HTML from DIR/data"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show progress bars"),
):
    """Run the studies of Section 8; write figures, tables, claims.json, data and report.html."""
    from . import reproduce as rp
    if redraw is None and out is None:
        _fail("give an output folder with --out DIR (or --redraw DIR)")
    try:
        ids = rp.check_ids(only)
        if redraw is not None:
            if out is not None and Path(out) != Path(redraw):
                _fail("--redraw DIR writes into DIR; drop --out or give the same folder")
            manifest = rp.redraw(redraw, only or None)
            target = Path(redraw)
        else:
            target = check_output_dir("--out", out)
            manifest = rp.reproduce(target, ids, quick=quick, progress=progress)
    except ConfigError as exc:
        _fail(str(exc))
    v = manifest["verdicts"]
    console.print(f"[green]wrote[/] {_path(target / 'report.html')}: {v['reproduced']} "
                  f"reproduced, {v['differs']} differ, {v['not-run']} not run"
                  + (" (quick)" if manifest.get("quick") else ""))


@app.command()
def server(
    action: str = typer.Argument(..., help="start, stop or status"),
    idle: float = typer.Option(None, "--idle", help="start: seconds without a command after "
                                                    "which the server ends (default 900)"),
):
    """A resident process that runs `flexcontact run` commands of this environment at once.

    A later `flexcontact run` in the same environment is run by the server (no imports).

    Same environment: the same flexcontact, Python and environment variables.

    The server ends after --idle seconds without a command. See docs/performance.md.
    """
    if action not in ("start", "stop", "status"):
        _fail(f"server: unknown action {action!r}; allowed: start, stop, status")
    if idle is not None and (action != "start" or not idle > 0):
        _fail(f"--idle must be a positive number of seconds, for start; got {idle!r} "
              f"for {action}")
    if action == "start":
        try:
            answer = _server.start(_server.IDLE_S if idle is None else idle)
        except (RuntimeError, OSError) as exc:
            _fail(str(exc))
        verb = "already running" if answer.get("already") else "started"
        console.print(f"flexcontact server {verb}: pid {answer['pid']}, idle limit "
                      f"{answer['idle_s']:g} s, socket {_path(answer['socket'])}")
        return
    answer = _server.stop() if action == "stop" else _server.status()
    if answer is None:
        console.print("no flexcontact server runs in this environment")
        if action == "status":
            raise typer.Exit(code=1)
        return
    what = "stopping" if action == "stop" or answer.get("stopping") else \
        ("busy" if answer["busy"] else "idle")
    console.print(f"flexcontact server pid {answer['pid']}: {what}, {answer['served']} "
                  f"command(s) served, idle limit {answer['idle_s']:g} s, socket "
                  f"{_path(answer['socket'])}")


def _list_scenarios() -> None:
    table = Table(title="scenarios")
    table.add_column("name", style="bold")
    table.add_column("description")
    table.add_column("parameters (defaults)")
    for name in scenarios.names():
        sp = scenarios.spec(name)
        params = ", ".join(f"{k}={json.dumps(v)}" for k, v in sp.defaults.items())
        table.add_row(name, sp.description, params)
    console.print(table, soft_wrap=False)


@app.command()
def sweep(
    spec: Path = typer.Argument(None, help="sweep spec (TOML); see docs/sweeps.md"),
    out: str = typer.Option(None, "--out", help="results folder"),
    example: str = typer.Option(None, "--example", help="a shipped spec instead of SPEC "
                                                        "(table2, table3, ...)"),
    scheduler: str = typer.Option(None, "--scheduler",
                                  help="address of a running dask scheduler (default: a local "
                                       "cluster)"),
    workers: int = typer.Option(2, "--workers",
                                help="local cluster worker processes (0: in this process)"),
    resume: bool = typer.Option(False, "--resume", help="skip the runs already in --out"),
    yes: bool = typer.Option(False, "--yes", help="allow more than 10,000 runs"),
    dry_run: bool = typer.Option(False, "--dry-run", help="validate and show the plan only"),
    jax_cache: str = typer.Option(None, "--jax-cache",
                                  help="JAX compilation cache of the workers (default "
                                       "~/.cache/flexcontact/jax; 'none' disables it)"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
    list_examples: bool = typer.Option(False, "--list-examples", help="list the shipped specs"),
):
    """Run the parameter sweep SPEC: every run batched with vmap, chunks spread over Dask."""
    from . import sweep as sw
    if list_examples:
        for name in sw.examples():
            console.print(f"{name}: {sw.load_spec(f'example:{name}').description}")
        return
    if (spec is None) == (example is None):
        _fail("give a spec file or --example NAME (one of them)")
    try:
        source = f"example:{example}" if example is not None else spec
        parsed = sw.load_spec(source)
        if dry_run:
            runs = sw.expand(parsed, max_runs=None if yes else sw.MAX_RUNS)
            sw.validate_builds(parsed, runs)
            chunks = sw.make_chunks(parsed, runs, max(1, workers))
            console.print(f"{parsed.name}: {len(runs)} runs in {len(chunks)} chunk(s) "
                          f"(batch sizes {sorted({c.batch_size for c in chunks})}); "
                          f"varied: {', '.join(parsed.varied_names) or 'nothing'}")
            return
        if out is None:
            _fail("give an output folder with --out DIR")
        summary = sw.run_sweep(parsed, out, scheduler=scheduler, workers=workers, resume=resume,
                               yes=yes, progress=progress, cache_dir=jax_cache,
                               console=err_console)
    except ConfigError as exc:
        _fail(str(exc))
    console.print(f"[green]wrote[/] {_path(out)} ({summary['n_runs']} runs, "
                  f"{summary['n_run']} run now, {summary['n_missing']} missing, "
                  f"{summary['wall_s']:.1f} s)")
    if summary["n_missing"]:
        err_console.print(f"[yellow]{summary['n_missing']} run(s) missing[/]; "
                          f"rerun with --resume to complete the sweep")
        raise typer.Exit(code=1)


@app.command("plot-sweep")
def plot_sweep(
    out: Path = typer.Argument(..., help="results folder of a sweep"),
    x: str = typer.Option(..., "--x", help="parameter (or metric) on the x axis"),
    y: str = typer.Option(..., "--y", help="metric on the y axis; name[i] picks element i of a "
                                           "list column, e.g. tr_H[2]"),
    by: str = typer.Option(None, "--by", help="one line per value of this column"),
    png: str = typer.Option(None, "--png", help="output file (default OUT/plot-Y-vs-X.png)"),
    logx: bool = typer.Option(False, "--logx"),
    logy: bool = typer.Option(False, "--logy"),
):
    """Plot a metric of a sweep against a parameter (PNG, written atomically)."""
    from . import sweep as sw
    try:
        if png is not None:
            png = check_output_file("--png", png)
        path = sw.plot_sweep(out, x, y, by=by, path=png, logx=logx, logy=logy)
    except ConfigError as exc:
        _fail(str(exc))
    console.print(f"[green]wrote[/] {_path(path)}")


def main() -> None:  # pragma: no cover - entry point
    """Entry point of the ``flexcontact`` console script (``flexcontact --help``)."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()

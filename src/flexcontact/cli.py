"""Command line: ``flexcontact run | reproduce | sweep | bench``."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Simulate and control flexible-joint systems with impacts.")
console = Console()
err_console = Console(stderr=True)


@app.callback()
def _main() -> None:
    """flexcontact: simulation and passivity-based switching control with impacts."""


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(code=2)


@app.command()
def run(
    scenario: str = typer.Argument(None, help="scenario name (see --list)"),
    out: Path = typer.Option(None, "--out", help="output folder"),
    set_: list[str] = typer.Option([], "--set", help="override a parameter: key=value"),
    list_: bool = typer.Option(False, "--list", help="list the scenarios and exit"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
):
    """Run SCENARIO and write OUT/trajectory.h5 and OUT/summary.json."""
    from . import scenarios
    from ._checks import ConfigError

    if list_:
        _list_scenarios()
        return
    if scenario is None:
        _fail("give a scenario name (flexcontact run --list shows them)")
    if out is None:
        _fail("give an output folder with --out DIR")
    try:
        overrides = scenarios.parse_set_options(set_)
        sc = scenarios.load(scenario, **overrides)
    except ConfigError as exc:
        _fail(str(exc))
    runner = getattr(scenarios.spec(scenario).builder, "runner", None)
    try:
        if runner is not None:
            summary = runner(sc, out, progress=progress)
        else:
            summary = _run_plain(sc, out, progress)
    except ConfigError as exc:
        _fail(str(exc))
    console.print(f"[green]wrote[/] {out / 'trajectory.h5'} and {out / 'summary.json'}")
    if summary.get("status") != "ok":
        err_console.print(f"[yellow]run status:[/] {summary.get('status')}")
        raise typer.Exit(code=1)


def _run_plain(sc, out: Path, progress: bool) -> dict:
    from . import io
    from .analysis import basic_summary
    from .integrate import simulate

    t_start = time.perf_counter()
    traj = simulate(sc, progress=progress)
    wall = time.perf_counter() - t_start
    summary = basic_summary(traj, sc)
    summary["wall_time_s"] = wall
    out.mkdir(parents=True, exist_ok=True)
    traj.save(out / "trajectory.h5")
    io.write_json(out / "summary.json", summary)
    return summary


def _list_scenarios() -> None:
    from . import scenarios

    table = Table(title="scenarios")
    table.add_column("name", style="bold")
    table.add_column("description")
    table.add_column("parameters (defaults)")
    for name in scenarios.names():
        sp = scenarios.spec(name)
        params = ", ".join(f"{k}={json.dumps(v)}" for k, v in sp.defaults.items())
        table.add_row(name, sp.description, params)
    console.print(table)


def main() -> None:  # pragma: no cover - entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()

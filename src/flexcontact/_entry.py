"""The ``flexcontact`` console script (and ``python -m flexcontact``): a ``run`` goes to the
resident server of this environment where one runs (``flexcontact._server``), every
other command, and a ``run`` without a server, to ``flexcontact.cli`` in this process.
Imports neither JAX nor Typer before it knows which."""

from __future__ import annotations

import sys

from ._server import run_in_server


def main() -> None:
    """Run ``flexcontact`` with ``sys.argv``."""
    argv = sys.argv[1:]
    if argv[:1] == ["run"]:
        code = run_in_server(argv)
        if code is not None:
            sys.exit(code)
    from .cli import main as cli_main  # JAX and Typer: only where the command runs here

    cli_main()

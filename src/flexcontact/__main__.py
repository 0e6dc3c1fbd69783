"""``python -m flexcontact``: the ``flexcontact`` console script (``flexcontact._server.main``:
a ``run`` goes to this environment's server where one runs)."""

from ._server import main

main()

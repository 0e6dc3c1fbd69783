"""Turn on 64-bit floats before any JAX array exists.

Contact histories (which constraint is active at which step) change with
float32 round-off, so every computation in the package runs in float64.

Importing ``flexcontact`` does not import JAX (the figure worker and the command line
start without it): where JAX is not imported yet, ``JAX_ENABLE_X64=1`` is set for it to
read when it is; where it is, its flag is set.
"""

import os
import sys

ENVIRON = dict(os.environ)
"""The environment as this process found it, before flexcontact (here) or JAX (at its
import) set variables of their own: what chooses the resident server
(``flexcontact._server.environment_key``)."""


def _enable() -> None:
    jax = sys.modules.get("jax")
    if jax is None:
        os.environ["JAX_ENABLE_X64"] = "1"
    else:
        jax.config.update("jax_enable_x64", True)


_enable()

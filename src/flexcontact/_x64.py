"""Turn on 64-bit floats before any JAX array exists.

Contact histories (which constraint is active at which step) change with
float32 round-off, so every computation in the package runs in float64.
"""

import jax

jax.config.update("jax_enable_x64", True)

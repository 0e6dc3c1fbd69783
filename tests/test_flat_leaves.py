"""The array leaves of a run's parameters as the C programs take them
(``_scalarize._c.array_leaves``, ``as_float64``; ``integrate._cbackend.flat_leaves``):
the same leaves and values as Equinox's filter and NumPy's conversion give, the
conversions of JAX arrays kept, those of NumPy arrays (which can change in place) not."""

import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact._scalarize._c import array_leaves, as_float64
from flexcontact.integrate._cbackend import flat_leaves


class _Part(eqx.Module):
    a: jax.Array
    b: np.ndarray
    scale: float
    name: str = eqx.field(static=True)


def _tree():
    part = _Part(jnp.arange(3.0), np.array([[1, 2], [3, 4]]), 0.5, "p")
    return (part, None, [jnp.asarray(True), 7, jnp.asarray(2, jnp.int32)], {"f": np.sin})


def test_array_leaves_are_those_of_equinox_filter():
    tree = _tree()
    expected = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    got = array_leaves(tree)
    assert len(got) == len(expected) == 4
    assert all(g is e for g, e in zip(got, expected, strict=True))


def test_as_float64_gives_numpys_values_for_every_dtype():
    for x in (jnp.arange(6.0).reshape(2, 3), jnp.asarray([True, False]),
              jnp.asarray([-3, 5], jnp.int32), jnp.asarray(2.5), np.array([[1, 2]]),
              np.float64(4.0)):
        got = as_float64(x)
        np.testing.assert_array_equal(got, np.asarray(x, np.float64).reshape(-1))
        assert got.dtype == np.float64 and got.ndim == 1


def test_a_numpy_array_changed_in_place_gives_its_new_values():
    x = np.array([1.0, 2.0])
    assert as_float64(x).tolist() == [1.0, 2.0]
    x[0] = 10.0
    assert as_float64(x).tolist() == [10.0, 2.0]
    tree = (x, jnp.asarray([3.0]))
    x[1] = -1.0
    assert flat_leaves(tree).tolist() == [10.0, -1.0, 3.0]


def test_a_jax_arrays_conversion_is_kept_read_only_and_not_served_once_deleted():
    x = jnp.asarray([1.0, 2.0, 3.0])
    first = as_float64(x)
    assert as_float64(x) is first  # kept
    assert not first.flags.writeable
    with pytest.raises(ValueError):
        first[0] = 5.0
    y = jnp.asarray([1.0, 2.0, 3.0])  # equal values, another array: its own entry
    assert as_float64(y) is not first
    x.delete()
    with pytest.raises(RuntimeError):  # as np.asarray of a deleted array
        as_float64(x)


def test_flat_leaves_of_a_scenario_are_its_array_leaves_in_order():
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    tree = (sc.system, sc.stepper, sc.controller, jnp.asarray(0.0), jnp.asarray(10))
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    expected = np.concatenate([np.asarray(x, np.float64).reshape(-1) for x in leaves])
    for _ in range(2):  # converted, then from what was kept
        got = flat_leaves(tree)
        np.testing.assert_array_equal(got, expected)
        assert got.flags.c_contiguous and got.flags.writeable


def test_importing_the_c_backend_starts_no_jax_backend():
    """The modules of the C backend create no array when imported: a setting that must
    come before JAX's backend starts (the number of CPU devices) can still be made."""
    code = ("import jax, flexcontact as fc\n"
            "import flexcontact.integrate._cbackend, flexcontact._cprogram\n"
            "fc.simulate\n"
            "jax.config.update('jax_num_cpu_devices', 3)\n"
            "print(len(jax.devices()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "3"

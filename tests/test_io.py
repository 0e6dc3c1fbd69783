"""flexcontact.io: exact HDF5 round trips of a Trajectory, the file attributes, JSON
conversion, and atomic writes (an interrupted write leaves nothing that looks complete).

The trajectories are written by hand (random values, edge-case floats, every dtype the
fields have), so the reference of each comparison is the object that was saved. The
permissions of trajectory.h5 and summary.json under several umasks are covered in
``test_outputs.py``.
"""

import json
import os
import stat

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact import io
from flexcontact.integrate import Trajectory

ARRAYS = ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active", "kinetic_energy",
          "newton_iterations", "status", "u")


def _synthetic(n1=17, m=2, ndof=4, seed=0, records=True):
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n1, ndof))
    q[0, :4] = [-0.0, 5e-324, 1.7976931348623157e308, -2.2250738585072014e-308][:ndof]
    fields = {
        "t": np.arange(n1) * 0.001,
        "q": q,
        "v": rng.standard_normal((n1, ndof)) * 1e-12,
        "impulses": np.abs(rng.standard_normal((n1, m))),
        "gaps": rng.standard_normal((n1, m)),
        "normal_velocity": rng.standard_normal((n1, m)),
        "active": rng.random((n1, m)) < 0.5,
        "kinetic_energy": np.r_[rng.random(n1 - 2), np.nan, np.inf],
        "newton_iterations": rng.integers(0, 50, n1).astype(np.int64),
        "status": rng.integers(0, 5, n1).astype(np.int32),
        "u": rng.standard_normal((n1, 2)),
    }
    recs = {}
    if records:
        recs = {"V": rng.random(n1), "mode": rng.integers(0, 5, n1).astype(np.int32),
                "B": rng.random((n1, m)) < 0.3, "q_d": rng.standard_normal((n1, 3)),
                "lu": rng.standard_normal((n1, 2, 3))}
    meta = {"scenario": "synthetic", "params": {"e": 0.5, "rounds": 3, "rigid": False,
                                                "X0": [1.5, -0.9], "law": "cbrt_V"},
            "constraints": ["floor y >= 0", "wall x <= 0.7"][:m], "note": "θ ≥ 0, ünïcode",
            "backend": None}
    return Trajectory(**fields, records=recs, h=0.001, save_every=3, meta=meta)


def _assert_same(a, b):
    for name in ARRAYS:
        x, y = np.asarray(getattr(a, name)), getattr(b, name)
        assert isinstance(y, np.ndarray), name
        assert y.dtype == x.dtype and y.shape == x.shape, (name, y.dtype, x.dtype)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name
        if x.dtype.kind == "f":  # the sign of zero survives too
            assert np.array_equal(np.signbit(x), np.signbit(y)), name
    assert sorted(b.records) == sorted(a.records)
    for name, x in a.records.items():
        x, y = np.asarray(x), b.records[name]
        assert y.dtype == x.dtype and y.shape == x.shape and np.array_equal(x, y), name
    assert b.h == a.h and b.save_every == a.save_every
    assert b.meta == a.meta


def test_round_trip_is_exact(tmp_path):
    traj = _synthetic()
    path = tmp_path / "trajectory.h5"
    io.save_trajectory(traj, path)
    back = io.load_trajectory(path)
    _assert_same(traj, back)
    assert back.n_steps == traj.n_steps == 16 * 3
    # and again: a loaded trajectory saves to the same content
    io.save_trajectory(back, tmp_path / "again.h5")
    _assert_same(traj, io.load_trajectory(tmp_path / "again.h5"))


def test_round_trip_of_jax_arrays_and_of_a_run_without_constraints(tmp_path):
    base = _synthetic(m=0, records=False)
    as_jax = Trajectory(**{k: jnp.asarray(getattr(base, k)) for k in ARRAYS}, records={},
                        h=base.h, save_every=base.save_every, meta=base.meta)
    as_jax.save(tmp_path / "t.h5")  # Trajectory.save is save_trajectory
    back = io.load_trajectory(tmp_path / "t.h5")
    _assert_same(base, back)
    assert back.gaps.shape == (17, 0) and back.records == {}


def test_round_trip_of_a_batched_trajectory(tmp_path):
    """A batched trajectory (simulate_batch) saves with its batch axis and its members'
    run contexts, and loads back batched: every member as it was."""
    scs = [fc.scenarios.load("bouncing-ball", e=e) for e in (0.3, 0.8)]
    systems = fc.integrate.stack_trees([s.system for s in scs])
    q0 = np.stack([s.q0 for s in scs])
    v0 = np.stack([s.v0 for s in scs])
    traj = fc.integrate.simulate_batch(systems, q0, v0, stepper=scs[0].stepper, n_steps=400,
                                       save_every=4, meta=[s.meta() for s in scs])
    io.save_trajectory(traj, tmp_path / "batch.h5")
    back = io.load_trajectory(tmp_path / "batch.h5")
    assert back.batch_size == 2 and back.q.shape == (2, 101, 2) and back.n_steps == 400
    assert io.read_attrs(tmp_path / "batch.h5")["meta"]["members"][1]["params"]["e"] == 0.8
    for i in range(2):
        _assert_same(traj[i], back[i])


# NumPy scalars in the static meta: Equinox warns, the file stores plain JSON values
@pytest.mark.filterwarnings("ignore:A JAX array is being set as static")
def test_meta_values_are_stored_as_json(tmp_path):
    traj = _synthetic()
    traj = Trajectory(**{k: getattr(traj, k) for k in ARRAYS}, records={}, h=traj.h,
                      meta={"x": np.float64(0.25), "n": np.int32(7), "bad": float("nan"),
                            "pair": (1, 2), "nested": {"inf": float("inf")}})
    path = tmp_path / "t.h5"
    traj.save(path)
    assert io.load_trajectory(path).meta == {"x": 0.25, "n": 7, "bad": None, "pair": [1, 2],
                                             "nested": {"inf": None}}


def test_file_attributes(tmp_path):
    path = tmp_path / "t.h5"
    io.save_trajectory(_synthetic(), path,
                       attrs={"run": {"seed": np.int64(3), "values": np.arange(3)},
                              "label": "first"})
    attrs = io.read_attrs(path)
    assert attrs["format"] == io.FORMAT == "flexcontact-trajectory"
    assert attrs["format_version"] == io.FORMAT_VERSION == 1
    assert attrs["flexcontact_version"] == fc.__version__
    assert attrs["h"] == 0.001 and attrs["save_every"] == 3
    assert attrs["meta"]["params"]["X0"] == [1.5, -0.9]
    assert attrs["run"] == {"seed": 3, "values": [0, 1, 2]} and attrs["label"] == "first"
    # the layout the docstring gives, read with h5py directly
    with h5py.File(path, "r") as f:
        assert sorted(f) == sorted((*ARRAYS, "records"))
        assert sorted(f["records"]) == ["B", "V", "lu", "mode", "q_d"]
        assert f["q"].compression == "gzip"
        assert json.loads(f.attrs["run"]) == {"seed": 3, "values": [0, 1, 2]}


def test_load_refuses_other_hdf5_files(tmp_path):
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["t"] = np.arange(3.0)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something-else"
    for path in (plain, other):
        with pytest.raises(ValueError, match="not a flexcontact trajectory file") as info:
            io.load_trajectory(path)
        assert path.name in str(info.value)


# --------------------------------------------------------------------- atomic writes


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_nothing_under_the_final_name_while_writing(tmp_path, monkeypatch):
    """Every dataset is written into a hidden temporary; the final name appears at the end."""
    path = tmp_path / "trajectory.h5"
    seen = []
    original = h5py.Group.create_dataset

    def spy(self, name, *args, **kwargs):
        seen.append((path.exists(), _listing(tmp_path)))
        return original(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", spy)
    io.save_trajectory(_synthetic(), path)
    assert len(seen) == len(ARRAYS) + 5
    for exists, names in seen:
        assert not exists
        assert len(names) == 1 and names[0].startswith(".trajectory.h5.")
        assert names[0].endswith(".h5.tmp")
    assert _listing(tmp_path) == ["trajectory.h5"]


def test_a_failed_trajectory_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "trajectory.h5"
    io.save_trajectory(_synthetic(seed=1), path)
    before = path.read_bytes()
    bad = _synthetic(seed=2)
    # h5py cannot store an object array: the write fails after the main arrays
    bad.records["broken"] = np.array([object()] * 17, dtype=object)
    with pytest.raises(TypeError):
        io.save_trajectory(bad, path)
    assert path.read_bytes() == before
    assert _listing(tmp_path) == ["trajectory.h5"]
    # and with no previous file, a failed write leaves nothing at all
    with pytest.raises(TypeError):
        io.save_trajectory(bad, tmp_path / "new.h5")
    assert _listing(tmp_path) == ["trajectory.h5"]


def test_a_failed_json_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "summary.json"
    io.write_json(path, {"status": "ok"})
    before = path.read_bytes()
    with pytest.raises(TypeError):
        io.write_json(path, {"status": "half", "bad": {1, 2}})  # a set is not JSON
    assert path.read_bytes() == before
    assert _listing(tmp_path) == ["summary.json"]


def test_an_interrupt_inside_atomic_path_removes_the_temporary(tmp_path):
    target = tmp_path / "sub" / "x.bin"  # the folder is created
    with pytest.raises(KeyboardInterrupt):
        with io.atomic_path(target, ".bin") as tmp:
            assert tmp.parent == target.parent and tmp.exists()
            tmp.write_bytes(b"partial")
            raise KeyboardInterrupt
    assert _listing(target.parent) == []


def test_exclusive_write(tmp_path):
    path = tmp_path / "manifest.json"
    io.write_json(path, {"a": 1}, exclusive=True)
    assert json.loads(path.read_text()) == {"a": 1}
    with pytest.raises(FileExistsError):
        io.write_json(path, {"a": 2}, exclusive=True)
    assert json.loads(path.read_text()) == {"a": 1}
    assert _listing(tmp_path) == ["manifest.json"]


def test_exclusive_write_respects_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        io.write_json(tmp_path / "x.json", {}, exclusive=True)
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "x.json").st_mode) == 0o640


# --------------------------------------------------------------------- JSON


def test_write_json_converts_numpy_and_non_finite_values(tmp_path):
    path = tmp_path / "s.json"
    io.write_json(path, {
        "f": np.float32(0.5), "i": np.int64(-4), "b": np.bool_(True), "nan": float("nan"),
        "inf": np.float64(-np.inf), "arr": np.array([[1.0, np.nan], [3.0, 4.0]]),
        "jax": jnp.arange(3), "tuple": (1, (2, 3)), 5: "int key", "none": None,
    })
    text = path.read_text()
    assert text.endswith("}\n") and '\n  "f": 0.5' in text  # indented by 2
    assert json.loads(text) == {
        "f": 0.5, "i": -4, "b": True, "nan": None, "inf": None,
        "arr": [[1.0, None], [3.0, 4.0]], "jax": [0, 1, 2], "tuple": [1, [2, 3]],
        "5": "int key", "none": None,
    }

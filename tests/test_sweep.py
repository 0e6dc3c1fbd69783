"""Sweeps: spec expansion, validation before running, a real Dask cluster, real Parquet files,
and the sweep surviving a killed driver (resume) and a killed worker.

Runtime: the closed-loop test compiles paper-8.1 once (~35 s on two cores); everything
else uses the bouncing ball (a couple of seconds to compile per process).
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

import flexcontact as fc
from flexcontact import sweep as sw
from flexcontact.analysis import basic_summary, transitions

BALL = {"scenario": "bouncing-ball", "fixed": {"t_final": 0.5},
        "grid": {"e": {"start": 0.0, "stop": 0.9, "num": 4}, "height": [1.0, 2.0]}}


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "flexcontact.cli", *args], capture_output=True,
                          text=True, timeout=300, **kw)


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    """A compilation cache shared by the worker processes of this module."""
    return str(tmp_path_factory.mktemp("jax-cache"))


# ------------------------------------------------------------------ spec expansion


def test_grid_zip_ranges_expand_in_order_with_stable_ids():
    spec = sw.parse_spec({
        "scenario": "bouncing-ball",
        "fixed": {"t_final": 0.5},
        "grid": {"e": {"start": 0.0, "stop": 0.5, "num": 3},
                 "height": {"start": 1, "stop": 2, "step": 0.5}},
        "zip": {"g": [9.81, 1.62], "mass": [1.0, 2.0]},
    })
    runs = sw.expand(spec)
    assert sw.count_runs(spec) == len(runs) == 3 * 3 * 2
    assert [r.varied["e"] for r in runs[:6]] == [0.0] * 6
    assert sorted({r.varied["e"] for r in runs}) == [0.0, 0.25, 0.5]
    assert sorted({r.varied["height"] for r in runs}) == [1.0, 1.5, 2.0]
    assert {(r.varied["g"], r.varied["mass"]) for r in runs} == {(9.81, 1.0), (1.62, 2.0)}
    assert all(r.params["t_final"] == 0.5 and r.params["h"] == 1e-3 for r in runs)
    assert len({r.run_id for r in runs}) == len(runs)
    # the same parameters give the same ids, whatever the order of the spec's tables
    again = sw.expand(sw.parse_spec({
        "scenario": "bouncing-ball", "zip": {"mass": [1.0, 2.0], "g": [9.81, 1.62]},
        "grid": {"height": [1.0, 1.5, 2.0], "e": [0.0, 0.25, 0.5]}, "fixed": {"t_final": 0.5}}))
    assert {r.run_id for r in again} == {r.run_id for r in runs}
    # an integer step range stays integer; settings that change results change the ids
    assert sw.parse_spec({"scenario": "paper-8.1",
                          "grid": {"rounds": {"start": 1, "stop": 5, "step": 2}}}
                         ).grid["rounds"] == [1, 3, 5]
    other = sw.expand(sw.parse_spec({**BALL, "save_every": 2}))
    assert not {r.run_id for r in other} & {r.run_id for r in sw.expand(sw.parse_spec(BALL))}


def test_random_samples_are_reproducible_with_a_seed():
    base = {"scenario": "bouncing-ball", "grid": {"height": [1.0, 2.0]},
            "random": {"samples": 5, "seed": 7, "e": {"uniform": [0.2, 0.6]},
                       "mass": {"log_uniform": [0.1, 10.0]}}}
    a, b = sw.expand(sw.parse_spec(base)), sw.expand(sw.parse_spec(base))
    assert len(a) == 10
    assert [r.varied for r in a] == [r.varied for r in b]
    e = np.array([r.varied["e"] for r in a])
    assert np.all((e >= 0.2) & (e <= 0.6)) and len(set(e)) == 5
    m = np.array([r.varied["mass"] for r in a])
    assert np.all((m >= 0.1) & (m <= 10.0))
    c = sw.expand(sw.parse_spec({**base, "random": {**base["random"], "seed": 8}}))
    assert [r.varied["e"] for r in c] != [r.varied["e"] for r in a]


def test_chunks_group_by_structure_with_equal_batch_sizes():
    spec = sw.parse_spec({"scenario": "bouncing-ball", "chunk_size": 4,
                          "grid": {"e": [0.1, 0.2, 0.3, 0.4, 0.5], "h": [1e-3, 2e-3]}})
    runs = sw.expand(spec)
    chunks = sw.make_chunks(spec, runs, n_workers=1)
    assert sorted(r.run_id for c in chunks for r in c.runs) == sorted(r.run_id for r in runs)
    for c in chunks:  # h is structural: never two step sizes in one batch
        assert len({r.params["h"] for r in c.runs}) == 1
        assert c.batch_size == 3 and len(c.runs) <= 3
    assert len(chunks) == 4


def test_shipped_examples():
    assert {"table2", "table3"} <= set(sw.examples())
    t2 = sw.expand(sw.load_spec("example:table2"))
    assert [r.varied["K"] for r in t2] == [200.0, 1000.0, 2000.0]
    assert all(r.params["rounds"] == 2 for r in t2)
    t3 = sw.expand(sw.load_spec("example:table3"))
    assert [r.varied["e"] for r in t3] == [0.5, 0.7, 0.9]


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize("spec, words", [
    ({"scenario": "bouncing-ball", "grid": {"mass2": [1.0]}}, ["mass2", "allowed", "height"]),
    ({"scenario": "no-such"}, ["unknown scenario", "bouncing-ball"]),
    ({"scenario": "bouncing-ball", "grid": {"e": {"start": 0, "stop": 1, "num": 0}}},
     ["[grid] e", "empty range", "num"]),
    ({"scenario": "bouncing-ball", "grid": {"e": {"start": 1, "stop": 0, "step": 0.1}}},
     ["[grid] e", "empty range", "step"]),
    ({"scenario": "bouncing-ball", "grid": {"e": []}}, ["[grid] e", "empty list"]),
    ({"scenario": "bouncing-ball", "zip": {"e": [0.1, 0.2], "mass": [1.0]}},
     ["[zip]", "equal lengths", "e: 2", "mass: 1"]),
    ({"scenario": "bouncing-ball", "fixed": {"e": 0.1}, "grid": {"e": [0.2]}},
     ["'e'", "[fixed]", "[grid]"]),
    ({"scenario": "bouncing-ball", "random": {"samples": 3, "e": {"uniform": [0, 1]}}},
     ["seed"]),
    ({"scenario": "bouncing-ball", "random": {"samples": 3, "seed": 1,
                                             "e": {"normal": [0, 1]}}}, ["normal", "uniform"]),
    ({"scenario": "bouncing-ball", "grid": {"e": ["high"]}}, ["'e'", "a number", "'high'"]),
    ({"scenario": "bouncing-ball", "grids": {}}, ["'grids'", "allowed"]),
    ({"scenario": "bouncing-ball", "chunk_size": 0}, ["chunk_size", ">= 1", "0"]),
    ({"scenario": "bouncing-ball", "grid": {"e": [0.1, 0.1]}}, ["same run twice"]),
])
def test_bad_specs_are_rejected_with_the_field_named(spec, words):
    with pytest.raises(fc.ConfigError) as info:
        sw.expand(sw.parse_spec(spec))
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_grid_larger_than_the_limit_needs_yes():
    spec = sw.parse_spec({"scenario": "bouncing-ball",
                          "grid": {"e": {"start": 0, "stop": 1, "num": 101},
                                   "height": {"start": 1, "stop": 2, "num": 100}}})
    with pytest.raises(fc.ConfigError, match="10,100 runs.*10,000.*--yes"):
        sw.expand(spec)
    assert len(sw.expand(spec, max_runs=None)) == 10_100


def test_bad_values_fail_in_validation_before_running(tmp_path):
    spec = sw.parse_spec({"scenario": "bouncing-ball", "grid": {"e": [0.2, 1.5]}})
    with pytest.raises(fc.ConfigError, match="restitution"):
        sw.run_sweep(spec, tmp_path / "out", workers=0, progress=False)
    assert not (tmp_path / "out").exists()
    odd = sw.parse_spec({**BALL, "fixed": {"t_final": 0.5}, "save_every": 7})
    with pytest.raises(fc.ConfigError, match="save_every = 7"):
        sw.run_sweep(odd, tmp_path / "out", workers=0, progress=False)


def test_cli_rejects_bad_spec_and_unreachable_scheduler_before_running(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "bouncing-ball"\n[grid]\ne = {start = 0.0, stop = 1.0, num = 0}\n')
    res = cli("sweep", str(bad), "--out", str(tmp_path / "o1"))
    assert res.returncode == 2, res.stderr
    assert "[grid] e" in res.stderr and "empty range" in res.stderr
    assert not (tmp_path / "o1").exists()
    good = tmp_path / "good.toml"
    good.write_text('scenario = "bouncing-ball"\n[grid]\ne = [0.1, 0.2]\n')
    t0 = time.perf_counter()
    res = cli("sweep", str(good), "--out", str(tmp_path / "o2"), "--scheduler",
              "tcp://127.0.0.1:9")
    assert res.returncode == 2, res.stderr
    assert "tcp://127.0.0.1:9" in res.stderr and "cannot connect" in res.stderr
    assert time.perf_counter() - t0 < 60
    assert not (tmp_path / "o2").exists()


# ------------------------------------------------------------------ on a real cluster


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as lc, Client(lc, set_as_default=False) as client:
        yield lc, client


def test_sweep_end_to_end_on_a_local_cluster(tmp_path, cluster, jax_cache):
    lc, _ = cluster
    out = tmp_path / "ball"
    spec = sw.parse_spec({**BALL, "chunk_size": 3})
    summary = sw.run_sweep(spec, out, scheduler=lc.scheduler_address, resume=False,
                           progress=False, cache_dir=jax_cache)
    assert summary["n_missing"] == 0 and summary["n_run"] == 8 and summary["chunks"] == 3
    df = sw.read_results(out)
    assert len(df) == 8 and df["run_id"].is_unique and set(df["status"]) == {"ok"}
    assert list(df["e"]) == [0.0, 0.0, 0.3, 0.3, 0.6, 0.6, 0.9, 0.9]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["n_runs"] == 8
    assert len(sw.chunk_files(out)) == 3
    # the batched metrics agree with simulate() + basic_summary on the same run
    row = df[(df["e"] == 0.6) & (df["height"] == 2.0)].iloc[0]
    sc = fc.scenarios.load("bouncing-ball", e=0.6, height=2.0, t_final=0.5)
    ref = basic_summary(fc.simulate(sc, progress=False))
    assert row["n_impacts"] == ref["n_impacts"] == 0
    assert row["max_penetration"] == pytest.approx(ref["max_penetration"], abs=1e-12)
    assert row["kinetic_energy_final"] == pytest.approx(ref["kinetic_energy_final"],
                                                        rel=1e-12)
    row = df[(df["e"] == 0.3) & (df["height"] == 1.0)].iloc[0]
    ref = basic_summary(fc.simulate(fc.scenarios.load("bouncing-ball", e=0.3, t_final=0.5),
                                    progress=False))
    assert row["n_impacts"] == ref["n_impacts"] == 1
    assert row["max_penetration"] == pytest.approx(ref["max_penetration"], abs=1e-12)
    # resume on a complete sweep runs nothing; without --resume the folder is refused
    again = sw.run_sweep(spec, out, scheduler=lc.scheduler_address, resume=True,
                         progress=False, cache_dir=jax_cache)
    assert again["n_run"] == 0 and again["n_present_before"] == 8
    with pytest.raises(fc.ConfigError, match="--resume"):
        sw.run_sweep(spec, out, workers=0, progress=False)


def test_sweep_survives_a_killed_worker(tmp_path, cluster, jax_cache):
    lc, client = cluster
    out = tmp_path / "ball-kill-worker"
    # slow enough chunks (100,000 steps each) that a kill lands while one is running
    spec = sw.parse_spec({"scenario": "bouncing-ball", "chunk_size": 2, "save_every": 500,
                          "fixed": {"t_final": 100.0},
                          "grid": {"e": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]}})
    pids = client.run(os.getpid)
    killed = []

    def kill_one_busy_worker(result):
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(busy[0])

    summary = sw.run_sweep(spec, out, scheduler=lc.scheduler_address, progress=False,
                           cache_dir=jax_cache, on_chunk=kill_one_busy_worker)
    assert killed, "no worker was busy after the first chunk"
    assert summary["n_missing"] == 0 and not summary["chunks_failed"]
    df = sw.read_results(out)
    assert len(df) == 8 and df["run_id"].is_unique and set(df["status"]) == {"ok"}
    rows = sum(pq.read_table(p).num_rows for p in sw.chunk_files(out))
    assert rows == 8


def test_killed_sweep_resumes_with_every_run_once(tmp_path, jax_cache):
    spec = tmp_path / "slow-ball.toml"
    spec.write_text('scenario = "bouncing-ball"\nchunk_size = 2\nsave_every = 500\n'
                    '[fixed]\nt_final = 100.0\n'
                    '[grid]\ne = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]\n')
    out = tmp_path / "out"
    args = [sys.executable, "-m", "flexcontact.cli", "sweep", str(spec), "--out", str(out),
            "--no-progress", "--jax-cache", jax_cache]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not list((out / "chunks").glob("chunk-*.parquet")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no chunk written in 180 s"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        # the driver's worker processes are in its session: end them too
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()
    first = sw.chunk_files(out)
    assert 1 <= len(first) < 5, "the kill did not land midway"
    for path in first:  # every file under a final name is complete
        assert pq.read_table(path).num_rows == 2
    res = cli("sweep", str(spec), "--out", str(out), "--resume", "--no-progress",
              "--jax-cache", jax_cache)
    assert res.returncode == 0, res.stderr
    assert f"{2 * len(first)} present" in res.stderr
    df = sw.read_results(out)
    assert len(df) == 10 and df["run_id"].is_unique and set(df["status"]) == {"ok"}
    assert sorted(df["e"]) == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    files = sw.chunk_files(out)
    assert sum(pq.read_table(p).num_rows for p in files) == 10
    assert not list(out.rglob("*.tmp")) and not list(out.rglob("*.corrupt"))
    assert json.loads((out / "manifest.json").read_text())["status"] == "complete"


# ------------------------------------------------------------------ closed loop


@pytest.fixture(scope="module")
def closed_loop_store(tmp_path_factory):
    """paper-8.1, 1 round cut at 3 s (first floor transition), K = 1000 and 2000, in-process."""
    out = tmp_path_factory.mktemp("closed") / "k"
    spec = sw.parse_spec({"scenario": "paper-8.1", "t_final": 3.0, "fixed": {"rounds": 1},
                          "grid": {"K": [1000.0, 2000.0]}})
    sw.run_sweep(spec, out, workers=0, progress=False, cache_dir="none")
    return out


def test_closed_loop_metrics(closed_loop_store):
    df = sw.read_results(closed_loop_store)
    assert list(df["K"]) == [1000.0, 2000.0] and set(df["status"]) == {"ok"}
    k2000 = df.iloc[1]
    assert k2000["steps"] == 3000 and k2000["n_transitions"] == 1
    # The batched sweep gives the single run's transition: tau_0 of (25) on the circle,
    # y_nc = 0.5 sin(2 pi t / 10 + pi / 2) = nu1 = 0.1, and V(tau_0), first impact of the
    # same scenario run on its own.
    tau0 = (np.pi / 2 - np.arcsin(0.2)) * 10 / (2 * np.pi)
    assert k2000["tr_tau0"][0] == pytest.approx(tau0, abs=1e-3)
    sc = fc.scenarios.load("paper-8.1", rounds=1, K=2000.0)
    (tr,) = transitions(fc.simulate(sc, t_final=3.0, progress=False), 10.0)
    assert k2000["V_tau0"][0] == pytest.approx(tr["V_tau0"], rel=1e-9)
    assert k2000["tr_first_impact"][0] == pytest.approx(tr["first_impact"], abs=1e-9)
    assert k2000["H"] == k2000["tr_H"][0] > 0
    for col in ("rms_tracking_error", "max_torque", "max_penetration"):
        assert np.all(np.isfinite(df[col])) and np.all(df[col] > 0)
    assert df.iloc[0]["H"] != k2000["H"]  # K changes the jump of V


def test_plot_sweep_writes_a_png(closed_loop_store, tmp_path):
    from flexcontact.sweep._plot import column_values, plot_sweep

    path = plot_sweep(closed_loop_store, "K", "H")
    assert path.name == "plot-H-vs-K.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    df = sw.read_results(closed_loop_store)
    assert np.all(column_values(df, "tr_duration[0]") > 0)
    assert np.all(np.isnan(column_values(df, "tr_H[3]")))
    with pytest.raises(fc.ConfigError, match="list per run"):
        column_values(df, "tr_H")
    res = cli("plot-sweep", str(closed_loop_store), "--x", "K", "--y", "nope")
    assert res.returncode == 2 and "no column 'nope'" in res.stderr


# ------------------------------------------------------------------ one sweep per folder


def test_folder_lock_refuses_a_second_holder(tmp_path):
    from flexcontact.sweep import _store

    out = tmp_path / "out"
    with _store.locked(out):
        with pytest.raises(fc.ConfigError, match="in use by another sweep") as err:
            with _store.locked(out):
                pass
        assert str(out) in str(err.value)
        with pytest.raises(fc.ConfigError, match="in use by another sweep"):
            sw.run_sweep(dict(BALL), out, workers=0, progress=False, resume=True)
    _store.check_not_locked(out)  # released on exit
    assert [p.name for p in out.iterdir()] == [".lock"]


def test_manifest_is_created_exclusively(tmp_path):
    from flexcontact.sweep import _store

    _store.write_manifest(tmp_path, {"name": "first"}, create=True)
    with pytest.raises(fc.ConfigError, match="already holds a sweep"):
        _store.write_manifest(tmp_path, {"name": "second"}, create=True)
    assert _store.read_manifest(tmp_path)["name"] == "first"
    assert not list(tmp_path.glob(".*.tmp"))
    _store.write_manifest(tmp_path, {"name": "first", "status": "complete"})  # an update


def test_second_sweep_process_into_the_same_folder_is_refused(tmp_path):
    spec = tmp_path / "slow.toml"
    # long enough for the C backend too (about 0.2 us per step, its members one by one; a
    # faster build on a fresh machine ended 4 members before the second sweep was refused
    # twice): 12 members of 9e7 steps, killed at the end
    spec.write_text('scenario = "bouncing-ball"\nsave_every = 1000\n[fixed]\nt_final = 90000.0\n'
                    '[grid]\ne = [0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, '
                    '0.65]\n')
    out = tmp_path / "out"
    args = ["sweep", str(spec), "--out", str(out), "--no-progress", "--workers", "0",
            "--jax-cache", "none"]
    first = subprocess.Popen([sys.executable, "-m", "flexcontact.cli", *args],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             start_new_session=True,
                             env={**os.environ, "FLEXCONTACT_C_LANES": "0"})
    try:
        deadline = time.monotonic() + 120
        while not (out / "manifest.json").exists():  # written with the lock held
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first sweep wrote no manifest in 120 s"
            time.sleep(0.02)
        for extra in ([], ["--resume"]):
            res = cli(*args, *extra)
            assert first.poll() is None, "the first sweep ended before the second was refused"
            assert res.returncode == 2, res.stderr
            assert "in use by another sweep" in res.stderr and str(out) in res.stderr
    finally:
        try:
            os.killpg(first.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        first.communicate()
    sw._store.check_not_locked(out)  # a killed holder leaves no lock behind

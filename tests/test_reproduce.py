"""flexcontact reproduce: studies of Section 8 on --quick runs (computed once per module)."""

import csv
import dataclasses
import json
import math
import re
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from flexcontact import reproduce as rp
from flexcontact.reproduce import TorquePulse
from flexcontact.reproduce._claims import fill

VERDICTS = {"reproduced", "differs", "not-run"}
# Section 8.3 (single constraint) is a third compiled program (~1 min): the module runs the
# other four studies to stay within its time budget; 8.3 is exercised by the full run.
ONLY = ["8.1", "8.2", "8.4", "8.5"]
FIGS = [n for sid in ONLY for n in rp.STUDIES[sid].figures]
BY_ID = {c.id: c for c in rp.CLAIMS}


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "quick"
    manifest = rp.reproduce(out, ONLY, quick=True, progress=False)
    return out, manifest


@pytest.fixture(scope="module")
def quick_runs(quick):
    out, _ = quick
    return rp.load_runs(out / "data")


def test_outputs_written(quick):
    out, manifest = quick
    assert manifest["quick"] is True
    for num in FIGS:
        assert (out / "figures" / f"fig{num:02d}.png").stat().st_size > 1000, num
    for num in (1, 2, 3):
        rows = list(csv.DictReader((out / "tables" / f"table{num}.csv").open()))
        assert rows, num
    assert (out / "report.html").exists()
    for rid in {r for sid in ONLY for r in rp.STUDIES[sid].runs}:
        with h5py.File(out / "data" / f"{rid}.h5") as f:
            config = json.loads(f.attrs["config"])
            assert config["run"] == rid and config["quick"] is True
            assert "params" in config and f.attrs["flexcontact_version"]
    assert not list(out.rglob("*.tmp"))


def test_claims_have_verdicts(quick):
    out, _ = quick
    claims = json.loads((out / "claims.json").read_text())
    assert {c["id"] for c in claims} == {c.id for c in rp.CLAIMS if c.section in ONLY}
    for c in claims:
        assert set(c) >= {"id", "section", "claim", "measured", "expected", "verdict"}
        assert c["verdict"] in VERDICTS
        assert "could not be evaluated" not in c.get("reason", ""), c
        if c["verdict"] != "reproduced":
            assert c["reason"], c
    by = {c["id"]: c for c in claims}
    # claims that quick runs are long enough for
    for cid in ("8.1-first-floor-impact", "8.2-V-drop", "8.2-perturbation-jump", "8.2-recovery",
                "8.4-rigid-K200", "8.4-H-vs-K", "8.5-impacts-I1"):
        assert by[cid]["verdict"] != "not-run", by[cid]
    assert by["8.1-first-floor-impact"]["verdict"] == "reproduced"
    assert by["8.2-V-drop"]["verdict"] == "reproduced"
    # a run that failed still gives a verdict
    assert by["8.4-rigid-K200"]["verdict"] in {"reproduced", "differs"}


def test_table1_beside_report(quick):
    out, _ = quick
    rows = list(csv.DictReader((out / "tables" / "table1.csv").open()))
    assert [float(r["report"]) for r in rows][0] == pytest.approx(1.4017e-5)
    r1 = rows[0]
    assert float(r1["ratio"]) == pytest.approx(float(r1["flexcontact"]) / float(r1["report"]),
                                               rel=1e-4)


def test_redraw_matches(quick, tmp_path):
    out, _ = quick
    copy = tmp_path / "copy"
    shutil.copytree(out / "data", copy / "data")
    manifest = rp.redraw(copy)
    assert manifest["simulation_wall_s"] is None
    a = json.loads((out / "claims.json").read_text())
    b = json.loads((copy / "claims.json").read_text())
    assert [c["verdict"] for c in a] == [c["verdict"] for c in b]
    assert len(list((copy / "figures").glob("fig*.png"))) == len(FIGS)


# ----- the claims as data ------------------------------------------------------------------
# The report's numbers, written here from the report itself (RR-6739, Section 8).
TABLE1 = (1.4017e-5, 1.0623e-8, 3.9964e-9, 3.6527e-9, 2.4575e-3, 3.1765e-7)


def test_claim_ids_unique_and_frozen():
    assert len(BY_ID) == len(rp.CLAIMS) == 27
    c = BY_ID["8.1-first-floor-impact"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.text = "x"
    with pytest.raises(TypeError):
        c.expected["tau0"] = 0.0
    d = BY_ID["8.4-H-vs-K"].to_dict()
    assert json.loads(json.dumps(d)) == d
    assert d["expected"] == {"K": [200.0, 1000.0, 2000.0], "H": [0.304, 0.058, 0.024]}
    assert d["runs"] == ["flex-K200", "flex-K1000", "base"]
    for c in rp.CLAIMS:
        assert "{" not in c.text and "}" not in c.text, c.id
        assert c.runs and all(r in rp.RUNS for r in c.runs), c.id


@pytest.mark.parametrize("cid, key, value, words", [
    ("8.1-first-floor-impact", "tau0", 2.18, "tau_0 = 2.18 s"),
    ("8.1-first-floor-impact", "first_impact", 2.50, "comes at 2.50 s"),
    ("8.1-first-wall-impact", "first_wall_impact", 4.15, "first wall impact at 4.15 s"),
    ("8.1-first-wall-impact", "corner_stabilised", 4.16, "stabilised at 4.16 s"),
    ("8.2-V-monotone", "rounds", 4, "over rounds 1-4"),
    ("8.2-perturbation-jump", "V_tau0", 2.4575e-3, "(Table 1: 2.4575e-3)"),
    ("8.2-perturbation-jump", "round", 5, "round 5 makes V(tau_0^5) jump"),
    ("8.2-recovery", "V_tau0", 3.1765e-7, "(Table 1: 3.1765e-7 in round 6"),
    ("8.3-no-impact", "within_s", 30.0, "no impact is detected in 30 s"),
    ("8.4-rigid-K5000", "K_rigid", 5000, "K = 5000"),
    ("8.4-rigid-K200", "K", 200, "At K = 200"),
    ("8.5-e0.9", "e", 0.9, "e = 0.9"),
    ("8.5-period-20", "period_s", 20, "A period of 20 s"),
    ("8.5-V-jumps", "e", 0.7, "For e = 0.7"),
])
def test_claim_text_carries_its_expected_values(cid, key, value, words):
    c = BY_ID[cid]
    assert c.expected[key] == value
    assert words in c.text


def test_expected_values_are_the_report_tables():
    assert BY_ID["8.2-table1"].expected["V_tau0"] == TABLE1
    assert BY_ID["8.2-V-monotone"].expected["V_tau0"] == TABLE1[:4]
    assert BY_ID["8.4-H-vs-K"].expected["H"] == (0.304, 0.058, 0.024)
    assert BY_ID["8.4-duration-vs-K"].expected["lambda_s"] == (9.2e-2, 3.9e-2, 1.9e-2)
    assert BY_ID["8.5-impacts-I1"].expected["N1"] == (9, 15, 35)
    assert BY_ID["8.5-impacts-I2"].expected["N2"] == (7, 11, 30)
    assert BY_ID["8.5-H-vs-e"].expected["H"] == (0.044, 0.072, 0.104)
    assert BY_ID["8.2-V-drop"].expected["report_decades"] == pytest.approx(
        math.log10(TABLE1[0] / TABLE1[1]))
    assert BY_ID["8.2-perturbation-jump"].expected["report_ratio"] == pytest.approx(
        TABLE1[4] / TABLE1[3])


def test_expected_statements_formatted_from_values():
    # the statements write the report's numbers as the report does
    assert (BY_ID["8.4-H-vs-K"].expectation() == "H decreases as K grows (0.304, 0.058, 0.024)")
    assert BY_ID["8.4-duration-vs-K"].expectation().endswith("(9.2e-2, 3.9e-2, 1.9e-2 s)")
    assert BY_ID["8.5-impacts-I1"].expectation().endswith("(9, 15, 35)")
    assert BY_ID["8.5-impacts-I2"].expectation().endswith("(7, 11, 30)")
    assert BY_ID["8.5-H-vs-e"].expectation().endswith("(0.044, 0.072, 0.104 m)")
    assert BY_ID["8.2-V-drop"].expectation().endswith(">= 2 decades from round 1 to round 2 "
                                                      "(report: 3.1 decades)")
    # settings of the runs enter through the measurement's conditions
    jump = BY_ID["8.2-perturbation-jump"]
    assert jump.expectation({"k": 5}) == ("the perturbation of round 5 raises V(tau_0^5) by "
                                          ">= 2 decades (report: 6.7e5)")
    assert "round 3 raises V(tau_0^3)" in jump.expectation({"k": 3})
    assert BY_ID["8.2-recovery"].expectation().endswith("(report: 1.3e-4)")
    assert BY_ID["8.3-no-impact"].expectation({"t_final": 12.0}) == (
        "no impact within 12 s (report: 30 s)")
    # without a statement the expected outcome is the values themselves
    assert BY_ID["8.1-first-floor-impact"].expectation() == {
        "tau0": 2.18, "first_impact": 2.50, "tolerance_s": 0.05}


def test_fill():
    assert fill("{x:sci}", {"x": 9.2e-2}) == "9.2e-2"
    assert fill("{x:sci}", {"x": 2.4575e-3}) == "2.4575e-3"
    assert fill("{x:.1sci}", {"x": 672790.0}) == "6.7e5"
    assert fill("({x:.1sci})", {"x": [1.0623e-8, 3.9964e-9]}) == "(1.1e-8, 4.0e-9)"
    assert fill("({n}) {y:.2f}", {"n": (9, 15), "y": 2.5}) == "(9, 15) 2.50"


def test_claim_on_missing_run_not_run(quick_runs):
    # no runs at all: every claim is not run, its reason naming its first run
    for res in rp.evaluate({}):
        assert res.verdict == "not-run" and res.measured is None and res.expected is None
        assert BY_ID[res.id].runs[0] in res.reason, res
    # each run a claim needs, left out alone
    for c in rp.CLAIMS:
        if c.section not in ONLY or c.id == "8.2-control-decreases":
            continue
        for rid in c.runs:
            runs = {k: v for k, v in quick_runs.items() if k != rid}
            res = c.evaluate(runs)
            assert res.verdict == "not-run", (c.id, rid, res)
            assert res.reason == f"run(s) {rid} not simulated (see --only)", (c.id, res)
            assert "reason" in res.to_dict() and "measured" in res.to_dict()
    # the control magnitude is read on the perturbed run where the base run is missing
    c = BY_ID["8.2-control-decreases"]
    res = c.evaluate({"perturbed": quick_runs["perturbed"]})
    assert res.measured["max_abs_u_round_1"] == quick_runs["perturbed"].rounds[0]["max_abs_u"]
    assert c.evaluate({}).reason == "run(s) base, perturbed not simulated (see --only)"


def test_results_to_dict(quick, quick_runs):
    out, _ = quick
    results = rp.evaluate(quick_runs, set(ONLY))
    written = json.loads((out / "claims.json").read_text())
    assert [r.to_dict() for r in results] == written
    for r in results:
        d = r.to_dict()
        assert json.loads(json.dumps(d)) == d
        assert list(d)[:8] == ["id", "section", "claim", "runs", "quick", "measured", "expected",
                               "verdict"]
        assert d["claim"] == BY_ID[r.id].text and d["runs"] == list(BY_ID[r.id].runs)
        assert ("reason" in d) == (r.verdict != "reproduced")
        failed = {i: quick_runs[i].status for i in r.runs if not quick_runs[i].ok}
        assert d.get("run_status") == (failed or None if r.verdict != "not-run" else None)
        # read as the JSON entry's mapping
        assert r["verdict"] == r.verdict and r.get("reason") == r.reason
        assert list(r) == list(d) and len(r) == len(d) and ("id" in r)
        with pytest.raises(dataclasses.FrozenInstanceError):
            r.verdict = "reproduced"
    by = {r.id: r for r in results}
    # measured values are the runs' own
    first = quick_runs["base"].transitions[0]
    timeline = by["8.1-first-floor-impact"]
    assert timeline.measured == {"tau0": first["tau0"], "first_impact": first["first_impact"]}
    assert abs(first["tau0"] - 2.18) <= 0.05 and timeline.verdict == "reproduced"
    v = [tr["V_tau0"] for tr in quick_runs["perturbed"].floor_transitions()]
    drop = by["8.2-V-drop"]
    assert drop.measured["decades"] == pytest.approx(math.log10(v[0] / v[1]))
    k = quick_runs["perturbed"].config["perturbation"]["round"]
    assert f"round {k} raises V(tau_0^{k})" in by["8.2-perturbation-jump"].expected
    assert by["8.4-H-vs-K"].measured["K"] == [200.0, 1000.0, 2000.0]


def test_bad_input(tmp_path):
    with pytest.raises(rp._main.ConfigError, match="unknown study"):
        rp.check_ids(["8.9"])
    with pytest.raises(rp._main.ConfigError, match="no data"):
        rp.redraw(tmp_path / "empty")
    res = subprocess.run([sys.executable, "-m", "flexcontact.cli", "reproduce", "--out",
                          str(tmp_path / "x"), "--only", "9.9"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2 and "unknown study" in res.stderr
    assert not (tmp_path / "x").exists()
    # The error names the folder whatever its length and is never wrapped: one line.
    empty = tmp_path / ("long-folder-name-" * 12)
    empty.mkdir()
    res = subprocess.run([sys.executable, "-m", "flexcontact.cli", "reproduce", "--redraw",
                          str(empty)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error: ") and "nothing to redraw" in line and str(empty) in line


def test_torque_pulse_is_free_motion_only(quick_runs):
    runs = quick_runs
    r = runs["perturbed"]
    pert = np.asarray(r.traj.records["perturbation"])
    on = np.nonzero(np.any(pert != 0, axis=1))[0]
    cfg = r.config["perturbation"]
    assert len(on) == round(cfg["duration"] / r.traj.h)
    assert r.t[on[0]] == pytest.approx(cfg["t_on"])
    assert np.all(np.asarray(r.traj.records["phase"])[on] == 0)
    assert np.all(np.asarray(runs["base"].traj.records["perturbation"]) == 0)
    assert isinstance(TorquePulse, type)


def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(_chromium() is None, reason="chromium is not installed (apt-get install "
                    "chromium); the HTML page is not rendered")
def test_html_renders_in_chromium(quick, tmp_path):
    out, _ = quick
    page = (out / "report.html").read_text()
    probe = ("<script>window.addEventListener('load',function(){var d=document.createElement("
             "'div');d.id='probe';d.textContent=Array.from(document.images).map(function(i){"
             "return i.alt+'='+i.naturalWidth}).join(';')+'|tables='+document.querySelectorAll("
             "'table.data').length;document.body.appendChild(d);});</script>")
    probed = tmp_path / "probed.html"
    probed.write_text(page.replace("</body>", probe + "</body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run",
             f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000"]
    dom = subprocess.run([_chromium(), *flags, "--dump-dom", probed.as_uri()],
                         capture_output=True, text=True, timeout=120)
    m = re.search(r"<div id=\"probe\">(.*?)</div>", dom.stdout)
    assert m, dom.stderr[-2000:]
    imgs, tables = m.group(1).split("|tables=")
    widths = dict(item.split("=") for item in imgs.split(";"))
    assert len(widths) == len(FIGS)
    assert all(int(w) > 100 for w in widths.values()), widths
    assert int(tables) == 4  # Tables 1-3 and the certified design beside the report's
    shot = out / "report.png"
    subprocess.run([_chromium(), *flags, f"--screenshot={shot}", "--window-size=1200,3000",
                    (out / "report.html").as_uri()], capture_output=True, timeout=120)
    assert shot.exists() and shot.stat().st_size > 10000


def test_certified_beside_report(quick, quick_runs):
    """tables/certified.csv: each run of CERTIFIED in the studies run, under both designs,
    its tracking after round 1 recomputed here from the saved tip and p_d, and the
    certified design's Proposition 2 checked with its h/2 companion."""
    from flexcontact.analysis import weak_stability

    out, manifest = quick
    assert manifest["certified_table"] is True
    rows = list(csv.DictReader((out / "tables" / "certified.csv").open()))
    runs = {r for sid in ONLY for r in rp.STUDIES[sid].runs}
    expected = {(rid, d) for rid in rp.CERTIFIED if rid in runs
                for d in ("report", "certified")}
    assert {(r["run"], r["design"]) for r in rows} == expected
    for row in rows:
        key = row["run"] if row["design"] == "report" else row["run"] + "-certified"
        r = quick_runs[key]
        assert r.config["params"]["design"] == row["design"]
        sel = (r.t > r.period) & r.valid
        if sel.any() and row["tracking_rms_after_round_1_m"]:
            err = np.linalg.norm(r.tip[sel] - np.asarray(r.traj.records["p_d"])[sel], axis=1)
            assert float(row["tracking_rms_after_round_1_m"]) == pytest.approx(
                np.sqrt(np.mean(err**2)), rel=1e-5)
        if row["design"] == "certified":
            ws = weak_stability(r.traj, impact_speed=1e-6,
                                refined=quick_runs[row["run"] + "-certified-h2"].traj)
            assert row["prop2"] == ws.verdict
            assert quick_runs[row["run"] + "-certified-h2"].config["params"]["h"] == (
                pytest.approx(r.config["params"]["h"] / 2))
    html = (out / "report.html").read_text()
    assert "The certified design beside the report" in html

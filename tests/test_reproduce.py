"""flexcontact reproduce: studies of Section 8 on --quick runs (computed once per module)."""

import csv
import json
import re
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from flexcontact import reproduce as rp
from flexcontact.reproduce import TorquePulse

VERDICTS = {"reproduced", "differs", "not-run"}
# Section 8.3 (single constraint) is a third compiled program (~1 min): the module runs the
# other four studies to stay within its time budget; 8.3 is exercised by the full run.
ONLY = ["8.1", "8.2", "8.4", "8.5"]
FIGS = [n for sid in ONLY for n in rp.STUDIES[sid].figures]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "quick"
    manifest = rp.reproduce(out, ONLY, quick=True, progress=False)
    return out, manifest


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


def test_torque_pulse_is_free_motion_only(quick):
    out, _ = quick
    runs = rp.load_runs(out / "data")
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
    assert int(tables) == 3
    shot = out / "report.png"
    subprocess.run([_chromium(), *flags, f"--screenshot={shot}", "--window-size=1200,3000",
                    (out / "report.html").as_uri()], capture_output=True, timeout=120)
    assert shot.exists() and shot.stat().st_size > 10000

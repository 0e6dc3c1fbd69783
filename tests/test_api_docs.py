"""The documentation site (mkdocs.yml): `mkdocs build --strict` passes and the API
reference holds the public names, without Equinox's boilerplate; docs/index.md's Python
block runs."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MKDOCS = shutil.which("mkdocs", path=str(Path(sys.executable).parent)) or shutil.which("mkdocs")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    pytest.importorskip("mkdocstrings_handlers.python",
                        reason="mkdocstrings[python] is not installed (pip install -e '.[docs]')")
    pytest.importorskip("material", reason="mkdocs-material is not installed "
                                           "(pip install -e '.[docs]')")
    if MKDOCS is None:
        pytest.skip("the mkdocs command is not on PATH")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([MKDOCS, "build", "--strict", "--site-dir", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def _html(site, page):
    return (site / "api" / page / "index.html").read_text()


@pytest.mark.parametrize("page, names", [
    ("flexcontact", ["flexcontact.simulate", "flexcontact.Trajectory", "flexcontact.MoreauJean"]),
    ("model", ["flexcontact.model.FlexibleJointModel", "flexcontact.model.LagrangianModel",
               "flexcontact.model.ContactSystem", "flexcontact.model.HalfPlane"]),
    ("integrate", ["flexcontact.integrate.simulate", "flexcontact.integrate.Trajectory",
                   "flexcontact.integrate.STEP_STATUS"]),
    ("control", ["flexcontact.control.SwitchingController", "flexcontact.control.Task",
                 "flexcontact.control.Gains"]),
    ("lcp", ["flexcontact.lcp.solve", "flexcontact.lcp.LCPSolution"]),
    ("sweep", ["flexcontact.sweep.run_sweep", "flexcontact.sweep.load_spec"]),
    ("io", ["flexcontact.io.load_trajectory"]),
])
def test_public_names_are_documented(site, page, names):
    html = _html(site, page)
    for name in names:
        assert f'id="{name}"' in html, f"{name} is not in the API reference (api/{page})"


def test_equinox_fields_shown_without_boilerplate(site):
    html = _html(site, "model")
    # the fields of an Equinox module, with their docstrings
    for field in ("rigid", "stiffness", "motor_inertia"):
        assert f'id="flexcontact.model.FlexibleJointModel.{field}"' in html
    # the constructor Equinox generates for a module without __init__
    assert 'id="flexcontact.model.LagrangianModel.mass_fn"' in html
    assert "potential_fn" in html
    # no framework internals, no private names, no field wrappers or __init__ code
    for page in ("model", "integrate", "control", "lcp", "flexcontact"):
        text = _html(site, page)
        for word in ("tree_flatten", "tree_unflatten", "__init_subclass__", "__check_init__",
                     "__abstractmethods__", "_abc_impl", "eqx.field", "_as_matrix"):
            assert word not in text, f"{word!r} appears in api/{page}"
        assert not re.search(r'id="flexcontact\.[\w.]*\._[a-z]', text), f"private name in {page}"


def test_index_code_runs(capsys, tmp_path, monkeypatch):
    """docs/index.md's Python blocks run in order (its bash block is not run)."""
    monkeypatch.chdir(tmp_path)
    text = (ROOT / "docs" / "index.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    namespace = {"__name__": "docs_index"}
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/index.md[block {i + 1}]", "exec"), namespace)
    assert capsys.readouterr().out.strip()

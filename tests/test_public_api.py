"""The public API: what each package exports, that importing it stays cheap, one version, py.typed."""

from __future__ import annotations

import ast
import importlib
import importlib.metadata
import importlib.resources
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP = ("grid", "agents", "coordinator", "aquifer")
PACKAGES = TOP + ("grid.protocol", "grid.record", "grid.viewer")
#: must not be loaded by importing the packages (seconds to import, or optional at runtime)
HEAVY = ("rerun", "zenoh", "flopy", "matplotlib", "cvxpy", "pyscipopt")
DISTRIBUTION = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["name"]

#: names a library user needs, per package (the brief of the public API)
REQUIRED = {
    "grid": {"ConfigError", "GridError", "load_scenario", "Keys", "Plan", "Round", "Decision", "Scenario"},
    "agents": {"MpcController", "AtesParams", "PAPER2016", "PHYSICAL", "PRESETS", "get_preset", "run_closed_loop"},
    "coordinator": {
        "AdmmCoordination",
        "AdmmSettings",
        "AcceptPlans",
        "CentralizedCoordination",
        "CouplingLimits",
        "plan_from_arrays",
        "run_period",
    },
    "aquifer": {"EmbeddedAquifer", "AquiferSpec", "GridSpec", "AquiferProperties", "Well", "paper_aquifer"},
}


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_is_public_and_importable(package):
    mod = importlib.import_module(package)
    names = mod.__all__
    assert len(names) == len(set(names)), "duplicates in __all__"
    for name in names:
        assert not name.startswith("_"), name
        obj = getattr(mod, name)
        assert getattr(importlib.import_module(package), name) is obj
        assert name in dir(mod)
    ns: dict = {}
    exec(f"from {package} import *", ns)
    assert set(names) <= set(ns)
    assert REQUIRED.get(package, set()) <= set(names)
    with pytest.raises(AttributeError):
        _ = mod.no_such_name


@pytest.mark.parametrize("package", PACKAGES)
def test_type_checkers_see_the_same_names(package):
    """The lazy exports are mirrored by imports under ``if TYPE_CHECKING:`` (what mypy and IDEs read)."""
    path = ROOT / (package.replace(".", "/") + "/__init__.py")
    tree = ast.parse(path.read_text())
    blocks = [
        n for n in tree.body if isinstance(n, ast.If) and isinstance(n.test, ast.Name) and n.test.id == "TYPE_CHECKING"
    ]
    assert len(blocks) == 1
    imported = {
        alias.asname or alias.name
        for node in ast.walk(blocks[0])
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert imported == set(importlib.import_module(package).__all__)


def test_importing_the_packages_loads_no_heavy_library():
    code = (
        "import sys, json; import " + ", ".join(PACKAGES) + "; "
        f"print(json.dumps(sorted(m for m in {list(HEAVY)!r} if m in sys.modules)))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert json.loads(proc.stdout) == []


def test_one_version_number():
    import agents
    import aquifer
    import coordinator
    import grid

    assert grid.__version__ == importlib.metadata.version(DISTRIBUTION)
    assert agents.__version__ == coordinator.__version__ == aquifer.__version__ == grid.__version__
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "grid.__version__"}


@pytest.mark.parametrize("package", TOP)
def test_py_typed_is_shipped(package):
    assert importlib.resources.files(package).joinpath("py.typed").is_file()
    # declared as package data, so a wheel carries it too (an editable install reads the tree)
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data.get(package, [])

"""One source for each physical fact: the constants live in ``grid.physics`` and ``grid.ghg`` only.

The scan reads the code (numeric literals in the syntax tree, not comments
or docstrings) of every package module and fails where a physical constant
or emission factor is written again. Add a value here when a new constant
gets its one home.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: value -> what it is (its one home is grid/physics.py or grid/ghg.py)
CONSTANTS = {
    4180.0: "c_w of water [J/(kg K)]",
    4.18e6: "rho_w c_w of water [J/(m³ K)]",
    2640.0: "rho_s of the reference sand [kg/m³]",
    710.0: "c_s of the reference sand [J/(kg K)]",
    3.6e6: "J per kWh",
    0.185: "gas emission factor [kg CO2/kWh]",
    0.92: "boiler efficiency",
}
HOMES = {"grid/physics.py", "grid/ghg.py"}
#: deliberate second values, with the reason
ALLOWED: dict[tuple[str, float], str] = {
    ("grid/protocol/scenario_sections.py", 3.6e6): "an hour in ms (a deadline bound), not J per kWh",
}


def _literals(path: Path) -> list[tuple[int, float]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            for value in CONSTANTS:
                if abs(float(node.value) - value) <= 1e-12 * max(1.0, abs(value)):
                    out.append((node.lineno, value))
    return out


def test_physical_constants_have_one_home():
    hits = []
    for pkg in ("grid", "agents", "coordinator", "aquifer"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            if rel in HOMES:
                continue
            hits += [f"{rel}:{line}: {CONSTANTS[v]} ({v:g})" for line, v in _literals(path) if (rel, v) not in ALLOWED]
    assert hits == [], "a second copy of a physical constant:\n" + "\n".join(hits)


def test_the_scan_finds_a_copy(tmp_path):
    f = tmp_path / "copy.py"
    f.write_text('"""4180 in a docstring is fine."""\nC_W = 4180.0  # but not in code\n')
    assert _literals(f) == [(2, 4180.0)]

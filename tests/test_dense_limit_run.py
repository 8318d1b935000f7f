"""The interaction limit held in the field by a real-process run of a small dense city.

Six buildings in a row, opposite wells of neighbours 60 m apart (1.2 design thermal
radii), the binding scenario's heating-dominated demand from early summer, a limit of
0.3 K. Without coordination the simulated field passes the limit within eight weeks;
with ADMM on the field's own forecast it stays under it at every well and week. Where
the plans already in the ground leave no plan within the limit over the horizon, the
coordinator says so (a notice per such period, counted in ``periods_least_violating``).
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, scenario_path
from grid.record.mcap_reader import iter_messages
from tests.procutil import run_algorithms

pytestmark = pytest.mark.processes

PERIODS = 12
LIMIT_K = 0.3
#: the tolerance of the field-true coordination issue: largest simulated disturbance <= limit + 0.02 K
FIELD_TOL_K = 0.02
SPACING_M = 60.0


def small_dense_city(folder: Path) -> Path:
    """binding.toml with its six doublets 60 m apart instead of 80, 10 m cells, 12 weeks,
    a 20-week horizon and a 0.3 K limit."""
    text = scenario_path("binding").read_text()
    for pat, rep in (
        (r"(?m)^periods = \d+", f"periods = {PERIODS}"),
        (r"(?m)^horizon = \d+", "horizon = 20"),
        (r"(?m)^cell_size_m = 20.0", "cell_size_m = 10.0"),
        (r"(?m)^interaction_limit_k = 0.5", f"interaction_limit_k = {LIMIT_K}"),
    ):
        text, n = re.subn(pat, rep, text)
        assert n == 1, pat
    xs = sorted({float(x) for x in re.findall(r"_xy_m = \[([0-9.]+),", text)})
    assert len(xs) == 6
    new_x = {x: 400.0 + SPACING_M * i for i, x in enumerate(xs)}
    text = re.sub(r"_xy_m = \[([0-9.]+),", lambda mt: f"_xy_m = [{new_x[float(mt.group(1))]:.1f},", text)
    path = folder / "small_dense.toml"
    path.write_text(text)
    load_scenario(path)  # valid
    sites = tomllib.loads(text)["buildings"]["site"]
    assert [site["warm_xy_m"][0] for site in sites] == [400.0 + SPACING_M * i for i in range(6)]
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dense_limit")
    scen = small_dense_city(folder)
    out = {}
    for alg, (path, rc, stdout) in run_algorithms(scen, folder, ("accept", "admm"), 600).items():
        assert rc == 0, stdout
        out[alg] = (path, json.loads((path / "summary.json").read_text()))
    return out


def test_without_coordination_the_field_breaks_the_limit(runs):
    _, s = runs["accept"]
    oc = s["outcome"]
    assert oc["simulated_from_field"] is True
    assert oc["max_simulated_disturbance_k"] > LIMIT_K + FIELD_TOL_K, oc["max_simulated_disturbance_k"]
    assert oc["well_weeks_over_limit"] > 0


def test_with_coordination_the_field_holds_the_limit(runs):
    folder, s = runs["admm"]
    oc = s["outcome"]
    assert oc["simulated_from_field"] is True and oc["interaction_limit_k"] == LIMIT_K
    assert oc["max_simulated_disturbance_k"] <= LIMIT_K + FIELD_TOL_K, oc["max_simulated_disturbance_k"]
    assert oc["well_weeks_over_limit"] == 0
    assert oc["rounds_median"] >= 1  # the limit bound: coordination had to act
    # the same aquifer, the same demand: coordination lowered the field's largest disturbance
    assert oc["max_simulated_disturbance_k"] < runs["accept"][1]["outcome"]["max_simulated_disturbance_k"] - 0.1
    # every least-violating period is said, in a notice of its own
    notices = (m.decode(data) for _, schema, _, _, data in iter_messages(folder / "traffic.mcap") if schema == "Notice")
    said = {n.period for n in notices if "no plans keep every well within" in n.text}
    assert len(said) == oc["periods_least_violating"]

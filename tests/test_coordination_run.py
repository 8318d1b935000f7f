"""The binding scenario with real processes: coordination off violates both coupling
constraints, ADMM keeps them (planned and realized), and the run says how."""

from __future__ import annotations

import json
import re
from collections import Counter

import pytest

from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, scenario_path
from grid.record.mcap_reader import iter_messages
from tests.procutil import run_algorithms

pytestmark = pytest.mark.processes

PERIODS = 6
WINDOW = 6  # one balancing window that ends inside the run (and inside the first horizon)


def short_binding(folder) -> str:
    """binding.toml, shortened: 6 weeks, horizon 12, a 6-week balancing window, and
    dT_max 0.1 K (a 12-week horizon in spring plans ~0.2 K: new wells give the measured 4 K of
    ambient water, not the nominal 8 K, so the storage model moves half the energy per m3).

    Rounds are bounded by count (``fix_binaries_after``, ``max_rounds``), never by time: the
    deadlines and the solver's time limit are far beyond any solve here (a round takes well
    under a second), there only to end a hung run, so a slow or loaded machine gives the same
    plans, rounds and decisions as a fast one."""
    text = scenario_path("binding").read_text()
    for pat, rep in (
        (r"(?m)^periods = \d+", f"periods = {PERIODS}"),
        (r"(?m)^horizon = \d+", "horizon = 12"),
        (r'(?m)^balance_window = "year"', f'balance_window = "custom"\nbalance_window_periods = {WINDOW}'),
        (r"(?m)^interaction_limit_k = 0.5", "interaction_limit_k = 0.1"),
        (r"(?m)^time_limit_s = [\d.]+", "time_limit_s = 300.0"),
        (r"(?m)^round_deadline_ms = [\d.]+", "round_deadline_ms = 300000.0"),
        (r"(?m)^applied_deadline_ms = [\d.]+", "applied_deadline_ms = 120000.0"),
        (r"(?m)^aquifer_deadline_ms = [\d.]+", "aquifer_deadline_ms = 300000.0"),
        (r"(?m)^coordinator_timeout_s = [\d.]+", "coordinator_timeout_s = 900.0\nstartup_timeout_s = 600.0"),
    ):
        text, n = re.subn(pat, rep, text)
        assert n == 1, pat
    path = folder / "binding_short.toml"
    path.write_text(text)
    load_scenario(path)  # valid
    return str(path)


def summary_of(out) -> dict:
    return json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("coordination")
    scen = short_binding(folder)
    runs = run_algorithms(scen, folder, ("accept", "admm"), 600)
    return {alg: (out, rc, stdout, summary_of(out)) for alg, (out, rc, stdout) in runs.items()}


def test_uncoordinated_runs_violate_both_constraints(runs):
    out, rc, stdout, s = runs["accept"]
    assert rc == 0, stdout
    oc = s["outcome"]
    assert oc["algorithm"] == "accept" and oc["rounds_median"] == 0
    assert oc["max_interaction_violation_k"] > 0.05, oc
    assert oc["max_balance_violation_gj"] > 100.0, oc
    (window,) = oc["completed_windows"]
    assert abs(window["net_gj"]) > oc["balance_tolerance_gj"] + 100.0  # realized, not only planned
    assert oc["periods_coupling_infeasible"] == PERIODS


def test_admm_keeps_both_constraints_planned_and_realized(runs):
    out, rc, stdout, s = runs["admm"]
    assert rc == 0, stdout
    assert "coordination (admm)" in stdout
    oc = s["outcome"]
    assert oc["max_interaction_violation_k"] <= 1e-6 and oc["max_balance_violation_gj"] <= 1e-6, oc
    assert oc["periods_coupling_infeasible"] == 0 and oc["periods_least_violating"] == 0
    assert oc["max_planned_disturbance_k"] <= oc["interaction_limit_k"] + 1e-6
    (window,) = oc["completed_windows"]
    assert abs(window["net_gj"]) <= oc["balance_tolerance_gj"] + 1e-6, window
    assert oc["max_realized_model_disturbance_k"] <= oc["interaction_limit_k"] + 1e-6
    assert 1 <= oc["rounds_median"] <= 20
    # the aquifer's own answer, from its source-attributed field
    assert oc["simulated_from_field"] is True and oc["max_simulated_disturbance_k"] >= 0.0
    per = s["coordination"]
    assert len(per) == PERIODS
    for p in per:
        assert {
            "rounds",
            "primal_residual_gj",
            "max_planned_disturbance_k",
            "cumulative_net_energy_gj",
            "simulated_disturbance_k",
        } <= set(p)
    # coordination costs something: the uncoordinated run is cheaper, as it should be
    assert oc["total_cost"] > runs["accept"][3]["outcome"]["total_cost"]


def test_trace_shows_rounds_finish_and_decisions(runs):
    out, _, _, s = runs["admm"]
    types = Counter()
    admm_rounds = problems = 0
    decisions = []
    for _topic, schema, _, _, data in iter_messages(out / "traffic.mcap"):
        msg = m.decode(data)
        types[schema] += 1
        if isinstance(msg, m.Round):
            # every ADMM round asks for the problems: the finish follows its last round directly
            admm_rounds += 1
            assert msg.want_problem and not msg.fix_binaries and msg.targets_gj and msg.duals_gj
        elif isinstance(msg, m.Plan) and msg.problem is not None:
            problems += 1
            assert msg.loss_a is not None and msg.problem.horizon == 12
        elif isinstance(msg, m.Decision):
            decisions.append(msg)
    assert len(decisions) == PERIODS and types["Round"] > PERIODS
    assert all(d.algorithm == "admm" and d.coupling_feasible for d in decisions)
    assert all(d.interaction_violation_k <= 1e-6 and d.balance_violation_gj <= 1e-6 for d in decisions)
    assert any(d.binding for d in decisions)
    # every period with rounds ended with the finish on its last round's plans, in which all six
    # agents shipped their problem (as in every round): no round of its own for the finish
    with_rounds = [d for d in decisions if d.rounds_used > 0]
    assert len(with_rounds) >= 1 and admm_rounds == sum(d.rounds_used for d in with_rounds)
    assert problems == 6 * admm_rounds
    assert all("convex remainder finished" in d.note for d in with_rounds)
    assert s["published"] == s["recorded"]

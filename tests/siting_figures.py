"""The sites the spacing rule gives, recorded to show that moving the rule (:mod:`grid.siting`)
changed none: the random placement of the shipped ``random`` layouts (and of the default city
placed at random) and the doublets the permit authority grants the default city's buildings
when each asks in turn (:func:`coordinator.permits.first_doublet_grants`, then every building
its further doublets up to ``adoption.max_doublets``).

``tests/data/siting_baseline.json`` holds them as recorded before the move;
``python -m tests.siting_figures > tests/data/siting_baseline.json`` records them again
(deliberately: a change meant to move sites).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from coordinator.permits import PermitAuthority
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, parse_scenario, scenario_path

BASELINE = Path(__file__).parent / "data" / "siting_baseline.json"


def _random_default() -> Any:
    data = tomllib.loads(scenario_path("default").read_text())
    data["buildings"]["layout"] = "random"
    data["adoption"]["enabled"] = False
    return parse_scenario(data)


def placements() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, sc in (
        ("smoke", load_scenario("smoke")),
        ("secure", load_scenario("secure")),
        ("default-random", _random_default()),
    ):
        out[name] = [[s.building_id, list(s.warm_xy_m or ()), list(s.cold_xy_m or ())] for s in sc.sites]
    return out


def permits() -> list[dict[str, Any]]:
    """Every building of the default city asks for doublets in turn, round after round."""
    sc = load_scenario("default")
    pa = PermitAuthority(sc, rule="spacing")
    env: dict[str, Any] = dict(sender="coordinator", run_id="siting", period=0, sim_time_h=0.0)
    replies = []
    for no in range(sc.adoption.max_doublets + 2):
        for site in sc.sites:
            b = site.building_id
            req = m.PermitRequest(
                **{**env, "sender": b},
                agent_id=b,
                request_no=no,
                design_volume_m3=sc.buildings.design_volume_m3 * (1 + 0.1 * (no % 3)),
            )
            rep = pa.decide(req, env, period=no)
            replies.append(
                {
                    k: v
                    for k, v in rep.model_dump().items()
                    if k not in ("sender", "run_id", "sim_time_h", "period", "wall_time_ns")
                }
            )
    return replies


def figures() -> dict[str, Any]:
    return {"placements": placements(), "permits": permits()}


if __name__ == "__main__":
    print(json.dumps(figures(), indent=1, sort_keys=True))

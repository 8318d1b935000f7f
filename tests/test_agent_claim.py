"""`python -m agents --id auto`: replicas claim distinct building ids over a real router."""

from __future__ import annotations

import threading

import pytest

from agents.process import claim_building_id
from grid.protocol import messages as m
from grid.runtime.bus import BusConfig, ZenohBus
from tests.procutil import router

pytestmark = pytest.mark.processes


def test_concurrent_replicas_claim_distinct_ids_and_skip_alive_ones():
    keys = m.Keys("claims")
    with router() as ep:
        buses = [ZenohBus(BusConfig.client(ep), f"replica{i}") for i in range(4)]
        try:
            buses[0].declare_token(keys.alive("b01"))  # b01 already runs
            got: dict[int, str] = {}

            def claim(i):
                got[i] = claim_building_id(buses[i], keys, ["b01", "b02", "b03", "b04"], settle_s=0.4)

            threads = [threading.Thread(target=claim, args=(i,)) for i in (1, 2, 3)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(30)
            assert sorted(got.values()) == ["b02", "b03", "b04"]
        finally:
            for b in buses:
                b.close()


def test_a_late_replica_skips_an_id_claimed_before_it():
    keys = m.Keys("claims2")
    with router() as ep:
        a, b = ZenohBus(BusConfig.client(ep), "early"), ZenohBus(BusConfig.client(ep), "late")
        try:
            first = claim_building_id(a, keys, ["b01", "b02"], settle_s=0.3)
            second = claim_building_id(b, keys, ["b01", "b02"], settle_s=0.3)
            assert (first, second) == ("b01", "b02")
        finally:
            a.close()
            b.close()

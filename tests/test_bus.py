"""The Zenoh session helper over a real router on loopback, and the in-process twin."""

from __future__ import annotations

import json
import threading

import pytest

from grid.errors import BusError
from grid.protocol import messages as m
from grid.runtime.bus import BusConfig, InProcessHub, ZenohBus, key_matches, zenoh_config
from tests.procutil import router, wait_until

pytestmark = pytest.mark.processes


def test_config_has_explicit_endpoints_and_no_scouting():
    conf = zenoh_config(BusConfig.client("tcp/127.0.0.1:7447"))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("mode")) == "client"


def test_a_router_with_nothing_to_connect_opens_without_the_scouting_delay():
    """A router or peer session waits `scouting/delay` (500 ms by default) inside open(); the
    run's router has nobody to find. A router that connects to another keeps Zenoh's default."""
    alone = zenoh_config(BusConfig(listen=("tcp/127.0.0.1:0",), mode="router"))
    assert json.loads(alone.get_json("scouting/delay")) == 0
    linked = zenoh_config(BusConfig(listen=("tcp/127.0.0.1:0",), connect=("tcp/127.0.0.1:7447",), mode="router"))
    default = json.loads(zenoh_config(BusConfig.client("tcp/127.0.0.1:7447")).get_json("scouting/delay"))
    assert json.loads(linked.get_json("scouting/delay")) == default != 0


@pytest.mark.parametrize("kwargs", [dict(mode="client"), dict(connect=("localhost:7447",)), dict(mode="satellite")])
def test_bad_bus_configs_are_rejected(kwargs):
    with pytest.raises(BusError):
        BusConfig(**kwargs)


def test_pub_sub_liveliness_and_query_over_a_router():
    with router() as ep:
        a = ZenohBus(BusConfig.client(ep), "a")
        b = ZenohBus(BusConfig.client(ep), "b")
        try:
            got, live = [], []
            b.subscribe("ates/r1/**", lambda k, p: got.append((k, p)))
            b.subscribe_liveliness("ates/r1/agents/*/alive", lambda k, alive: live.append((k, alive)))
            b.declare_queryable("ates/r1/aquifer/interaction", lambda k, p: [("ates/r1/aquifer/interaction", b"G")])
            # b's declarations are in place at the router once a probe reaches b's subscriber and the
            # queryable answers (made to happen, not hoped for after a sleep); probes are not counted
            probe = "ates/r1/probe"

            def declared() -> bool:
                a.publish_raw(probe, b"p")
                return any(k == probe for k, _ in got) and bool(a.query("ates/r1/aquifer/interaction", timeout_s=1.0))

            wait_until(declared, 30.0, poll_s=0.1, what="b's subscriber and queryable at the router")
            n_probes = a.published.pop(probe)
            notice = m.Notice(sender="a", run_id="r1", period=0, sim_time_h=0.0, text="hello")
            for _ in range(50):
                a.publish("ates/r1/notice/a", notice)
            a.publish_raw("ates/r1/agents/b01/plan", b"{broken")
            samples = lambda: [x for x in got if x[0] != probe]  # noqa: E731
            wait_until(lambda: len(samples()) == 51, 10.0, what="51 samples")
            assert a.published == {"ates/r1/notice/a": 50, "ates/r1/agents/b01/plan": 1}
            assert 1 <= len(got) - 51 <= n_probes  # the probes that arrived, no other sample
            assert m.decode(samples()[0][1]) == notice
            a.declare_token("ates/r1/agents/b01/alive")
            wait_until(lambda: ("ates/r1/agents/b01/alive", True) in live, 5.0, what="token PUT")
            # the liveliness query is answered by the router; on a loaded machine one 1 s query can time
            # out empty, so ask again (bounded) rather than judge the first reply
            wait_until(
                lambda: b.alive("ates/r1/agents/*/alive", timeout_s=5.0) == ["ates/r1/agents/b01/alive"],
                20.0,
                what="the token in a liveliness query",
            )
            a.undeclare_token("ates/r1/agents/b01/alive")
            wait_until(lambda: ("ates/r1/agents/b01/alive", False) in live, 5.0, what="token DELETE")
            assert a.query("ates/r1/aquifer/interaction", timeout_s=5.0) == [("ates/r1/aquifer/interaction", b"G")]
        finally:
            a.close()
            b.close()
        with pytest.raises(BusError):
            a.publish_raw("ates/r1/x", b"")


def test_key_matching_of_the_in_process_bus():
    assert key_matches("ates/r/**", "ates/r/agents/b01/plan")
    assert key_matches("ates/r/agents/*/plan", "ates/r/agents/b01/plan")
    assert not key_matches("ates/r/agents/*/plan", "ates/r/agents/b01/applied")
    assert not key_matches("ates/r/*/alive", "ates/r/agents/b01/alive")
    assert key_matches("ates/r/clock", "ates/r/clock")


def test_in_process_bus_delivers_and_tracks_tokens():
    hub = InProcessHub()
    a, b = hub.session("a"), hub.session("b")
    got, live = [], []
    b.subscribe("ates/r/agents/*/plan", lambda k, p: got.append(k))
    b.subscribe_liveliness("ates/r/agents/*/alive", lambda k, alive: live.append(alive))
    a.publish_raw("ates/r/agents/b01/plan", b"x")
    a.publish_raw("ates/r/clock", b"x")
    a.declare_token("ates/r/agents/b01/alive")
    a.close()
    assert got == ["ates/r/agents/b01/plan"] and live == [True, False]
    assert a.published["ates/r/clock"] == 1


def _burst(got: list[str], lock: threading.Lock) -> int:
    with lock:
        return sum(k != "ates/burst/probe" for k in got)


def test_a_burst_from_a_fresh_session_arrives_whole_before_close():
    """Nothing published is lost, even right before the publisher closes (recorded == published)."""
    with router() as ep:
        sub = ZenohBus(BusConfig.client(ep), "sub")
        got = []
        lock = threading.Lock()

        def on(key, payload):
            with lock:
                got.append(key)

        sub.subscribe("ates/burst/**", on)
        try:
            for trial in range(3):
                pub = ZenohBus(BusConfig.client(ep), "pub")

                def routed(pub=pub) -> bool:  # the new session knows the subscriber (a probe arrived)
                    pub.publish_raw("ates/burst/probe", b"p")
                    with lock:
                        return "ates/burst/probe" in got

                wait_until(routed, 30.0, poll_s=0.1, what=f"a route to the subscriber (trial {trial})")
                with lock:
                    got.clear()
                for i in range(2000):
                    pub.publish_raw(f"ates/burst/k{i % 20}", b"y" * 300)
                pub.close()
                wait_until(lambda: _burst(got, lock) >= 2000, 10.0, what=f"2000 samples (trial {trial})")
                assert _burst(got, lock) == 2000
        finally:
            sub.close()

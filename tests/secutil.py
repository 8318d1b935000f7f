"""Helpers for the security tests: a secure scenario copy, attacker sessions with short timeouts."""

from __future__ import annotations

import json
import re
from pathlib import Path

from grid.protocol.scenario import scenario_path


def secure_scenario(tmp: Path, name: str, periods: int, **security) -> Path:
    """The shipped ``secure`` scenario with another name, period count and [security] values."""
    text = scenario_path("secure").read_text()
    text = re.sub(r"^name = .*$", f'name = "{name}"', text, count=1, flags=re.M)
    text = re.sub(r"^periods = \d+$", f"periods = {periods}", text, count=1, flags=re.M)
    for k, v in security.items():
        text = re.sub(rf"^{k} = .*$", f"{k} = {json.dumps(v)}", text, count=1, flags=re.M)
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def open_session(conf: dict, endpoint: str, timeout_ms: int = 2000):
    """A Zenoh client session from a config dict; raises when the router refuses it."""
    import zenoh

    c = zenoh.Config.from_json5(json.dumps(conf))
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    c.insert_json5("connect/timeout_ms", str(timeout_ms))
    return zenoh.open(c)


def put_and_flush(session, key: str, payload: bytes) -> None:
    """Put (reliable, blocking) and wait until the router has read it (a query behind it)."""
    import zenoh

    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    pub.put(payload)
    for _ in session.get(f"ates/_flush/{session.zid()}", timeout=3.0):
        pass
    pub.undeclare()


def names_of_others(payload: bytes | str, others: set[str]) -> list[str]:
    """Where a message names another building (its id, or a well id ``<id>-...``): the JSON paths of
    every such dict key or string value, the sender included. A ``Clock``'s ``agents`` (who takes
    part, public) do not count. An unreadable payload is one finding of its own."""
    try:
        doc = json.loads(payload)
    except ValueError:
        return ["<not JSON>"]

    def other(s: str) -> bool:
        return any(s == b or s.startswith(b + "-") for b in others)

    hits: list[str] = []

    def walk(x, path: str) -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                if other(str(k)):
                    hits.append(f"{path}/{k} (key)")
                walk(v, f"{path}/{k}")
        elif isinstance(x, list):
            for i, v in enumerate(x):
                walk(v, f"{path}/{i}")
        elif isinstance(x, str) and other(x):
            if not (isinstance(doc, dict) and doc.get("msg_type") == "Clock" and path.startswith("/agents/")):
                hits.append(path)

    walk(doc, "")
    return hits

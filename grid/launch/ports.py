"""The router's port: a ``--port`` that is taken is refused before any process starts."""

from __future__ import annotations

import socket

from grid.errors import ConfigError


def port_taken(port: int, host: str = "127.0.0.1") -> bool:
    """Is ``host:port`` already bound by someone (a listener or any other socket)?"""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def check_port(port: int | None) -> int:
    """The port the router is to bind: ``port`` when it is a free TCP port on loopback, 0 (the OS picks) without one."""
    if port is not None:
        if not 0 < int(port) < 65536:
            raise ConfigError("--port", port, "a TCP port in [1, 65535]")
        if port_taken(int(port)):
            raise ConfigError("--port", port, "a free port on 127.0.0.1 (this one is taken)")
    return int(port or 0)

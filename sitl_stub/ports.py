"""Loopback port helpers shared by the demo, the benchmarks and the tests."""
from __future__ import annotations

import socket


def free_udp_port() -> int:
    """A UDP port free right now on 127.0.0.1 (a tiny race remains: prefer binding port 0)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port

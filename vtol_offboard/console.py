"""The operator's console: lines put from anywhere in the daemon without blocking (a bounded
deque), printed by the daemon's console task with the ``[vtol-offboard]`` prefix.  Part of the
shell: it is the one place that writes to the terminal."""
from __future__ import annotations

import collections
import sys


class Console:
    """Lines for the operator; ``put`` never blocks, a task prints them."""

    def __init__(self, stream=None, prefix="vtol-offboard"):
        self.q = collections.deque(maxlen=1000)
        self.stream = stream or sys.stdout
        self.prefix = prefix

    def put(self, text):
        self.q.append(text)

    def flush(self):
        while self.q:
            try:
                print(f"[{self.prefix}] {self.q.popleft()}", file=self.stream, flush=True)
            except Exception:  # noqa: BLE001 - a closed terminal must not stop the flight
                self.q.clear()

"""Regenerate logs/samples/synthetic-flight.mcap (+ .tlog): an ideal-vehicle flight, not the SITL.

    python logs/samples/make_synthetic_sample.py

Take-off to 3 m, a 5 m / 2 m / -1 m step, hold; 10 s at 250 Hz, 1.9 MB with the tlog.  It is synthetic
(``vtol_offboard.review.synthetic``, metadata ``synthetic = true``); a SITL sample recorded by
the daemon replaces it later.
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
from vtol_offboard.review.synthetic import record_synthetic_flight  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
for ext in (".mcap", ".tlog"):
    path = os.path.join(HERE, "synthetic-flight" + ext)
    if os.path.exists(path):
        os.remove(path)
wps = [(0.0, (0.0, 0.0, 0.0)), (0.5, (0.0, 0.0, -3.0)), (3.0, (5.0, 2.0, -4.0)), (8.0, (5.0, 2.0, -4.0))]
print(record_synthetic_flight(HERE, duration=10.0, waypoints=wps, noise=0.0, seed=1))

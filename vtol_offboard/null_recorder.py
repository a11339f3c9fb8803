"""The recorder when there is none (``--no-record``): every method of ``recording.FlightRecorder``
the daemon calls, doing nothing; and ``make_recorder``, which picks one of the two."""
from __future__ import annotations


class NullRecorder:
    path = None
    dropped = 0

    def mavlink_in(self, msg, t_ns=None, vehicle_s=None): pass
    def mavlink_out(self, msg, t_ns=None, vehicle_s=None): pass
    def controller_state(self, fields, t_ns=None, vehicle_s=None): pass
    def event(self, level, text, t_ns=None, vehicle_s=None): pass
    def phase(self, name, t_ns=None, vehicle_s=None): pass
    def metadata(self, name, data): pass
    def close(self, timeout=30.0): pass


def make_recorder(log_dir, metadata):
    if log_dir is None:
        return NullRecorder()
    try:
        from .recording import FlightRecorder
    except ImportError:  # pragma: no cover - the recorder is part of the package
        return NullRecorder()
    return FlightRecorder(log_dir, metadata=metadata)

"""Reviewing recorded flights: metrics, the ten-second table, plots, comparison, export, replay.

    from vtol_offboard.review import FlightLog, build_report, format_table
    log = FlightLog.open("logs/flight-20250101-120000.mcap")
    print(format_table(build_report(log)))

``metrics`` holds the pure functions (arrays in, numbers out); ``logfile`` reads the MCAP;
``report`` assembles and formats; ``plots``, ``export`` and ``replay`` do what they say;
``synthetic`` records an ideal-vehicle flight to try it all on.
"""
from .logfile import FlightLog, LogError
from .report import build_report, flight_data, format_comparison, format_table, to_json

__all__ = ["FlightLog", "LogError", "build_report", "flight_data", "format_table",
           "format_comparison", "to_json"]

"""The log's "vtol-offboard" metadata record: what a replay and a review read about the flight.

Owns:

- the record at the start (``initial``): the configuration, the URL, the waypoints, landing and
  dry run, the gains (replay reads "gains"), the settling band, the position source, the
  configured home and r1 when known;
- the record written again once r1 is known or the home changed (``with_r1``).  MCAP metadata
  is write-once per record and readers keep the last record of a name, so the record is
  written again, complete, with r1 added (replay reads "r1" and "r1_source");
- the console's opening lines (``startup_lines``), which say the same things.

Pure: the recorder's start time is an argument; the daemon writes.
"""
from __future__ import annotations


def initial(cfg, url, waypoints, *, land, dry_run, settling, home=None, r1=None, r1_source=None) -> dict:
    meta = {
        "config": repr(cfg), "url": url, "waypoints": [w.__dict__ for w in waypoints],
        "land": land, "dry_run": dry_run, "gains": dict(cfg.gains.__dict__),
        "settling": {"band_frac": settling.band_frac, "band_min_m": settling.band_min},
        "position_source": cfg.position.source}
    if home is not None:
        meta["home"] = home.as_dict()
    if r1 is not None:
        meta["r1"] = list(r1)
        meta["r1_source"] = r1_source
    return meta


def with_r1(meta: dict, r1, r1_source, *, force=False, started=None) -> dict | None:
    """Put r1 and its source into ``meta``; the complete record to write, None when r1 is
    already there unchanged (and not ``force``).  ``started``: the recorder's start time
    (a ``datetime``), None for a recorder without one (the daemon adds the package versions)."""
    if meta.get("r1") == list(r1) and not force:
        return None
    meta["r1"] = [float(x) for x in r1]
    meta["r1_source"] = r1_source
    full = dict(meta)
    if started is not None:
        full["start_time_utc"] = started.isoformat()
        full["nonfinite_floats"] = "null"
    return full


def startup_lines(cfg, where: str, rec_path, r1, r1_source) -> list:
    """The console's opening lines (severity info): where the daemon listens, where it records,
    the position source, and r1 when it is already known."""
    from .flight_summary import position_source_text
    lines = [f"listening on {where} as system {cfg.link.system_id} component "
             f"{cfg.link.component_id}; waiting for the autopilot heartbeat"]
    if rec_path:
        lines.append(f"recording to {rec_path}")
    lines.append(f"position source: {position_source_text(cfg.position.source)}"
                 + ("; failsafe and hand-over: land (the autopilot may have no position to hold)"
                    if cfg.position.source == "gps" else ""))
    if r1 is not None:
        lines.append(f"r1 from the {r1_source}: N {r1[0]:.4f} E {r1[1]:.4f} D {r1[2]:.4f}")
    return lines


def versions() -> dict | None:
    """The package versions for the log's metadata (``recording.recorder._versions``); None if
    they cannot be read (a nicety, never a reason to fail)."""
    try:
        from .recording.recorder import _versions
        return _versions()
    except Exception:  # noqa: BLE001
        return None

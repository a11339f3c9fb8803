"""The home point: where r1 comes from (the World Magnetic Model there) and, with
``position.source = "global"``, the NED origin.  Pure: messages and times in, one decision out.

Rules (issue 12; what the real stacks send is in docs/ardupilot.md, "Position and home"):

1. The configuration overrides everything: ``magfield.vector`` is r1 itself (the service does
   not ask for a home then, unless ``position.source = "global"`` needs an origin), and
   ``magfield.home_lat_deg`` / ``home_lon_deg`` / ``home_alt_m`` is the home (``configured``).
2. HOME_POSITION (242) is preferred: the first one with latitude and longitude not both 0 is
   the home, whenever it comes before a decision.
3. GLOBAL_POSITION_INT (33) is the fallback, and only a valid one: latitude and longitude not
   both 0, the latest GPS_RAW_INT (24) with ``fix_type`` >= 3 (3D or better), and no
   HOME_POSITION for ``wait_s`` after both (a) that valid fix began and (b) the home became the
   only thing the daemon still waits for (``update(t, ready=True)``).  A fix lost, or a
   position at 0, 0, starts that wait again.
4. Nothing else, ever: before one of these there is no home, so no r1 and no arming.

The decision is latched: a HOME_POSITION that comes after a GLOBAL_POSITION_INT decision is kept
in ``late`` (for the operator), not used, because the controller and the NED origin already use
the first.  Times ``t`` are the service's watchdog clock in seconds.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass

GPS_FIX_3D = 3
FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D fix", 3: "3D fix", 4: "DGPS fix", 5: "RTK float",
             6: "RTK fixed", 7: "static fix", 8: "PPP fix"}

HOME_POSITION = "HOME_POSITION"
GLOBAL_POSITION_INT = "GLOBAL_POSITION_INT"
CONFIGURATION = "configuration"


def fix_name(fix_type) -> str:
    return FIX_NAMES.get(int(fix_type), f"fix type {int(fix_type)}")


@dataclass(frozen=True)
class Home:
    """A decided home: geodetic degrees and metres AMSL, the message it came from, and how it
    qualified (``detail``)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    source: str          # HOME_POSITION | GLOBAL_POSITION_INT | configuration
    detail: str = ""

    @property
    def geo(self) -> tuple:
        return (self.lat_deg, self.lon_deg, self.alt_m)

    @property
    def where(self) -> str:
        """e.g. "HOME_POSITION 47.39774, 8.54559, 488 m" (what the console and the log say)."""
        name = "the configured home" if self.source == CONFIGURATION else self.source
        text = f"{name} {self.lat_deg:.5f}, {self.lon_deg:.5f}, {self.alt_m:.0f} m"
        return f"{text} ({self.detail})" if self.detail else text

    def as_dict(self) -> dict:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "alt_m": self.alt_m,
                "source": self.source, "detail": self.detail}


class HomeSelector:
    """Feed ``on_home_position`` / ``on_gps_raw`` / ``on_global`` (raw MAVLink integers) and call
    ``update(t, ready)``; ``home`` is the decision (None until then), ``waiting(why, t)`` says
    what is still missing."""

    def __init__(self, wait_s: float = 3.0):
        self.wait_s = float(wait_s)
        self.home: Home | None = None
        self.late: Home | None = None            # a HOME_POSITION after a fallback decision
        self.rejected = collections.Counter()    # what was refused, by kind
        self._fix = None            # (fix_type, satellites) of the latest GPS_RAW_INT
        self._global = None         # (lat, lon, alt) degrees / m of the latest GLOBAL_POSITION_INT
        self._global_zero = False
        self._valid_since = None    # t of the first valid GLOBAL_POSITION_INT of the current run
        self._ready_since = None    # t since which only the home is missing

    @classmethod
    def configured(cls, lat_deg: float, lon_deg: float, alt_m: float, wait_s: float = 3.0) -> "HomeSelector":
        sel = cls(wait_s)
        sel.home = Home(float(lat_deg), float(lon_deg), float(alt_m), CONFIGURATION,
                        "magfield.home_lat_deg, home_lon_deg, home_alt_m")
        return sel

    @property
    def decided(self) -> bool:
        return self.home is not None

    # ------------------------------------------------------------------ inputs
    def on_home_position(self, t: float, lat_e7: int, lon_e7: int, alt_mm: int) -> Home | None:
        """HOME_POSITION: the home if none is decided yet (returned), else kept as ``late``."""
        if int(lat_e7) == 0 and int(lon_e7) == 0:
            self.rejected["HOME_POSITION at 0, 0"] += 1
            return None
        h = Home(int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3, HOME_POSITION)
        if self.home is None:
            self.home = h
            return h
        if self.home.source == GLOBAL_POSITION_INT and self.late is None:
            self.late = h
        return None

    def on_gps_raw(self, t: float, fix_type: int, satellites: int) -> None:
        self._fix = (int(fix_type), int(satellites))
        if self._fix[0] < GPS_FIX_3D:
            self._valid_since = None
        elif self._valid_since is None and self._fallback_valid():
            self._valid_since = t

    def on_global(self, t: float, lat_e7: int, lon_e7: int, alt_mm: int) -> None:
        self._global_zero = int(lat_e7) == 0 and int(lon_e7) == 0
        self._global = (int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3)
        if self._global_zero:
            self.rejected["GLOBAL_POSITION_INT at 0, 0"] += 1
        if self._fallback_valid():
            if self._valid_since is None:
                self._valid_since = t
        else:
            self._valid_since = None

    def update(self, t: float, ready: bool) -> Home | None:
        """Decide the fallback when its wait is over; returns the home when decided now.
        ``ready``: everything else the daemon needs to start is there (the wait for
        HOME_POSITION counts only from then)."""
        if self.home is not None:
            return None
        if not ready:
            self._ready_since = None
            return None
        if self._ready_since is None:
            self._ready_since = t
        if self._valid_since is None or not self._fallback_valid():
            return None
        if t - max(self._valid_since, self._ready_since) < self.wait_s:
            return None
        fix, sats = self._fix
        lat, lon, alt = self._global
        self.home = Home(lat, lon, alt, GLOBAL_POSITION_INT,
                         f"GPS {fix_name(fix)}, {sats} satellites; no HOME_POSITION within {self.wait_s:g} s")
        return self.home

    # ------------------------------------------------------------------ state
    def _fallback_valid(self) -> bool:
        return (self._global is not None and not self._global_zero
                and self._fix is not None and self._fix[0] >= GPS_FIX_3D)

    def waiting(self, why: str, t: float | None = None) -> str:
        """What is still missing, and why: the sequencer's periodic wait note, e.g.
        "HOME_POSITION or a 3D GPS fix (for the World Magnetic Model r1); GLOBAL_POSITION_INT
        is at 0, 0 (no fix yet)"."""
        if self.home is not None:
            return ""
        head = f"HOME_POSITION or a 3D GPS fix ({why})" if why else "HOME_POSITION or a 3D GPS fix"
        fix = self._fix
        fix_ok = fix is not None and fix[0] >= GPS_FIX_3D
        parts = []
        if self._global is None:
            parts.append("no GLOBAL_POSITION_INT yet")
        elif self._global_zero:
            parts.append("GLOBAL_POSITION_INT is at 0, 0" + ("" if fix_ok else " (no fix yet)"))
        if fix is None:
            parts.append("no GPS_RAW_INT yet")
        elif not fix_ok:
            parts.append(f"GPS_RAW_INT: {fix_name(fix[0])}, {fix[1]} satellites")
        if self._fallback_valid():
            lat, lon, _ = self._global
            text = (f"GPS {fix_name(fix[0])}, {fix[1]} satellites at {lat:.5f}, {lon:.5f}: "
                    f"GLOBAL_POSITION_INT is used if HOME_POSITION does not come")
            if t is not None and self._ready_since is not None and self._valid_since is not None:
                start = max(self._valid_since, self._ready_since)
                text += f" within {max(0.0, self.wait_s - (t - start)):.0f} s"
            else:
                text += f" within {self.wait_s:g} s once nothing else is missing"
            parts.append(text)
        for kind, n in sorted(self.rejected.items()):
            if kind.startswith("HOME_POSITION"):
                parts.append(f"{n} HOME_POSITION at 0, 0 refused")
        return "; ".join([head] + parts)

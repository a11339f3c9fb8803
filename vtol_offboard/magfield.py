"""The Earth's magnetic field r1 at the site, in NED, from the World Magnetic Model.

The law (eq. (35)) needs r1, the inertial (local NED) field that the magnetometer measures in
the body frame as b1 = R r1 (eq. (12) context, ``docs/frames.md``).  Only its direction
matters (the controller normalises it), but it is returned in gauss, the unit of MAVLink's
HIGHRES_IMU ``xmag..zmag``, so a simulated magnetometer can use it as is.

The World Magnetic Model comes from ``pygeomag`` (a port of NOAA's WMM code).  Its units, as
checked against NOAA's published WMM2025 test values (tests/test_magfield.py):
- input altitude in **km** above the WGS-84 ellipsoid (MSL is within the model's accuracy);
- output X (north), Y (east), Z (vertical, positive **down**) in **nT**; 1 gauss = 1e5 nT;
- inclination I (positive down) and declination D (positive east) in degrees.
So NED = (X, Y, Z) exactly, and r1 [gauss] = (X, Y, Z) * 1e-5.

Pure functions; the coefficient file is read per call (about 0.5 ms), no module state.
"""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

NT_PER_GAUSS = 1e5


def decimal_year(date) -> float:
    """Decimal year of a ``datetime.date``/``datetime.datetime`` or a number (returned as is).

    A datetime with a timezone is converted to UTC first.  2025-07-02 is 2025.5.
    """
    if isinstance(date, (int, float)) and not isinstance(date, bool):
        return float(date)
    if isinstance(date, _dt.datetime):
        if date.tzinfo is not None:
            date = date.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        start = _dt.datetime(date.year, 1, 1)
        end = _dt.datetime(date.year + 1, 1, 1)
        return date.year + (date - start).total_seconds() / (end - start).total_seconds()
    if isinstance(date, _dt.date):
        start = _dt.date(date.year, 1, 1)
        end = _dt.date(date.year + 1, 1, 1)
        return date.year + (date - start).days / (end - start).days
    raise TypeError(f"date must be a datetime.date, datetime.datetime or decimal year, got {date!r}")


@dataclass(frozen=True)
class FieldResult:
    """One WMM evaluation: r1 in NED [gauss], inclination and declination [deg], model name."""

    r1_ned: tuple
    inclination_deg: float
    declination_deg: float
    total_gauss: float
    model: str


def wmm_field(lat_deg: float, lon_deg: float, alt_m: float, date, *,
              allow_outside_lifespan: bool = False) -> FieldResult:
    """The WMM field at geodetic latitude/longitude [deg], altitude [m] and date.

    ``date``: ``datetime.date``/``datetime.datetime`` or decimal year.  The coefficient set is
    the one whose 5-year life span holds the date; outside every set a ``ValueError`` is
    raised unless ``allow_outside_lifespan`` (then the newest set is extrapolated, as NOAA's
    own software does on request).
    """
    from pygeomag import GeoMag  # imported here: keep `import vtol_offboard` light

    lat, lon, alt_m = float(lat_deg), float(lon_deg), float(alt_m)
    for name, x in (("lat_deg", lat), ("lon_deg", lon), ("alt_m", alt_m)):
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {x!r}")
    if not -90.0 <= lat <= 90.0:
        raise ValueError(f"latitude must be in [-90, 90] deg, got {lat}")
    lon = (lon + 180.0) % 360.0 - 180.0
    year = decimal_year(date)
    gm = GeoMag(base_year=year)  # loads lazily: an uncovered year raises in calculate()
    try:
        res = gm.calculate(glat=lat, glon=lon, alt=alt_m / 1000.0, time=year)
    except ValueError as exc:
        if not allow_outside_lifespan:
            raise ValueError(f"no World Magnetic Model covers the date {year:.3f} ({exc}); pass "
                             f"allow_outside_lifespan=True to extrapolate, or give r1 explicitly") from exc
        gm = GeoMag()  # the newest coefficients shipped, extrapolated
        res = gm.calculate(glat=lat, glon=lon, alt=alt_m / 1000.0, time=year,
                           allow_date_outside_lifespan=True)
    r1 = (res.x / NT_PER_GAUSS, res.y / NT_PER_GAUSS, res.z / NT_PER_GAUSS)
    return FieldResult(r1, float(res.i), float(res.d), float(res.f) / NT_PER_GAUSS, gm.model)


def r1_ned(lat_deg: float, lon_deg: float, alt_m: float, date, **kwargs) -> tuple:
    """r1 = (N, E, D) in gauss from the World Magnetic Model; see ``wmm_field``.

    >>> n, e, d = r1_ned(45.0, -75.0, 100.0, 2026.0)   # Ottawa: about 69 deg inclination
    >>> round(math.degrees(math.atan2(d, math.hypot(n, e))))
    69
    """
    return wmm_field(lat_deg, lon_deg, alt_m, date, **kwargs).r1_ned


def field_from_inclination(inclination_deg: float, declination_deg: float = 0.0,
                           total_gauss: float = 0.5) -> tuple:
    """An r1 (N, E, D) [gauss] of the given inclination (positive down) and declination."""
    i, d = math.radians(inclination_deg), math.radians(declination_deg)
    h = total_gauss * math.cos(i)
    return (h * math.cos(d), h * math.sin(d), total_gauss * math.sin(i))


def inclination_deg(r1) -> float:
    """Inclination (deg, positive when the field points down) of an NED field vector."""
    n, e, d = (float(c) for c in r1)
    return math.degrees(math.atan2(d, math.hypot(n, e)))


@dataclass(frozen=True)
class MagneticField:
    """Configuration of r1: an explicit NED vector, or the WMM at the home position.

    ``MagneticField(vector=(0.2, 0.0, 0.45))`` overrides the model (e.g. a field measured on
    site, or a test); otherwise ``home_lat_deg``/``home_lon_deg``/``home_alt_m`` and ``date``
    (default: today, UTC) select the WMM value.  ``resolve()`` returns r1 in NED.
    """

    vector: tuple | None = None
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    home_alt_m: float = 0.0
    date: object = None

    def resolve(self) -> tuple:
        if self.vector is not None:
            v = tuple(float(c) for c in self.vector)
            if len(v) != 3 or not all(math.isfinite(c) for c in v) or math.hypot(*v) == 0.0:
                raise ValueError(f"explicit r1 must be a finite non-zero 3-vector, got {self.vector!r}")
            return v
        if self.home_lat_deg is None or self.home_lon_deg is None:
            raise ValueError("MagneticField needs either an explicit vector or the home latitude "
                             "and longitude for the World Magnetic Model")
        date = self.date if self.date is not None else _dt.datetime.now(_dt.timezone.utc)
        return r1_ned(self.home_lat_deg, self.home_lon_deg, self.home_alt_m, date)

"""r1 from the World Magnetic Model: units (nT -> gauss, m -> km), NED order, overrides."""
import datetime
import math

import pytest

from vtol_offboard.magfield import (MagneticField, decimal_year, field_from_inclination,
                                    inclination_deg, r1_ned, wmm_field)

# NOAA's published WMM2025 test values (WMM2025_TEST_VALUES.txt):
# year, height km, lat, lon, X, Y, Z [nT], I, D [deg]
WMM2025_TEST_VALUES = [
    (2025.0, 0.0, 80.0, 0.0, 6521.6, 145.9, 54791.5, 83.21, 1.28),
    (2025.0, 0.0, 0.0, 120.0, 39677.8, -109.6, -10580.2, -14.93, -0.16),
    (2025.0, 0.0, -80.0, 240.0, 6117.5, 15751.9, -52022.5, -72.00, 68.78),
    (2025.0, 100.0, 80.0, 0.0, 6216.0, 92.4, 52598.8, 83.26, 0.85),
    (2027.5, 0.0, 0.0, 120.0, 39701.6, -167.4, -10381.8, -14.65, -0.24),
    (2027.5, 100.0, -80.0, 240.0, 5984.0, 14760.1, -49317.7, -72.10, 67.93),
]


@pytest.mark.parametrize("row", WMM2025_TEST_VALUES)
def test_matches_noaa_test_values(row):
    year, h_km, lat, lon, x, y, z, inc, dec = row
    res = wmm_field(lat, lon, h_km * 1000.0, year)
    n, e, d = res.r1_ned
    # gauss -> nT; the table is rounded to 0.1 nT and 0.01 deg
    assert n * 1e5 == pytest.approx(x, abs=0.2)
    assert e * 1e5 == pytest.approx(y, abs=0.2)
    assert d * 1e5 == pytest.approx(z, abs=0.2)
    assert res.inclination_deg == pytest.approx(inc, abs=0.01)
    assert res.declination_deg == pytest.approx(dec, abs=0.01)
    assert inclination_deg(res.r1_ned) == pytest.approx(inc, abs=0.01)


def test_mid_northern_latitude_inclination_about_70_deg():
    # Toronto, Munich-ish latitudes, at 200 m: about 70 deg down, ~0.5 gauss
    for lat, lon in ((43.7, -79.4), (48.1, 11.6)):
        r1 = r1_ned(lat, lon, 200.0, datetime.date(2026, 6, 1))
        assert 60.0 < inclination_deg(r1) < 75.0
        assert 0.4 < math.hypot(*r1) < 0.6
        assert r1[0] > 0.15 and r1[2] > 0.3  # points north and down: NED order


def test_decimal_year():
    assert decimal_year(datetime.date(2025, 1, 1)) == 2025.0
    assert decimal_year(datetime.datetime(2024, 7, 2)) == pytest.approx(2024.5, abs=2e-3)
    assert decimal_year(2026.25) == 2026.25
    with pytest.raises(TypeError):
        decimal_year("2025")


def test_outside_lifespan_is_an_error_unless_allowed():
    with pytest.raises(ValueError, match="no World Magnetic Model"):
        r1_ned(45.0, 0.0, 0.0, 2040.0)
    r1 = r1_ned(45.0, 0.0, 0.0, 2031.0, allow_outside_lifespan=True)
    assert 55.0 < inclination_deg(r1) < 70.0


def test_magnetic_field_config_explicit_overrides_model():
    assert MagneticField(vector=(0.2, 0.0, 0.45), home_lat_deg=0.0, home_lon_deg=0.0).resolve() == (0.2, 0.0, 0.45)
    wmm = MagneticField(home_lat_deg=45.0, home_lon_deg=-75.0, home_alt_m=100.0, date=2026.0).resolve()
    assert wmm == r1_ned(45.0, -75.0, 100.0, 2026.0)
    assert len(MagneticField(home_lat_deg=45.0, home_lon_deg=-75.0).resolve()) == 3  # today
    with pytest.raises(ValueError):
        MagneticField().resolve()
    with pytest.raises(ValueError):
        MagneticField(vector=(0.0, 0.0, 0.0)).resolve()


def test_field_from_inclination_roundtrip():
    for inc in (45.0, 70.0, -30.0):
        r1 = field_from_inclination(inc, 5.0, 0.5)
        assert inclination_deg(r1) == pytest.approx(inc)
        assert math.hypot(*r1) == pytest.approx(0.5)

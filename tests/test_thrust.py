"""u_t <-> normalised thrust: anchored at hover, clipped, saturation reported."""
import math

import pytest

from vtol_offboard.gains import GRAVITY as g
from vtol_offboard.thrust import ThrustModel


@pytest.mark.parametrize("model", ["linear", "quadratic"])
def test_hover_throttle_at_g_and_round_trip(model):
    tm = ThrustModel(hover_thrust=0.38, model=model)
    assert tm.normalised(g) == (pytest.approx(0.38), False)
    for u_t in (0.5, 3.0, 9.0, 14.0):
        th, sat = tm.normalised(u_t)
        assert not sat
        assert tm.acceleration(th) == pytest.approx(u_t)


def test_linear_and_quadratic_shapes():
    lin, quad = ThrustModel(0.5), ThrustModel(0.5, model="quadratic")
    assert lin.normalised(g / 2)[0] == pytest.approx(0.25)
    assert quad.normalised(g / 4)[0] == pytest.approx(0.25)


def test_clipping_counts_as_saturation_and_nan_is_zero():
    tm = ThrustModel(0.5)
    assert tm.normalised(3 * g) == (1.0, True)
    assert tm.normalised(-1.0) == (0.0, True)
    assert tm.normalised(math.nan) == (0.0, True)
    assert tm.normalised(math.inf) == (0.0, True)


@pytest.mark.parametrize("kwargs, fragment", [
    (dict(hover_thrust=0.0), "hover_thrust"), (dict(hover_thrust=1.2), "hover_thrust"),
    (dict(model="cubic"), "thrust model"),
])
def test_bad_configuration_is_named(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        ThrustModel(**kwargs)

"""Flat-earth geodetic <-> NED conversion (wavehil.app.gcs.geo) for mission items."""

from __future__ import annotations

import math

import pytest

from wavehil.app.gcs.geo import DEFAULT_HOME, geodetic_to_ned, ned_to_geodetic

HOME = DEFAULT_HOME


# --------------------------------------------------------------------------- geodetic_to_ned
@pytest.mark.parametrize("home", [HOME, (0.0, 0.0, 0.0), (-33.9, 151.2, 20.0), (60.0, -179.99, 5.0)])
@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (10.0, -20.0, -5.0), (-4000.0, 2500.0, 100.0)])
def test_geodetic_to_ned_inverts_ned_to_geodetic(home, ned):
    # tolerance 1e-6 m: both are closed forms in double precision (a degree is 1.1e5 m, its last bit 1e-9 m)
    back = geodetic_to_ned(*ned_to_geodetic(*ned, home=home), home=home)
    assert back == pytest.approx(ned, abs=1e-6)


def test_geodetic_to_ned_takes_longitude_the_short_way_round():
    home = (0.0, 179.9999, 0.0)
    n, e, d = geodetic_to_ned(0.0, -179.9999, 0.0, home)
    # 0.0002° of longitude at the equator is 22.3 m east, not 40 000 km west (tolerance 0.1 m: rounding only)
    assert e == pytest.approx(math.radians(0.0002) * 6378137.0, abs=0.1)
    assert n == 0.0 and d == 0.0

"""Where the GCS sees the vehicle and where the bridge talks to it.

The flat-earth conversion of the loop's NED position around a geodetic home (both ways:
:func:`ned_to_geodetic` for telemetry, :func:`geodetic_to_ned` for mission items), the
``LAT,LON,ALT`` home text and the ``udp:`` / ``udpin:`` endpoint text.
"""

from __future__ import annotations

import math

__all__ = [
    "DEFAULT_HOME",
    "EARTH_RADIUS_M",
    "geodetic_to_ned",
    "ned_to_geodetic",
    "parse_endpoint",
    "parse_home",
    "shifted_home",
]

#: PX4 SITL's default home (lat °, lon °, alt m AMSL).
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
#: Radius of the flat-earth conversion (WGS-84 equatorial radius): 1 m north = 8.983e-6° latitude.
EARTH_RADIUS_M = 6378137.0


def ned_to_geodetic(n: float, e: float, d: float, home=DEFAULT_HOME) -> tuple[float, float, float]:
    """Flat-earth NED [m] around ``home`` -> (lat °, lon °, alt m AMSL).

    ``lat = lat0 + n/R``, ``lon = lon0 + e/(R cos lat0)``, ``alt = alt0 - d``
    with R = :data:`EARTH_RADIUS_M`; good to well below a metre within the
    geofence (tens of metres) away from the poles.
    """
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(n / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - d


def geodetic_to_ned(lat: float, lon: float, alt: float, home=DEFAULT_HOME) -> tuple[float, float, float]:
    """(lat °, lon °, alt m AMSL) -> flat-earth NED [m] around ``home``; the inverse of :func:`ned_to_geodetic`.

    ``n = R (lat - lat0)``, ``e = R cos(lat0) (lon - lon0)`` (angles in radians),
    ``d = alt0 - alt``.  The longitude difference is taken the short way round
    (a home at 179.9° and a point at -179.9° are 0.2° apart, not 359.8°).
    """
    lat0, lon0, alt0 = home
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    n = math.radians(lat - lat0) * EARTH_RADIUS_M
    e = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return n, e, alt0 - alt


def shifted_home(origin, offset_ned) -> tuple[float, float, float]:
    """The geodetic home of a vehicle whose home is ``offset_ned`` (N, E, D [m]) from ``origin`` in the fleet frame.

    Flat earth around ``origin`` (:func:`ned_to_geodetic`); the vehicle's own positions are then
    converted around the result, so a fleet position home + local lands where the flat earth of
    ``origin`` puts it to within the conversion's curvature term (millimetres for homes tens of
    metres apart)."""
    n, e, d = (float(x) for x in offset_ned)
    return ned_to_geodetic(n, e, d, parse_home(origin))


def parse_home(text) -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` (°, °, m AMSL) -> tuple; ValueError saying what is wrong."""
    if isinstance(text, (tuple, list)):
        parts = list(text)
    else:
        parts = str(text).split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(f"home must be LAT,LON,ALT (degrees, degrees, metres AMSL), got {text!r}") from None
    if not (math.isfinite(lat) and -89.0 <= lat <= 89.0):
        raise ValueError(f"home latitude must be in [-89, 89] degrees, got {lat!r}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"home longitude must be in [-180, 180] degrees, got {lon!r}")
    if not (math.isfinite(alt) and -1000.0 <= alt <= 10000.0):
        raise ValueError(f"home altitude must be in [-1000, 10000] m AMSL, got {alt!r}")
    return lat, lon, alt


def parse_endpoint(spec: str) -> tuple[str, str, int]:
    """``udp:HOST:PORT`` / ``udpout:`` (send to) or ``udpin:HOST:PORT`` (listen) -> (mode, host, port)."""
    if not isinstance(spec, str):
        raise ValueError(f"GCS endpoint must be text like udp:127.0.0.1:14550, got {spec!r}")
    scheme, _, rest = spec.strip().partition(":")
    host, _, port_text = rest.rpartition(":")
    scheme = scheme.lower()
    if scheme not in ("udp", "udpout", "udpin") or not host or not port_text:
        raise ValueError(
            f"GCS endpoint must be udp:HOST:PORT (send to a GCS) or udpin:HOST:PORT (listen), got {spec!r}"
        )
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"GCS endpoint port must be an integer, got {spec!r}") from None
    mode = "in" if scheme == "udpin" else "out"
    if not (0 <= port <= 65535) or (mode == "out" and port == 0):
        raise ValueError(f"GCS endpoint port out of range in {spec!r}")
    return mode, host.strip("[]"), port

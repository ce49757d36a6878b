"""Tests for wavehil.groundstation.trajectory, the one definition of the trajectory patterns."""

from __future__ import annotations

import numpy as np
import pytest

from wavehil.app.dashboard.waypoints import PRESET_DWELL_S, PRESET_POINTS, PRESETS, preset_waypoints
from wavehil.app.scenario import TRAJECTORY_KINDS, expand_trajectory
from wavehil.groundstation.trajectory import TrajectoryKind, lap_points, shape_point


@pytest.mark.parametrize(
    "name, kind",
    [
        ("square", TrajectoryKind.SQUARE),
        ("circle", TrajectoryKind.CIRCLE),
        ("figure8", TrajectoryKind.FIGURE8),
        ("figure-8", TrajectoryKind.FIGURE8),
        ("eight", TrajectoryKind.FIGURE8),
        (" Figure-8 ", TrajectoryKind.FIGURE8),
        (TrajectoryKind.CIRCLE, TrajectoryKind.CIRCLE),
    ],
)
def test_kind_parse_accepts_names_and_aliases(name, kind):
    assert TrajectoryKind.parse(name) is kind


@pytest.mark.parametrize("bad", ["zigzag", "", None, 8, "figure"])
def test_kind_parse_rejects_unknown(bad):
    with pytest.raises(ValueError, match="unknown trajectory"):
        TrajectoryKind.parse(bad)


def test_one_list_of_kinds_for_scenarios_and_dashboard():
    assert TRAJECTORY_KINDS == ("square", "circle", "figure8")
    assert tuple(PRESETS) == tuple(TrajectoryKind)
    assert set(PRESET_POINTS) == set(PRESET_DWELL_S) == set(TrajectoryKind)


def test_shape_conventions():
    # exact values (abs 1e-12: sin/cos of multiples of π/2 are not exactly 0 in float64)
    size = 4.0
    sq = lap_points("square", size, 4)
    np.testing.assert_allclose(
        sq, [(2, -2), (2, 2), (-2, 2), (-2, -2), (2, -2)], rtol=0, atol=1e-12
    )  # NW NE SE SW: side = size
    assert shape_point("square", 0.125, size) == pytest.approx((2.0, 0.0))  # mid north side
    circ = lap_points("circle", size, 4)
    np.testing.assert_allclose(
        circ, [(2, 0), (0, 2), (-2, 0), (0, -2), (2, 0)], rtol=0, atol=1e-12
    )  # diameter, N then E
    f8 = np.array(lap_points("figure8", size, 400))
    assert f8[0] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert f8[:, 0].max() == pytest.approx(size / 2) and f8[:, 0].min() == pytest.approx(-size / 2)  # long along N
    assert f8[:, 1].max() == pytest.approx(size / 4, rel=1e-4)  # half as wide along E
    assert f8[50, 0] > 0 and f8[50, 1] > 0  # starts heading NE
    assert shape_point("figure8", 1.25, size) == pytest.approx(shape_point("figure8", 0.25, size))  # phase mod 1


def test_lap_points_rejects_bad_count():
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="count"):
            lap_points("circle", 1.0, bad)


@pytest.mark.parametrize("kind", list(TrajectoryKind))
@pytest.mark.parametrize("size, centre", [(3.0, (1.0, -2.0, -1.5, 0.4)), (0.8, (-4.0, 7.5, -3.0, -1.2))])
def test_scenario_and_dashboard_fly_the_same_waypoints(kind, size, centre):
    # The dashboard preset (one waypoint per dwell) and a scenario trajectory with one lap of the
    # same length and step_s = dwell give the same points.  Tolerance 1e-12 m: the scenario's
    # phase is k·step/period, the dashboard's k/count, which can differ by one rounding.
    count, dwell = PRESET_POINTS[kind], PRESET_DWELL_S[kind]
    dash = preset_waypoints(kind, centre, size_m=size)
    assert dash[-1] == centre  # the dashboard returns to the centre
    n0, e0, d0, yaw0 = centre
    scen = expand_trajectory(
        kind.value, 5.0, size, count * dwell, altitude_m=-d0, center=(n0, e0), yaw=yaw0, laps=1, step_s=dwell
    )
    assert [t for t, _ in scen] == pytest.approx([5.0 + k * dwell for k in range(count + 1)])
    np.testing.assert_allclose([w for _, w in scen], dash[:-1], rtol=0, atol=1e-12)

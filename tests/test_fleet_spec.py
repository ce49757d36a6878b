"""The fleet description shared by ``sim`` and ``up`` (wavehil/app/fleet.py)."""

import pytest

from wavehil.app.fleet import MAX_VEHICLES, Fleet, Member, line_fleet
from wavehil.netem.model import LinkProfile


def test_line_fleet_spaces_homes_east_and_numbers_ids_from_the_first():
    f = line_fleet(4, 2.5, first_id=3)
    assert f.ids == (3, 4, 5, 6)
    assert [m.home for m in f.members] == [(0.0, 0.0, 0.0), (0.0, 2.5, 0.0), (0.0, 5.0, 0.0), (0.0, 7.5, 0.0)]
    assert f.member(5).to_fleet((1.0, 0.5, -1.0)) == (1.0, 5.5, -1.0)


@pytest.mark.parametrize(
    ("count", "spacing", "first", "needle"),
    [
        (0, 2.0, 1, "--vehicles"),
        (MAX_VEHICLES + 1, 2.0, 1, "--vehicles"),
        (2, 0.1, 1, "--spacing"),
        (2, float("nan"), 1, "--spacing"),
        (3, 2.0, 254, "255"),
    ],
)
def test_bad_fleet_flags_are_named(count, spacing, first, needle):
    with pytest.raises(ValueError, match=needle):
        line_fleet(count, spacing, first)


def test_duplicate_ids_and_bad_homes_are_refused():
    with pytest.raises(ValueError, match="given twice"):
        Fleet((Member(1), Member(2), Member(1)))
    with pytest.raises(ValueError, match="home"):
        Member(1, (0.0, float("inf"), 0.0))
    with pytest.raises(ValueError, match="1..255"):
        Member(0)


def test_a_fleet_survives_its_json_form():
    f = Fleet(
        (
            Member(1, setpoints=((0.0, (1.0, 0.0, -1.0, 0.0)),), up=LinkProfile(delay_ms=250.0, loss=0.1)),
            Member(
                2, (0.0, 2.0, 0.0), down=LinkProfile(blackouts=((5.0, 10.0),)), down_schedule=((3.0, {"loss": 0.2}),)
            ),
        )
    )
    assert Fleet.from_json(f.to_json()) == f
    with pytest.raises(ValueError, match="not a fleet"):
        Fleet.from_json('{"nothing": 1}')

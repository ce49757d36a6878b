"""wavehil.app.health.StallWatch: a process that is only late (stalled → back) versus one whose session is gone.

Pure bookkeeping on given monotonic times: every test drives it with exact binary times and
asserts the exact events.
"""

from __future__ import annotations

import math

import pytest

from wavehil.app.health import DEFAULT_STALL_AFTER_S, HealthEvent, StallWatch

ROLES = ("vehicle", "ground", "netem")


def watch(**kw) -> StallWatch:
    w = StallWatch(ROLES, **kw)
    w.presence(set(ROLES), 0.0)
    return w


def test_nothing_is_judged_before_a_role_is_first_heard():
    w = watch()
    assert w.poll(100.0) == []
    assert [w.state(r) for r in ROLES] == ["waiting"] * 3
    w.presence(set(), 101.0)  # a session that never sent anything ends: no "gone"
    assert w.poll(101.0) == [] and w.state("vehicle") == "waiting"
    w.presence(set(ROLES), 102.0)  # ... nor "returned"
    assert w.poll(102.0) == []
    w.heard("vehicle", 103.0)  # heard: judged from now on
    assert w.state("vehicle") == "running" and w.state("ground") == "waiting"
    assert w.poll(104.25) == [HealthEvent(104.25, "vehicle", "stalled", 1.25)]


def test_stalled_only_after_the_threshold_once_per_silence():
    w = watch()
    for role in ROLES:
        w.heard(role, 1.0)
    w.heard("ground", 2.0)
    w.heard("netem", 2.0)
    assert w.poll(2.0) == []  # exactly the threshold: not yet
    assert DEFAULT_STALL_AFTER_S == 1.0 and w.stall_after_s == 1.0
    events = w.poll(2.125)
    assert events == [HealthEvent(2.125, "vehicle", "stalled", 1.125)]
    assert events[0].text == "vehicle stalled (silent 1.1 s, session up)" and events[0].level == "warning"
    assert w.state("vehicle") == "stalled" and w.state("ground") == "running"
    assert w.poll(3.0) == [] and w.poll(50.0) == [
        HealthEvent(50.0, "ground", "stalled", 48.0),
        HealthEvent(50.0, "netem", "stalled", 48.0),
    ]
    assert w.poll(60.0) == []  # still silent: no second event
    assert w.counts["vehicle"]["stalls"] == 1


def test_back_reports_the_whole_silence():
    w = watch()
    w.heard("vehicle", 1.0)
    assert w.poll(2.5) == [HealthEvent(2.5, "vehicle", "stalled", 1.5)]
    w.heard("vehicle", 5.0)  # 4 s without a message, not the 3 s past the threshold
    (back,) = w.poll(5.0)
    assert back == HealthEvent(5.0, "vehicle", "back", 4.0)
    assert back.text == "vehicle back after 4.0 s stalled" and back.level == "ok"
    assert w.state("vehicle") == "running"
    w.heard("vehicle", 5.5)  # data flowing: nothing more
    assert w.poll(6.0) == []
    assert w.counts["vehicle"] == {"stalls": 1, "longest_stall_s": 4.0, "gone": 0}


def test_gone_only_when_the_session_is_lost():
    w = watch()
    w.heard("vehicle", 1.0)
    w.heard("ground", 1.0)
    assert w.poll(1000.0) == [
        HealthEvent(1000.0, "vehicle", "stalled", 999.0),
        HealthEvent(1000.0, "ground", "stalled", 999.0),
    ]
    assert w.state("vehicle") == "stalled"  # however long the silence: never "gone" by itself
    w.presence({"ground", "netem"}, 1001.0)  # the vehicle's token is lost
    (gone,) = w.poll(1001.0)
    assert gone == HealthEvent(1001.0, "vehicle", "gone")
    assert math.isnan(gone.seconds) and gone.text == "vehicle gone (session lost)" and gone.level == "error"
    assert w.state("vehicle") == "gone" and w.state("ground") == "stalled"
    w.heard("vehicle", 1001.5)  # a late message of the dead session: still gone
    assert w.poll(1002.0) == [] and w.state("vehicle") == "gone"
    w.presence(set(ROLES), 1003.0)  # restarted
    (returned,) = w.poll(1003.0)
    assert returned == HealthEvent(1003.0, "vehicle", "returned")
    assert returned.text == "vehicle session back" and returned.level == "ok"
    w.heard("vehicle", 1003.5)  # its first message: running, no "back"
    assert w.poll(1003.5) == [] and w.state("vehicle") == "running"
    w.presence({"vehicle", "ground"}, 1004.0)  # netem never heard: its loss is no event
    assert w.poll(1004.0) == []
    assert w.counts["vehicle"]["gone"] == 1 and w.counts["netem"]["gone"] == 0


def test_a_running_role_that_loses_its_session_is_gone_without_a_stall():
    w = watch()
    w.heard("netem", 1.0)
    w.presence({"vehicle", "ground"}, 1.5)
    assert w.poll(10.0) == [HealthEvent(1.5, "netem", "gone")]  # no "stalled" after it
    assert w.state("netem") == "gone"


def test_unknown_roles_are_ignored():
    w = watch()
    w.heard("dashboard", 1.0)
    w.presence(set(ROLES) | {"dashboard", "vehicle.running"}, 1.0)
    assert w.poll(10.0) == [] and "dashboard" not in w.summary()


def test_counts_and_summary():
    w = watch(stall_after_s=0.5)
    w.heard("vehicle", 0.0)
    w.heard("ground", 0.0)
    w.poll(0.75)
    w.heard("vehicle", 2.0)  # stalled 2 s
    w.poll(3.0)
    w.heard("vehicle", 3.25)  # stalled 1.25 s
    w.presence({"vehicle", "netem"}, 3.5)  # ground's session lost while stalled
    w.poll(3.5)
    assert w.summary() == {
        "vehicle": {"state": "running", "stalls": 2, "longest_stall_s": 2.0, "gone": 0},
        "ground": {"state": "gone", "stalls": 1, "longest_stall_s": 0.0, "gone": 1},
        "netem": {"state": "waiting", "stalls": 0, "longest_stall_s": 0.0, "gone": 0},
    }


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan])
def test_a_threshold_that_is_not_positive_raises(bad):
    with pytest.raises(ValueError, match="stall_after_s must be > 0"):
        StallWatch(ROLES, stall_after_s=bad)

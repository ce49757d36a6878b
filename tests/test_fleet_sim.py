"""A fleet in virtual time (issue #16): ``wavehil sim --vehicles N`` and wavehil.app.fleetsim.

Every test here runs in virtual time (deterministic); none asserts timing.
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from wavehil.app.cli import main
from wavehil.app.fleet import Fleet, Member, line_fleet, vehicle_seed
from wavehil.app.fleetsim import fleet_configs, member_config, merge_fleet_summaries, run_fleet
from wavehil.app.report import load_run
from wavehil.app.simulator import SimConfig, simulate
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import LoopConfig

STEP = ((1.0, (1.0, 0.5, -1.0, 0.3)),)
#: three vehicles, three networks: clean; 250 ms + 10 % loss; 500 ms + 20 % loss
LINKS = (LinkProfile(), LinkProfile(delay_ms=250.0, loss=0.1), LinkProfile(delay_ms=500.0, loss=0.2))
DURATION_S = 20.0


def _three(blackout_on_3: bool = False, duration_s: float = DURATION_S):
    members = []
    for k, link in enumerate(LINKS):
        if blackout_on_3 and k == 2:
            link = link.replace(blackouts=((8.0, 11.0),))
        members.append(Member(k + 1, (0.0, 2.0 * k, 0.0), up=link, down=link))
    fleet = Fleet(tuple(members))
    return fleet, fleet_configs(SimConfig(duration_s=duration_s, setpoints=STEP), fleet)


_RUNS: dict = {}


def _run_three(blackout_on_3: bool):
    """The three-vehicle fleet, once per session per variant (deterministic, so caching is exact)."""
    if blackout_on_3 not in _RUNS:
        fleet, configs = _three(blackout_on_3)
        _RUNS[blackout_on_3] = run_fleet(configs, fleet)
    return _RUNS[blackout_on_3]


def test_each_vehicle_flies_its_own_configuration():
    fleet, configs = _three()
    assert [c.vehicle_id for c in configs] == [1, 2, 3]
    assert [c.up for c in configs] == list(LINKS) and [c.down for c in configs] == list(LINKS)
    assert all(c.setpoints == STEP for c in configs)  # the command line's, in each vehicle's own frame
    seeds = [c.seed for c in configs]
    assert seeds[0] == 0 and len(set(seeds)) == 3  # the first keeps the run's seed, no two share one
    # a vehicle's seed depends on the run seed and its id, not on the fleet around it
    assert vehicle_seed(7, line_fleet(5), 4) == vehicle_seed(7, line_fleet(8), 4) != vehicle_seed(8, line_fleet(5), 4)
    # a member's own setpoints replace the fleet's; its missing links fall back to the fleet's
    own = Member(9, setpoints=((0.0, (0.0, 0.0, -2.0, 0.0)),))
    cfg = member_config(SimConfig(up=LINKS[1]), Fleet((Member(1), own)), own)
    assert cfg.setpoints == own.setpoints and cfg.up == LINKS[1] and cfg.vehicle_id == 9


def test_each_vehicle_flies_its_own_gusts_and_reads_its_own_noise():
    """Turbulence and sensor noise are seeded per vehicle as the links are: the first vehicle keeps the
    run's seeds, no two vehicles share one (identical streams would make a fleet's vehicles move as one)."""
    loop = LoopConfig(turbulence="moderate", turbulence_seed=3, sensor_noise="position=0.01", sensor_noise_seed=5)
    fleet = line_fleet(3)
    configs = fleet_configs(SimConfig(loop=loop), fleet)
    assert configs[0].loop == loop
    assert len({c.loop.turbulence_seed for c in configs}) == 3 and len({c.loop.sensor_noise_seed for c in configs}) == 3
    assert configs[2].loop.turbulence_seed == vehicle_seed(3, fleet, 3)
    assert dataclasses.replace(configs[1].loop, turbulence_seed=3, sensor_noise_seed=5) == loop  # nothing else differs


def test_three_vehicles_with_different_impairments_track_with_ledgers_holding():
    """Tolerances: final error ≤ 0.02 m (the shipped scenarios' final-error limit for these networks;
    measured ≈ 1e-5 m), rms ≤ 0.4 m over the whole 20 s run with its 1.5 m step (measured
    0.06 / 0.17 / 0.27 m; the limit leaves ~50 % for another realisation of the losses)."""
    result = _run_three(False)
    s = result.summary
    print({k: (v["verdict"], v["final_error_m"], v["rms_error_m"]) for k, v in s["vehicles"].items()})
    assert set(s["vehicles"]) == {"1", "2", "3"}
    for vid, v in s["vehicles"].items():
        assert v["stable"] and v["verdict"].startswith("ok"), (vid, v["verdict"])
        assert v["final_error_m"] <= 0.02 and v["rms_error_m"] <= 0.4, vid
        assert v["ledger_holds"] is True and v["monitors"]["chain_holds"] is True, vid
    # the impairments really differ: the clean link drops nothing, the others drop ~10 % and ~20 %
    dropped = [s["vehicles"][k]["packets"]["up"]["dropped"] / s["vehicles"][k]["packets"]["up"]["sent"] for k in "123"]
    assert dropped[0] == 0.0 and 0.05 < dropped[1] < 0.15 and 0.15 < dropped[2] < 0.25, dropped
    # the fleet's keys: stable only if all are, errors the worst vehicle's, counts summed
    assert s["stable"] is True and s["ledger_holds"] is True
    assert s["rms_error_m"] == max(v["rms_error_m"] for v in s["vehicles"].values())
    assert s["packets"]["up"]["sent"] == sum(v["packets"]["up"]["sent"] for v in s["vehicles"].values())
    assert s["fleet"]["size"] == 3 and s["fleet"]["spacing_m"] == 2.0
    assert s["fleet"]["homes"] == {"1": [0.0, 0.0, 0.0], "2": [0.0, 2.0, 0.0], "3": [0.0, 4.0, 0.0]}


def test_a_blackout_on_one_vehicle_leaves_the_others_unchanged():
    """Vehicles share nothing in virtual time (own links, seeds, loop), so vehicles 1 and 2 must fly
    *identically* (tolerance 0: the same floats, bit for bit) whether or not vehicle 3's links black
    out; vehicle 3 itself must feel its blackout (so the comparison can fail)."""
    quiet, dark = _run_three(False), _run_three(True)
    for vid in (1, 2):
        a, b = quiet.results[vid], dark.results[vid]
        assert (a.rows == b.rows).all(), vid
        for key in ("final_error_m", "max_error_m", "rms_error_m", "packets", "ledger"):
            assert a.summary[key] == b.summary[key], (vid, key)
    three_quiet, three_dark = quiet.summary["vehicles"]["3"], dark.summary["vehicles"]["3"]
    print("vehicle 3 rms", three_quiet["rms_error_m"], "->", three_dark["rms_error_m"])
    # 3 s of 50 Hz frames are lost (~120 of them would have got through the 20 % loss)
    assert three_dark["packets"]["up"]["delivered"] < three_quiet["packets"]["up"]["delivered"] - 80
    assert three_dark["rms_error_m"] != three_quiet["rms_error_m"]
    assert three_dark["stable"] and three_dark["ledger_holds"]  # the passive loop rides the blackout out


def test_one_vehicle_is_todays_run_exactly(tmp_path):
    """``--vehicles 1`` (and the first vehicle of any fleet) flies today's single-vehicle run: every
    summary value but the wall-clock ones is equal (exact comparison)."""
    link = LinkProfile(delay_ms=100.0, loss=0.1, jitter_ms=20.0)
    today = simulate(SimConfig(duration_s=5.0, setpoints=STEP, up=link, down=link, seed=3)).summary
    argv = ["sim", "--duration", "5", "--setpoint", "1:1,0.5,-1,0.3", "--delay-ms", "100", "--loss", "0.1"]
    argv += ["--jitter-ms", "20", "--seed", "3", "--quiet"]
    assert main([*argv, "--vehicles", "1", "--json", str(tmp_path / "one.json")]) == 0
    one = json.loads((tmp_path / "one.json").read_text())
    assert main([*argv, "--vehicles", "2", "--json", str(tmp_path / "two.json")]) == 0
    first_of_two = json.loads((tmp_path / "two.json").read_text())["vehicles"]["1"]
    clock = {"wall_s", "realtime_factor"}
    today = json.loads(json.dumps(today))  # as JSON holds it (tuples become lists)
    for key, value in today.items():
        if key not in clock:
            assert one[key] == value, key
            assert first_of_two[key] == value, key
    assert set(one) == set(today) | {"vehicles", "fleet"}
    assert one["fleet"]["size"] == 1 and one["vehicles"]["1"]["rms_error_m"] == today["rms_error_m"]


def test_fleet_is_unstable_when_one_vehicle_diverges():
    """One vehicle on the naive loop at 500 ms loses attitude (the naive loop is unstable from
    ~250 ms one-way); the others are passive and fine: the fleet is not stable, and its verdict names the
    diverged vehicle."""
    fleet, configs = _three(duration_s=10.0)
    naive = dataclasses.replace(configs[2], loop=configs[2].loop.replace(controller="naive"))
    result = run_fleet([*configs[:2], naive], fleet)
    s = result.summary
    print(s["verdict"], {k: v["verdict"] for k, v in s["vehicles"].items()})
    assert s["vehicles"]["1"]["stable"] and s["vehicles"]["2"]["stable"]
    assert not s["vehicles"]["3"]["stable"]
    assert s["stable"] is False and s["verdict"].startswith("vehicle 3: ")
    assert s["ledger_holds"] is False  # the naive loop is not passive
    assert s["controller"] is None  # the vehicles differ: see vehicles


def test_merge_rules_on_hand_made_summaries():
    def summary(err, stable=True, lemma=True, sent=10):
        return {
            "stable": stable,
            "verdict": "ok: fine" if stable else "tilt: attitude",
            "final_error_m": err,
            "max_error_m": err,
            "rms_error_m": err,
            "final_yaw_error_rad": None if err is None else -err,
            "settling_time_s": 1.0,
            "ledger_holds": True,
            "lemma1_holds": lemma,
            "lemma1_margin_min": None if err is None else -err,
            "packets": {"up": {"sent": sent, "delay_p99_ms": err}},
            "monitors": {"up": {"x": {"holds": stable, "violations": 0 if stable else 2, "first_violation": None}}},
            "events": [{"t": err, "text": "e"}],
            "simulated_s": 5.0,
            "wall_s": 1.0,
            "seed": 4,
        }

    fleet = line_fleet(3)
    s = merge_fleet_summaries({1: summary(0.1), 2: summary(0.3, lemma=None), 3: summary(0.2, stable=False)}, fleet)
    assert s["stable"] is False and s["verdict"] == "vehicle 3: tilt: attitude"
    assert s["final_error_m"] == 0.3 and s["final_yaw_error_rad"] == -0.3 and s["lemma1_margin_min"] == -0.3
    assert s["lemma1_holds"] is None  # one vehicle not judged, none failed
    assert s["packets"]["up"] == {"sent": 30, "delay_p99_ms": 0.3}
    assert s["monitors"]["up"]["x"] == {"holds": False, "violations": 2, "first_violation": None}
    assert [e["text"] for e in s["events"]] == ["vehicle 1: e", "vehicle 3: e", "vehicle 2: e"]
    assert s["seed"] == 4 and s["realtime_factor"] == 5.0  # no fleet wall given: the longest vehicle's
    # a vehicle whose error is not finite (None) makes the fleet's None
    assert merge_fleet_summaries({1: summary(0.1), 2: summary(None)}, line_fleet(2))["final_error_m"] is None
    # one vehicle: its summary as it is, plus vehicles/fleet
    alone = merge_fleet_summaries({1: summary(0.1)}, line_fleet(1))
    assert {k: v for k, v in alone.items() if k not in ("vehicles", "fleet")} == summary(0.1)


def test_cli_flies_three_vehicles_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["sim", "--vehicles", "3", "--spacing", "3", "--duration", "4", "--setpoint", "1:0.5,0,-0.5,0"]
    assert main([*argv, "--delay-ms", "50", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    print(text)
    assert text.count("  vehicle ") == 3 and "fleet         STABLE: 3 of 3 vehicles stable" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fleet"]["ids"] == [1, 2, 3] and summary["fleet"]["spacing_m"] == 3.0
    assert summary["fleet"]["homes"]["3"] == [0.0, 6.0, 0.0]
    for vid in ("1", "2", "3"):
        own = json.loads((out / "vehicles" / vid / "summary.json").read_text())
        assert own == summary["vehicles"][vid]
        assert (out / "vehicles" / vid / "timeseries.csv").stat().st_size > 0
    # wavehil report reads the directory (the first vehicle's time series) and a vehicle's own
    run = load_run(str(out))
    assert run["t"][-1] == pytest.approx(4.0) and run.summary["fleet"]["size"] == 3
    assert load_run(str(out / "vehicles" / "2")).summary["seed"] == summary["vehicles"]["2"]["seed"]
    assert main(["report", str(out)]) == 0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--vehicles", "0"], "--vehicles must be an integer in 1..32, got 0"),
        (["--vehicles", "33"], "--vehicles must be an integer in 1..32, got 33"),
        (["--vehicles", "3", "--spacing", "0.1"], "--spacing must be at least 0.5 m"),
        (["--vehicles", "3", "--spacing", "nan"], "--spacing must be at least 0.5 m"),
        (["--vehicles", "3", "--vehicle-id", "254"], "pass 255"),
        (["--vehicles", "2", "--deliveries-from", "/nowhere"], "--deliveries-from replays one vehicle"),
    ],
)
def test_bad_fleet_flags_are_one_line_errors(argv, needle, capsys):
    assert main(["sim", "--duration", "1", "--quiet", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and err.startswith("wavehil: error: "), err


@pytest.mark.parametrize("argv", [["--vehicles", "three"], ["--spacing", "wide"]])
def test_unparsable_fleet_flags_exit_2_without_a_traceback(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--duration", "1", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("wavehil sim: error: argument")


def test_worker_processes_fly_exactly_what_this_process_flies():
    """The pool (fork) and the in-process loop give the same vehicles, value for value (exact)."""
    fleet, configs = _three(duration_s=4.0)
    pooled, alone = run_fleet(configs, fleet, jobs=2), run_fleet(configs, fleet, jobs=1)
    for vid in fleet.ids:
        a, b = pooled.results[vid], alone.results[vid]
        assert (a.rows == b.rows).all(), vid
        assert {k: v for k, v in a.summary.items() if k not in ("wall_s", "realtime_factor")} == {
            k: v for k, v in b.summary.items() if k not in ("wall_s", "realtime_factor")
        }
    with pytest.raises(ValueError, match="not the fleet's"):
        run_fleet(configs[::-1], fleet)


def test_simulations_built_beforehand_are_the_ones_flown():
    """``run_fleet(built=…)`` flies the given simulations (the command line builds each once, to check
    its flags, and does not build it again): each is run once, and the results are a fresh run's."""
    from wavehil.app.simulator import Simulation

    fleet, configs = _three(duration_s=2.0)
    built = [Simulation(c) for c in configs]
    runs = []
    for sim in built:
        run = sim.run
        sim.run = lambda progress=None, run=run, sim=sim: (runs.append(sim), run(progress))[1]
    given = run_fleet(configs, fleet, jobs=1, built=built)
    assert runs == built  # each built simulation flown once, in the fleet's order
    fresh = run_fleet(configs, fleet, jobs=1)
    for vid in fleet.ids:
        assert (given.results[vid].rows == fresh.results[vid].rows).all(), vid
    one, ran = Simulation(configs[0]), []
    run = one.run
    one.run = lambda progress=None: (ran.append(1), run(progress))[1]
    alone = run_fleet(configs[:1], Fleet(fleet.members[:1]), built=[one])
    assert ran == [1] and (alone.first.rows == fresh.results[fleet.ids[0]].rows).all()
    with pytest.raises(ValueError, match="2 built simulations for 3"):
        run_fleet(configs, fleet, jobs=1, built=built[:2])

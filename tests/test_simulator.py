"""Virtual-time simulator and the `wavehil sim` command line (behavioural acceptance)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wavehil.app.cli import main
from wavehil.app.simulator import SimConfig, Simulation, simulate
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import LoopConfig

STEP = ((1.0, (1.0, 0.5, -1.0, 0.3)),)


LOOP_FIELDS = {"controller", "receiver", "model"}


def _run(**kw):
    loop = LoopConfig(**{k: kw.pop(k) for k in list(kw) if k in LOOP_FIELDS})
    return simulate(SimConfig(setpoints=STEP, loop=loop, **kw)).summary


def test_ideal_link_tracks_within_5cm():
    s = _run(duration_s=30.0)
    assert s["stable"], s["verdict"]
    # steady-state ratio P0·k_c/(1+P0·k_c) ≈ 0.998 leaves ~3 mm on a 1.5 m move; 5 cm is the requirement
    assert s["final_error_m"] < 0.05
    assert abs(s["final_yaw_error_rad"]) < 0.01
    assert s["ledger_holds"] and s["lemma1_margin"] >= 0


def test_passive_loop_survives_500ms_and_20pct_loss():
    link = LinkProfile(delay_ms=500, loss=0.2)
    s = _run(duration_s=40.0, up=link, down=link)
    assert s["stable"], s["verdict"]
    assert s["final_error_m"] < 0.15
    for d in ("up", "down"):
        assert s["ledger"][d]["emitted"] <= s["ledger"][d]["sent"]
        assert s["packets"][d]["dropped"] > 0.1 * s["packets"][d]["sent"]


def test_naive_baseline_diverges_at_500ms():
    link = LinkProfile(delay_ms=500)
    s = _run(duration_s=40.0, up=link, down=link, controller="naive")
    assert not s["stable"]
    assert s["verdict"].split(":")[0] in ("tilt", "fly-away", "diverging", "nan", "singular")


def test_naive_baseline_flies_on_a_clean_link():
    """The comparison is fair: without delay the baseline tracks too."""
    s = _run(duration_s=30.0, controller="naive")
    assert s["stable"], s["verdict"]
    assert s["final_error_m"] < 0.05


@pytest.mark.parametrize("receiver", ["zero", "budget", "playout"])
@pytest.mark.parametrize("model", ["exact", "paper"])
def test_ledgers_hold_in_every_passive_run(receiver, model):
    link = LinkProfile(delay_ms=120, jitter_ms=60, reorder=True, loss=0.15, duplicate=0.05)
    s = _run(duration_s=15.0, up=link, down=link, receiver=receiver, model=model, seed=3)
    assert s["stable"], s["verdict"]
    assert s["ledger_holds"]
    for d in ("up", "down"):
        assert s["ledger"][d]["emitted"] <= s["ledger"][d]["sent"]
    assert s["packets"]["up"]["reordered"] > 0 and s["packets"]["up"]["duplicated"] > 0


def test_same_seed_same_result_and_seed_matters():
    link = LinkProfile(delay_ms=80, jitter_ms=40, loss=0.2)
    cfg = dict(duration_s=6.0, up=link, down=link)
    a = simulate(SimConfig(setpoints=STEP, seed=11, **cfg))
    b = simulate(SimConfig(setpoints=STEP, seed=11, **cfg))
    c = simulate(SimConfig(setpoints=STEP, seed=12, **cfg))
    np.testing.assert_array_equal(a.rows, b.rows)
    assert not np.array_equal(a.rows, c.rows)


def test_corruption_is_rejected_and_counted():
    link = LinkProfile(corrupt=0.1)
    s = _run(duration_s=10.0, up=link, down=link)
    assert s["stable"]
    corrupted = s["packets"]["up"]["corrupted"] + s["packets"]["down"]["corrupted"]
    assert corrupted > 0
    # every corrupted frame is caught by the CRC: rejections equal corruptions
    assert sum(s["rejected"].values()) == corrupted


def test_singular_g_gives_a_verdict_not_a_traceback():
    sim = Simulation(SimConfig(duration_s=2.0, setpoints=STEP))
    sim.vehicle.z[12:16] = 0.0  # no thrust: g_(1,2) = −T/m·[…] = 0
    q1, _ = sim.vehicle.system.filter_slices(1, 1)
    sim.vehicle.z[16 + q1.start] = 0.0
    summary = sim.run().summary
    assert summary["verdict"].startswith("singular")
    assert summary["stable"] is False


def test_out_dir_writes_a_table_and_summary(tmp_path):
    out = tmp_path / "run"
    code = main(
        [
            "sim",
            "--duration",
            "2",
            "--setpoint",
            "0.5:0.2,0,-0.2,0",
            "--delay-ms",
            "40",
            "--loss",
            "0.1",
            "--out",
            str(out),
            "--json",
            str(tmp_path / "s.json"),
            "--quiet",
        ]
    )
    assert code == 0
    table = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    assert table.shape[0] == 101  # t = 0, 0.02, …, 2.0
    for col in (
        "t",
        "n",
        "e",
        "d",
        "yaw",
        "sp_n",
        "ubar_n",
        "vbar_n",
        "storage_V",
        "lemma1_margin",
        "up_sent_energy",
        "up_emitted_energy",
        "down_dropped",
    ):
        assert col in table.dtype.names
    assert np.all(table["up_emitted_energy"] <= table["up_sent_energy"] + 1e-12)
    summary = json.loads((tmp_path / "s.json").read_text())
    for key in (
        "duration_s",
        "controller",
        "receiver",
        "model",
        "epsilon",
        "seed",
        "stable",
        "verdict",
        "final_error_m",
        "max_error_m",
        "rms_error_m",
        "final_yaw_error_rad",
        "ledger",
        "lemma1_margin",
        "packets",
        "rejected",
        "realtime_factor",
    ):
        assert key in summary
    assert set(summary["packets"]["up"]) >= {"sent", "delivered", "dropped", "duplicated", "reordered", "corrupted"}
    assert json.loads((out / "summary.json").read_text())["seed"] == 0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--delay-ms", "-5"], "-5"),
        (["--loss", "1.5"], "1.5"),
        (["--setpoint", "1:nan,0,0,0"], "nan"),
        (["--setpoint", "1:1,2"], "1:1,2"),
        (["--kp", "-1"], "-1"),
        (["--ki", "0"], "0"),
        (["--epsilon", "0"], "0"),
        (["--duration", "inf"], "inf"),
        (["--blackout", "5:2"], "5:2"),
        (["--period-ms", "2.5"], "T_N=2.5 ms"),
        (["--controller", "pid"], "pid"),
    ],
)
def test_bad_flags_give_a_clear_error(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        code = main(["sim", "--duration", "1", *argv])
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err
    assert "Traceback" not in err


def test_replayed_deliveries_reproduce_a_link_delay_exactly():
    """Deliveries logged as 'every packet one tick after it was sent' on a zero-delay link fly
    exactly the trajectory of a 20 ms (one T_N) link: the replay, not the link, sets the timing."""
    sp = ((1.0, (1.0, 0.5, -1.0, 0.3)),)
    ticks = int(8.0 / 0.02) + 1
    late = tuple((j, j + 1) for j in range(ticks))
    late_up = late[1:]  # the uplink starts at tick 1 (the first sampled block)
    replayed = Simulation(SimConfig(duration_s=8.0, setpoints=sp, up_deliveries=late_up, down_deliveries=late)).run()
    delayed = Simulation(
        SimConfig(duration_s=8.0, setpoints=sp, up=LinkProfile(delay_ms=20.0), down=LinkProfile(delay_ms=20.0))
    ).run()
    from wavehil.app.simulator import COLUMNS

    # everything but the link's own counters (its zero-delay link delivers a tick earlier)
    flight = [i for i, c in enumerate(COLUMNS) if not c.endswith(("_delivered", "_dropped"))]
    assert replayed.rows.shape == delayed.rows.shape
    assert np.max(np.abs(replayed.rows[:, flight] - delayed.rows[:, flight])) < 1e-12
    counts = replayed.summary["deliveries_replayed"]
    assert counts["up"]["missing"] == 0 and counts["down"]["missing"] == 0
    assert {d: counts[d]["offered"] for d in ("up", "down")} == {
        d: delayed.summary["receiver_counts"][d]["offered"] for d in ("up", "down")
    }
    # and a replay that shifts the downlink by two ticks instead is a different flight
    later = tuple((j, j + 2) for j in range(ticks))
    other = Simulation(SimConfig(duration_s=8.0, setpoints=sp, up_deliveries=late_up, down_deliveries=later)).run()
    assert np.max(np.abs(other.rows[:, flight] - delayed.rows[:, flight])) > 1e-3


def test_deliveries_file_errors_are_one_line(tmp_path, capsys):
    from wavehil.app.simulator import read_deliveries

    good = tmp_path / "vehicle-deliveries.csv"
    good.write_text("seq,tick\n1,2\n# a comment\n3,5\n")
    assert read_deliveries(str(good)) == ((1, 2), (3, 5))
    (tmp_path / "ground-deliveries.csv").write_text("seq,tick\n1,x\n")
    assert main(["sim", "--duration", "1", "--deliveries-from", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "ground-deliveries.csv:2: expected two integers" in err and "Traceback" not in err
    assert main(["sim", "--duration", "1", "--deliveries-from", str(tmp_path / "nowhere"), "--quiet"]) == 2
    assert "cannot read deliveries file" in capsys.readouterr().err

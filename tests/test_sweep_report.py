"""`wavehil sweep` and `wavehil report`: files, columns, plots and error handling."""

from __future__ import annotations

import csv
import json
import os

import pytest

from wavehil.app import cli
from wavehil.app.sweep import RESULT_COLUMNS, build_grid

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# An empty 10x5 in figure with one blank axes saves to ~9 kB at 100 dpi (measured); the plots
# here measured 26-100 kB (the N-E track is the smallest). 15 kB separates drawn from blank.
MIN_PNG_BYTES = 15_000


@pytest.fixture
def wavehil(monkeypatch):
    """cli.main with sweep and report registered the way the lead wires them up."""
    modules = list(dict.fromkeys([*cli.SUBCOMMAND_MODULES, "wavehil.app.sweep", "wavehil.app.report"]))
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", modules)
    return cli.main


def _check_png(path):
    assert os.path.isfile(path), path
    with open(path, "rb") as fh:
        assert fh.read(8) == PNG_SIGNATURE, path
    assert os.path.getsize(path) > MIN_PNG_BYTES, (path, os.path.getsize(path))


def test_grid_runs_naive_once_per_network_point():
    pts = build_grid([0, 500, 500], [0, 0.2], [0], ["passive", "naive"], ["budget", "zero"], [0, 1])
    passive = [p for p in pts if p.controller == "passive"]
    naive = [p for p in pts if p.controller == "naive"]
    assert len(passive) == 2 * 2 * 2 * 2 and len(naive) == 2 * 2 * 2  # duplicates removed, naive not per receiver
    assert {p.receiver for p in naive} == {"hold_last"}
    assert [p.run for p in pts] == list(range(len(pts)))


def test_tiny_sweep_writes_results_and_plots(tmp_path, wavehil, capsys):
    out = tmp_path / "sweep"
    rc = wavehil(
        [
            "sweep",
            "--delay-ms",
            "0,500",
            "--loss",
            "0,0.2",
            "--controller",
            "passive,naive",
            "--receiver",
            "budget,zero",
            "--duration",
            "3",
            "--jobs",
            "2",
            "--out",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "[wavehil sweep]" in captured.err and "12/12 runs" in captured.err
    with open(out / "results.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == RESULT_COLUMNS
        rows = list(reader)
    # 2 delays x 2 losses x (2 passive receivers + naive once)
    assert len(rows) == 12
    assert [int(r["run"]) for r in rows] == list(range(12))
    combos = {(r["controller"], r["receiver"]) for r in rows}
    assert combos == {("passive", "budget"), ("passive", "zero"), ("naive", "hold_last")}
    for combo in combos:
        cell = sorted(
            (float(r["delay_ms"]), float(r["loss"])) for r in rows if (r["controller"], r["receiver"]) == combo
        )
        assert cell == [(0.0, 0.0), (0.0, 0.2), (500.0, 0.0), (500.0, 0.2)]
    for r in rows:
        assert r["stable"] in ("True", "False") and r["verdict"]
        assert float(r["duration_s"]) == 3.0 and float(r["simulated_s"]) <= 3.0 + 1e-9
        assert float(r["realtime_factor"]) > 0 and float(r["rms_error_m"]) >= 0
        if r["controller"] == "passive":
            assert r["stable"] == "True" and r["ledger_holds"] == "True"
        else:
            assert r["ledger_holds"] == "False"
        if float(r["loss"]) > 0:
            assert int(r["up_dropped"]) > 0  # the loss really was applied
    grid = json.loads((out / "sweep.json").read_text())
    assert grid["runs"] == 12 and grid["grid"]["delay_ms"] == [0.0, 500.0]
    for name in ("stability.png", "tracking.png", "error_final.png", "error_rms.png"):
        _check_png(out / name)
    assert "passive / budget" in captured.out and "naive (hold-last)" in captured.out


def test_sweep_in_process_and_replicate_seeds(tmp_path, wavehil, capsys):
    out = tmp_path / "s1"
    rc = wavehil(
        [
            "sweep",
            "--delay-ms",
            "100",
            "--loss",
            "0.3",
            "--jitter-ms",
            "0,20",
            "--controller",
            "passive",
            "--seed",
            "0,1",
            "--duration",
            "2",
            "--jobs",
            "1",
            "--out",
            str(out),
            "--quiet",
            "--no-plots",
        ]
    )
    assert rc == 0
    assert capsys.readouterr().err == ""  # --quiet: no progress
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and {r["seed"] for r in rows} == {"0", "1"}
    # different seeds draw different losses
    drops = {(r["jitter_ms"], r["seed"]): int(r["up_dropped"]) for r in rows}
    assert drops[("0.0", "0")] != drops[("0.0", "1")]
    assert not (out / "stability.png").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["--loss", "0,1.5"],
        ["--delay-ms", "0,,5"],
        ["--controller", "passive,pid"],
        ["--receiver", "hold_last"],
        ["--jobs", "0"],
        ["--seed", "-1"],
    ],
)
def test_sweep_bad_flags_exit_2(tmp_path, wavehil, argv, capsys):
    with pytest.raises(SystemExit) as info:
        wavehil(["sweep", *argv, "--out", str(tmp_path / "x")])
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err


def test_report_on_a_short_run(tmp_path, wavehil, capsys):
    run = tmp_path / "run"
    assert (
        wavehil(
            [
                "sim",
                "--duration",
                "3",
                "--setpoint",
                "0.5:1,0,-1,0",
                "--loss",
                "0.2",
                "--delay-ms",
                "40",
                "--out",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )
    assert wavehil(["report", str(run)]) == 0
    printed = capsys.readouterr().out.split()
    for name in ("trajectory.png", "track.png", "energy.png", "network.png", "waves.png"):
        _check_png(run / name)
        assert str(run / name) in printed
    md = (run / "report.md").read_text()
    for name in ("trajectory.png", "track.png", "energy.png", "network.png", "waves.png"):
        assert f"]({name})" in md
    assert "| final error [m] |" in md and "| uplink |" in md and "ledgers hold" in md


def test_report_states_the_air_and_that_lemma1_is_not_judged_in_wind(tmp_path, wavehil):
    calm, windy = tmp_path / "calm", tmp_path / "windy"
    base = ["sim", "--duration", "2", "--setpoint", "0.5:1,0,-1,0", "--quiet", "--out"]
    assert wavehil([*base, str(calm)]) == 0
    assert wavehil([*base, str(windy), "--wind", "3,0,0", "--turbulence", "light"]) == 0
    for run in (calm, windy):
        assert wavehil(["report", str(run), "--quiet"]) == 0
    calm_md, windy_md = (calm / "report.md").read_text(), (windy / "report.md").read_text()
    assert "| air | calm (the report's drag-free plant) |" in calm_md
    assert "| air | wind (3, 0, 0) m/s; 0 gust(s); turbulence light; drag 0.2 N·s/m |" in windy_md
    assert "/ not judged (wind) |" in windy_md and "/ not judged" not in calm_md


def test_report_of_a_scenario_run_has_the_verdict(tmp_path, wavehil):
    run = tmp_path / "bo"
    scen = os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenarios", "blackout_recovery.toml"
    )
    assert wavehil(["sim", scen, "--out", str(run), "--quiet"]) == 0
    out = tmp_path / "elsewhere"
    assert wavehil(["report", str(run), "--out", str(out), "--quiet"]) == 0
    md = (out / "report.md").read_text()
    assert "# Run report: blackout_recovery" in md and "PASS blackout_recovery" in md
    assert "| recover_after_blackout_s | yes |" in md
    _check_png(out / "network.png")
    assert not (run / "report.md").exists()


def _make_run(tmp_path, wavehil, name="r"):
    run = tmp_path / name
    assert wavehil(["sim", "--duration", "1", "--out", str(run), "--quiet"]) == 0
    return run


@pytest.mark.parametrize(
    "breakage",
    [
        "missing_dir",
        "empty_dir",
        "no_summary",
        "bad_json",
        "json_list",
        "garbage_csv",
        "missing_column",
        "header_only",
        "is_a_file",
    ],
)
def test_report_bad_run_dir_exits_2(tmp_path, wavehil, capsys, breakage):
    if breakage == "missing_dir":
        target = tmp_path / "nope"
    elif breakage == "empty_dir":
        target = tmp_path / "empty"
        target.mkdir()
    elif breakage == "is_a_file":
        target = tmp_path / "file.txt"
        target.write_text("x")
    else:
        target = _make_run(tmp_path, wavehil)
        ts, sj = target / "timeseries.csv", target / "summary.json"
        if breakage == "no_summary":
            sj.unlink()
        elif breakage == "bad_json":
            sj.write_text("{not json")
        elif breakage == "json_list":
            sj.write_text("[1, 2]")
        elif breakage == "garbage_csv":
            ts.write_text(ts.read_text().splitlines()[0] + "\n1,2,three\n")
        elif breakage == "missing_column":
            lines = ts.read_text().splitlines()
            lines[0] = lines[0].replace("error_m", "err")
            ts.write_text("\n".join(lines) + "\n")
        elif breakage == "header_only":
            ts.write_text(ts.read_text().splitlines()[0] + "\n")
    capsys.readouterr()
    assert wavehil(["report", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wavehil: error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "r" / "report.md").exists()


def test_scenario_sweep_over_seeds(tmp_path, wavehil, capsys):
    import dataclasses

    from wavehil.app.scenario import load_scenario
    from wavehil.app.simulator import simulate

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenarios", "loss_20.toml")
    out = tmp_path / "sc"
    rc = wavehil(["sweep", "--scenario", path, "--seed", "0,1", "--jobs", "1", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr()
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    # the scenario's own loop (passive / budget) and its network: no grid values to record
    assert [(r["run"], r["controller"], r["receiver"], r["seed"]) for r in rows] == [
        ("0", "passive", "budget", "0"),
        ("1", "passive", "budget", "1"),
    ]
    assert all(r["delay_ms"] == r["loss"] == r["jitter_ms"] == "" for r in rows)
    assert float(rows[1]["duration_s"]) == 30.0  # the scenario's duration, not the sweep's default
    # each row is the scenario run with that seed, straight through the simulator
    base = load_scenario(path).sim_config
    ref = simulate(dataclasses.replace(base, seed=1)).summary
    assert float(rows[1]["final_error_m"]) == ref["final_error_m"]
    assert int(rows[1]["up_dropped"]) == ref["packets"]["up"]["dropped"]
    assert rows[0]["up_dropped"] != rows[1]["up_dropped"]  # the seed reached the 20 % loss draw
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["scenario"]["name"] == "loss_20" and meta["executor"] == "local"
    assert not (out / "stability.png").exists()  # no delay x loss grid to map


@pytest.mark.parametrize("flag", [["--delay-ms", "100"], ["--duration", "5"], ["--model", "paper"], ["--reorder"]])
def test_scenario_sweep_rejects_grid_network_flags(tmp_path, wavehil, capsys, flag):
    rc = wavehil(["sweep", "--scenario", "scenarios/loss_20.toml", *flag, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and f"{flag[0]} cannot be combined with it" in err, err

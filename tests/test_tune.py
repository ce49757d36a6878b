"""``wavehil tune`` (wavehil.app.tune): the cost, the search, the tuning file and where it is accepted.

The search tests use a stand-in executor whose "runs" return figures computed from the candidate's
gains (no simulation), so the search logic is checked exactly and fast; the acceptance run at the
end flies the real loop (issue #17: ``wavehil tune`` on scenarios/delay_500ms.toml).
"""

from __future__ import annotations

import math
import tomllib

import pytest

from wavehil.app import tune
from wavehil.app.cli import build_parser, main
from wavehil.app.flags import resolve_loop, sim_config
from wavehil.app.scenario import ScenarioError, load_scenario
from wavehil.app.scenario_cli import apply_cli_overrides, explicit_cli_flags
from wavehil.shared.config import LoopConfig

SCENARIO = "scenarios/delay_500ms.toml"


def fig(itae=2.0, size=1.0, over=0.0, settling=1.0, stable=True, seed=0, step=0, error=None):
    return {
        "itae": itae,
        "size_m": size,
        "overshoot_fraction": over,
        "overshoot_m": over * size,
        "settling_s": settling,
        "stable": stable,
        "seed": seed,
        "step": step,
        "rms_m": 0.1,
        "error": error,
    }


# --------------------------------------------------------------------------- cost
def test_step_cost_against_hand_computed_figures():
    # ITAE 3 m·s² on a 2 m step, 25 % overshoot: 3 / 2 + 50 · (0.25 − 0.10) = 1.5 + 7.5 = 9.0
    assert tune.step_cost(fig(itae=3.0, size=2.0, over=0.25)) == pytest.approx(9.0, rel=1e-12)
    # overshoot within the free 10 %: ITAE / size only
    assert tune.step_cost(fig(itae=3.0, size=2.0, over=0.10)) == pytest.approx(1.5, rel=1e-12)
    # another weight: 3 / 2 + 10 · 0.15 = 3.0
    assert tune.step_cost(fig(itae=3.0, size=2.0, over=0.25), overshoot_weight=10.0) == pytest.approx(3.0, rel=1e-12)
    # a pure yaw step (size 0) is divided by the 0.1 m floor: 0.5 / 0.1 = 5
    assert tune.step_cost(fig(itae=0.5, size=0.0)) == pytest.approx(5.0, rel=1e-12)
    # the mean over seeds × steps: (1.5 + 9.0 + 2.0) / 3
    figs = [fig(3.0, 2.0, 0.1, seed=0), fig(3.0, 2.0, 0.25, seed=1), fig(2.0, 1.0, 0.0, seed=0, step=1)]
    assert tune.candidate_cost(figs) == pytest.approx(12.5 / 3, rel=1e-12)
    # the order the runs finished in does not change the value, bit for bit
    assert tune.candidate_cost(figs[::-1]) == tune.candidate_cost(figs)


@pytest.mark.parametrize(
    "bad",
    [
        {"stable": False},
        {"settling": None},  # not settled by the end of its window
        {"error": "RuntimeError: boom"},
        {"itae": math.nan},
    ],
    ids=["unstable", "unsettled", "failed", "nan"],
)
def test_one_bad_run_makes_the_candidate_infeasible(bad):
    assert math.isinf(tune.step_cost(fig(**bad)))
    assert math.isinf(tune.candidate_cost([fig(), fig(seed=1, **bad), fig(seed=2)]))
    assert tune.candidate_cost([]) == math.inf


# --------------------------------------------------------------------------- search (stand-in runs)
class FakeExecutor:
    """Returns, for each case, figures computed from the candidate's gains: a smooth bowl in log2 of
    each gain with its minimum at ``optimum``, infeasible where ``infeasible(loop)`` says so."""

    workers = 2

    def __init__(self, optimum, infeasible=lambda loop: False):
        self.optimum = optimum
        self.infeasible = infeasible
        self.cases = 0

    def run(self, cases):
        for key, config, steps in cases:
            self.cases += 1
            loop = config.loop
            d = sum(
                (math.log2(getattr(loop, n) if n != "epsilon" else loop.scattering_gain) - math.log2(v)) ** 2
                for n, v in self.optimum.items()
            )
            ok = not self.infeasible(loop)
            yield key, [fig(itae=1.0 + d, seed=config.seed, step=s.index, stable=ok) for s in steps], None


#: Where the stand-in searches start: a fixed point, so they test the search, not the defaults (these are
#: the defaults before docs/theory.md §1.8, ε = K_P + K_I = 6 and ω_I = 3 rad/s, the bowl below was laid out
#: around them).
SEARCH_START = LoopConfig(epsilon=6.0, omega_i=3.0)


def problem(seeds=(0, 1)):
    loop = SEARCH_START
    steps = tuple(tune.steps_of(((1.0, (1.0, 0.0, 0.0, 0.0)),), (0.0, 0.0, 0.0, 0.0), loop))
    from wavehil.app.simulator import SimConfig

    return tune.Problem(loop, ((SimConfig(duration_s=5.0, setpoints=((1.0, (1.0, 0.0, 0.0, 0.0)),)), steps),), seeds)


OPTIMUM = {"kp": 3.0, "ki": 2.0, "omega_i": 1.0, "epsilon": 10.0}


def test_the_search_moves_towards_the_optimum_and_counts_its_budget():
    ex = FakeExecutor(OPTIMUM)
    res = tune.search(problem(), budget=40, seed=0, executor=ex)
    assert len(res.evaluated) == 40 and ex.cases == 40 * 2  # 2 seeds × 1 step per candidate
    assert res.defaults.offsets == (0, 0, 0, 0) and res.evaluated[0] is res.defaults
    print("best", res.best.values, res.best.cost, "defaults", res.defaults.cost)
    assert res.best.cost < res.defaults.cost
    for name, want in OPTIMUM.items():  # within a factor 1.5 of the optimum after 40 evaluations
        assert abs(math.log2(res.best.values[name] / want)) < math.log2(1.5), (name, res.best.values)


def test_infeasible_candidates_are_rejected_even_when_their_figures_are_better():
    # the bowl's minimum (ε = 10) lies where every candidate is unstable (ε > 7)
    ex = FakeExecutor(OPTIMUM, infeasible=lambda loop: loop.scattering_gain > 7.0)
    res = tune.search(problem(), budget=30, seed=0, executor=ex)
    rejected = [c for c in res.evaluated if c.values["epsilon"] > 7.0]
    assert rejected and all(math.isinf(c.cost) for c in rejected)
    assert math.isfinite(res.best.cost) and res.best.values["epsilon"] <= 7.0


def test_the_defaults_win_when_nothing_is_strictly_better():
    at_defaults = {"kp": 2.0, "ki": 4.0, "omega_i": 3.0, "epsilon": 6.0}
    res = tune.search(problem(), budget=25, seed=3, executor=FakeExecutor(at_defaults))
    assert res.best is res.defaults
    # a tie is not an improvement: on a flat cost every candidate equals the defaults
    res = tune.search(problem(), budget=15, seed=3, executor=FakeExecutor({}))
    assert len({c.cost for c in res.evaluated}) == 1 and res.best is res.defaults
    # and when every other candidate is infeasible
    res = tune.search(
        problem(), budget=12, seed=3, executor=FakeExecutor(OPTIMUM, infeasible=lambda loop: loop != SEARCH_START)
    )
    assert res.best is res.defaults and math.isfinite(res.best.cost)


def test_the_search_is_reproducible_for_a_seed():
    a = tune.search(problem(), budget=30, seed=7, executor=FakeExecutor(OPTIMUM))
    b = tune.search(problem(), budget=30, seed=7, executor=FakeExecutor(OPTIMUM))
    assert [c.offsets for c in a.evaluated] == [c.offsets for c in b.evaluated]
    assert a.best.values == b.best.values and a.best.cost == b.best.cost


def test_ctrl_c_gives_the_best_so_far():
    class Interrupting(FakeExecutor):
        def run(self, cases):
            if self.cases >= 9 * 2:  # the defaults and the coarse grid are done
                raise KeyboardInterrupt
            yield from super().run(cases)

    res = tune.search(problem(), budget=40, seed=0, executor=Interrupting(OPTIMUM))
    assert res.interrupted and len(res.evaluated) == 9
    assert res.best.cost == min(c.cost for c in res.evaluated)


# --------------------------------------------------------------------------- tuning files
VALUES = {"kp": 2.5, "ki": 3.1, "omega_i": 1.7, "epsilon": 4.4}


def written(tmp_path, values=VALUES, name="t.toml"):
    path = tmp_path / name
    tune.write_tuning(path, values, {"profile": "test", "seeds": [0, 1], "cost": 1.25, "default_cost": 2.5})
    return path


def test_tuning_file_round_trip_and_sim_and_up_accept_it(tmp_path):
    path = written(tmp_path)
    assert tune.read_tuning(path) == VALUES
    want = LoopConfig().replace(**VALUES)
    for command in ("sim", "up"):
        args = build_parser(command).parse_args([command, "--tuning", str(path)])
        assert resolve_loop(args) == want, command
        # explicit flags still win over the file
        args = build_parser(command).parse_args([command, "--tuning", str(path), "--kp", "1.5", "--epsilon", "9"])
        assert resolve_loop(args) == want.replace(kp=1.5, epsilon=9.0), command
    args = build_parser("sim").parse_args(["sim", "--tuning", str(path), "--duration", "1"])
    resolve_loop(args)
    assert sim_config(args).loop == want


def test_sim_runs_with_a_tuning_file_end_to_end(tmp_path, capsys):
    import json

    path = written(tmp_path)
    out = tmp_path / "s.json"
    assert main(["sim", "--tuning", str(path), "--duration", "0.5", "--quiet", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["epsilon"] == VALUES["epsilon"]


def test_a_scenarios_tuning_key_and_sim_tuning_on_a_scenario(tmp_path):
    path = written(tmp_path, name="tuned.toml")
    base = "[run]\nduration_s = 2.0\n[criteria]\nstable = true\n"
    sc = tmp_path / "sc.toml"
    sc.write_text('tuning = "tuned.toml"\n' + base)
    assert load_scenario(sc).sim_config.loop == LoopConfig().replace(**VALUES)
    # the scenario's own keys win over its tuning file
    sc.write_text('tuning = "tuned.toml"\n[gains]\nkp = 0.5\n' + base.replace("[run]\n", "[run]\nepsilon = 7.0\n"))
    assert load_scenario(sc).sim_config.loop == LoopConfig().replace(**{**VALUES, "kp": 0.5, "epsilon": 7.0})
    # wavehil sim SCENARIO --tuning FILE: over the scenario, under explicit flags
    plain = tmp_path / "plain.toml"
    plain.write_text(base)
    args = build_parser("sim").parse_args(["sim", str(plain), "--tuning", str(path), "--ki", "5"])
    explicit = explicit_cli_flags(args)
    assert "tuning" in explicit
    config = apply_cli_overrides(load_scenario(plain).sim_config, args, explicit)
    assert config.loop == LoopConfig().replace(**{**VALUES, "ki": 5.0})


@pytest.mark.parametrize(
    "text, key, words",
    [
        ("[gains]\nkq = 1.0\n", "gains.kq", "unknown key"),
        ("[gain]\nkp = 1.0\n", "gain", "unknown key"),
        ("[run]\nduration_s = 3.0\n", "run.duration_s", "unknown key"),
        ('[gains]\nkp = "2"\n', "gains.kp", "finite number"),
        ("[gains]\nki = 0.0\n", "gains.ki", "> 0"),
        ("[gains]\nkp = -1.0\n", "gains.kp", ">= 0"),
        ("[run]\nepsilon = nan\n", "run.epsilon", "finite number"),
        ("gains = 3\n", "gains", "must be a table"),
        ("[tuned_for]\ncost = 1.0\n", "", "sets nothing"),
        ("[gains]\nkp = 1.0\n[tuned_for]\nwhen = 1\n", "tuned_for.when", "unknown key"),
        ('[gains]\nkp = 1.0\n[tuned_for]\ncost = "low"\n', "tuned_for.cost", "a number"),
        ("[gains\nkp = 1.0\n", "", "not valid TOML"),
    ],
)
def test_bad_tuning_files_give_errors_naming_file_and_key(tmp_path, capsys, text, key, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(tune.TuningError) as info:
        tune.read_tuning(path)
    msg = str(info.value)
    print(msg)
    assert msg.startswith(f"{path}: {key + ': ' if key else ''}") and words in msg
    assert info.value.key == key
    # on the command line: one line, exit 2, no traceback
    assert main(["sim", "--tuning", str(path), "--duration", "0.5", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wavehil: error: ") and str(path) in err and words in err
    # in a scenario: the scenario file, its key and the tuning file's own message
    sc = tmp_path / "sc.toml"
    sc.write_text('tuning = "bad.toml"\n[criteria]\nstable = true\n')
    with pytest.raises(ScenarioError) as sinfo:
        load_scenario(sc)
    assert sinfo.value.key == "tuning" and str(sc) in str(sinfo.value) and words in str(sinfo.value)


def test_a_missing_tuning_file(tmp_path, capsys):
    assert main(["sim", "--tuning", str(tmp_path / "none.toml"), "--quiet"]) == 2
    assert "no such tuning file" in capsys.readouterr().err
    sc = tmp_path / "sc.toml"
    sc.write_text("tuning = 5\n[criteria]\nstable = true\n")
    with pytest.raises(ScenarioError, match="tuning: must be a string"):
        load_scenario(sc)


def test_the_link_flag_profile_and_its_default_steps():
    args = build_parser("tune").parse_args(["tune", "--delay-ms", "250", "--loss", "0.1", "--up-loss", "0.2"])
    problem, profile, steps = tune.build_problem(args)
    assert problem.seeds == (0, 1, 2) and problem.base_loop == LoopConfig()
    assert len(problem.runs) == 2  # the 1 m and the 5 m diagonal, each its own run
    for number, ((config, (step,)), size) in enumerate(zip(problem.runs, (1.0, 5.0), strict=True)):
        assert (config.up.delay_ms, config.up.loss, config.down.delay_ms, config.down.loss) == (250.0, 0.2, 250.0, 0.1)
        assert step.index == number and step.step_s == tune.STEP_AT_S and step.target[3] == 1.0
        assert math.dist(step.target[:3], (0.0, 0.0, 0.0)) == pytest.approx(size, rel=1e-12)
        assert config.duration_s == pytest.approx(step.arrival_s + tune.DEFAULT_SETTLE_WINDOW_S, rel=1e-12)
        assert step.arrival_s > step.step_s  # the shaped reference takes time to get there
    assert "up delay 250 ms loss 0.2" in profile and "down delay 250 ms loss 0.1" in profile
    args = build_parser("tune").parse_args(["tune", "--step", "0,0,-2,0", "--seed", "5", "--seeds", "2"])
    problem, _, steps = tune.build_problem(args)
    assert problem.seeds == (5, 6) and steps == "0,0,-2,0" and len(problem.runs) == 1


def test_tune_refuses_link_flags_with_a_scenario(capsys):
    assert main(["tune", "--scenario", SCENARIO, "--delay-ms", "100", "--quiet"]) == 2
    assert "--delay-ms cannot be combined" in capsys.readouterr().err


# --------------------------------------------------------------------------- acceptance (real runs)
def test_acceptance_tune_on_delay_500ms_is_no_worse_than_the_defaults_and_reproducible(tmp_path, capsys):
    # issue #17: `wavehil tune --scenario scenarios/delay_500ms.toml` finds a tuning at least as good as
    # the defaults on its cost, reproducibly for a fixed seed.  Cheap for CI: 12 s runs (the step at
    # 1 s settles by ~5 s at the defaults), 2 seeds, 5 candidates, 2 jobs: about 9 s wall per search on a
    # loaded 2-core machine (18 s for this test; 57 s when another tuning ran beside it).
    outs = []
    for name in ("a.toml", "b.toml"):
        out = tmp_path / name
        argv = ["tune", "--scenario", SCENARIO, "--seeds", "2", "--budget", "5", "--jobs", "2"]
        rc = main([*argv, "--duration", "12", "--seed", "0", "--out", str(out), "--quiet"])
        printed = capsys.readouterr().out
        print(printed)
        assert rc == 0
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]  # same recommendation and cost, bit for bit
    doc = tomllib.loads(outs[0].decode())
    tf = doc["tuned_for"]
    assert tf["evaluations"] == 5 and tf["seeds"] == [0, 1]
    assert math.isfinite(tf["default_cost"]) and tf["cost"] <= tf["default_cost"]
    assert "recommended  --kp" in printed and "defaults" in printed
    # the file is accepted by sim, and the loop it gives is the recommendation
    values = tune.read_tuning(tmp_path / "a.toml")
    args = build_parser("sim").parse_args(["sim", "--tuning", str(tmp_path / "a.toml")])
    assert resolve_loop(args) == LoopConfig().replace(**values)


@pytest.mark.system
def test_tune_on_a_dask_cluster_gives_the_local_pools_tuning(tmp_path):
    # a scheduler and two workers on loopback (tests/support.py); the same search through --dask and
    # through --jobs 2 must write the same tuning file, byte for byte (the runs are deterministic)
    import os
    import subprocess
    import sys

    from tests.support import LocalDaskCluster, dask_cluster_processes, wait_until

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cluster = LocalDaskCluster(str(tmp_path))
    try:
        took = cluster.wait_for_workers(2, 60.0)
        print(f"cluster {cluster.address}: 2 workers after {took:.1f} s")
        argv = [sys.executable, "-m", "wavehil.app.tune", "--scenario", SCENARIO, "--seeds", "2", "--budget", "3"]
        argv += ["--duration", "8"]
        outs = {}
        for name, where in (("dask", ["--dask", cluster.address]), ("local", ["--jobs", "2"])):
            out = tmp_path / f"{name}.toml"
            proc = subprocess.run(
                [*argv, *where, "--out", str(out)], capture_output=True, text=True, cwd=root, timeout=300
            )
            print(name, proc.stdout, proc.stderr[-1500:])
            assert proc.returncode == 0, proc.stderr + cluster.log_text()
            outs[name] = out.read_bytes()
        assert outs["dask"] == outs["local"]
    finally:
        cluster.stop()
        wait_until(lambda: not dask_cluster_processes(cluster.port), 20, what="no cluster process left")


@pytest.mark.system
def test_ctrl_c_prints_and_writes_the_best_so_far(tmp_path):
    # a real search on the local pool, interrupted once the defaults are known (SIGINT to its process
    # group, as a terminal's Ctrl-C): exit 130, the table printed, the file written and marked
    import os
    import signal
    import subprocess
    import sys

    from tests.support import wait_until

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out, err_path = tmp_path / "t.toml", tmp_path / "stderr.txt"
    argv = [sys.executable, "-m", "wavehil.app.tune", "--scenario", SCENARIO, "--seeds", "2", "--duration", "12"]
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [*argv, "--budget", "400", "--jobs", "2", "--out", str(out)],
            cwd=root,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            start_new_session=True,
        )
        try:
            wait_until(lambda: "1/400 candidates" in err_path.read_text(), 180, 0.2, what="the defaults evaluated")
            os.killpg(proc.pid, signal.SIGINT)
            stdout, _ = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    stderr = err_path.read_text()
    print(stdout, stderr)
    assert proc.returncode == 130, stderr
    assert "interrupted, best so far" in stdout and "recommended  --kp" in stdout
    assert "Traceback" not in stderr and "PoolWorker" not in stderr  # the workers leave Ctrl-C to the search
    doc = tomllib.loads(out.read_text())
    assert doc["tuned_for"]["interrupted"] is True and 1 <= doc["tuned_for"]["evaluations"] < 400
    assert doc["tuned_for"]["cost"] <= doc["tuned_for"]["default_cost"]

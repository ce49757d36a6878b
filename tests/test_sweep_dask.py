"""``wavehil sweep --dask``: a real Dask scheduler and two workers on loopback run the same rows as
the local pool, a worker killed mid-sweep costs only its runs, and a bad address fails cleanly.

Rows are compared as ``results.csv`` text, column by column, without ``wall_s`` and
``realtime_factor``: those two are wall-clock measurements of the machine the run happened to
land on (they differ between two local runs too), everything else is a pure function of the
run's configuration and seed, so it must be identical to the last digit of ``repr``.
"""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from tests.support import LocalDaskCluster, dask_cluster_processes, free_base_port, wait_until

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WALL_CLOCK_COLUMNS = ("wall_s", "realtime_factor")
# a loaded 2-core machine: three interpreters importing distributed, then registering
CLUSTER_DEADLINE_S = 60.0


def _rows(out_dir) -> list[dict]:
    with open(os.path.join(out_dir, "results.csv"), newline="") as fh:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in csv.DictReader(fh)]


def _sweep_cmd(out_dir, *flags) -> list[str]:
    return [sys.executable, "-m", "wavehil.app.sweep", *flags, "--out", str(out_dir), "--no-plots"]


@pytest.fixture
def cluster(tmp_path):
    c = LocalDaskCluster(str(tmp_path))
    try:
        took = c.wait_for_workers(2, CLUSTER_DEADLINE_S)
        print(f"\ncluster {c.address}: scheduler + 2 workers registered after {took:.1f} s")
        yield c
    finally:
        c.stop()
        wait_until(lambda: not dask_cluster_processes(c.port), 20, what=f"no cluster process left on port {c.port}")


def _run(cmd, timeout=240):
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    return proc


@pytest.mark.system
def test_dask_sweep_gives_the_local_pools_rows(cluster, tmp_path):
    # naive at 1000 ms diverges within the 5 s (at 500 ms the shaped step only leaves it bounded by then)
    grid = ["--delay-ms", "0,1000", "--loss", "0,0.2", "--controller", "passive,naive", "--duration", "5"]
    dask = _run(_sweep_cmd(tmp_path / "dask", *grid, "--dask", cluster.address))
    assert dask.returncode == 0, dask.stdout + dask.stderr + cluster.log_text()
    local = _run(_sweep_cmd(tmp_path / "local", *grid, "--jobs", "2"))
    assert local.returncode == 0, local.stdout + local.stderr
    rows_dask, rows_local = _rows(tmp_path / "dask"), _rows(tmp_path / "local")
    assert len(rows_dask) == 8 and [int(r["run"]) for r in rows_dask] == list(range(8))
    assert rows_dask == rows_local
    # the sweep really ran on the cluster, and progress was shown
    assert f"on the Dask cluster {cluster.address} (2 worker(s))" in dask.stdout, dask.stdout
    assert "0 run(s) retried after a lost worker, 0 failed for good" in dask.stdout, dask.stdout
    assert "8/8 runs" in dask.stderr, dask.stderr
    # both outcomes are present, so identical rows are not identical blanks
    assert {r["stable"] for r in rows_dask} == {"True", "False"}
    print(dask.stdout.strip())
    print(f"8 rows identical to the local pool's (without {', '.join(WALL_CLOCK_COLUMNS)})")
    # a scenario sweep goes through the same executor
    scen = ["--scenario", os.path.join(ROOT, "scenarios", "loss_20.toml"), "--seed", "0,1"]
    dask = _run(_sweep_cmd(tmp_path / "sc-dask", *scen, "--dask", cluster.address))
    assert dask.returncode == 0, dask.stdout + dask.stderr + cluster.log_text()
    local = _run(_sweep_cmd(tmp_path / "sc-local", *scen, "--jobs", "2"))
    assert local.returncode == 0, local.stdout + local.stderr
    rows_dask = _rows(tmp_path / "sc-dask")
    assert len(rows_dask) == 2 and rows_dask == _rows(tmp_path / "sc-local")
    assert "on the Dask cluster" in dask.stdout and "scenario loss_20" in dask.stdout, dask.stdout
    print("scenario loss_20 over seeds 0,1: 2 rows identical to the local pool's")


@pytest.mark.system
def test_a_worker_killed_mid_sweep_costs_only_its_runs(cluster, tmp_path):
    # 16 runs of 20 s: about 1 s each, so ~8 s of sweep are left when the first result is in
    grid = ["--delay-ms", "0,250,500,750", "--loss", "0,0.2", "--controller", "passive,naive", "--duration", "20"]
    proc = subprocess.Popen(
        _sweep_cmd(tmp_path / "dask", *grid, "--dask", cluster.address),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    victim = cluster.workers[0]
    seen, killed_at = [], None
    try:
        for line in proc.stderr:
            seen.append(line.rstrip())
            m = re.search(r"(\d+)/16 runs", line)
            if m and 1 <= int(m.group(1)) < 16 and killed_at is None:
                # the first progress line after a result: both workers are busy with the runs left
                os.kill(victim.pid, signal.SIGKILL)
                killed_at = int(m.group(1))
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    seen += err.splitlines()
    assert killed_at is not None and victim.poll() is not None, "the worker was never killed: " + "\n".join(seen)
    assert proc.returncode == 0, out + "\n".join(seen) + cluster.log_text()
    local = _run(_sweep_cmd(tmp_path / "local", *grid, "--jobs", "2"))
    assert local.returncode == 0, local.stdout + local.stderr
    rows_dask, rows_local = _rows(tmp_path / "dask"), _rows(tmp_path / "local")
    assert len(rows_dask) == 16 and rows_dask == rows_local
    retried_line = next(line for line in out.splitlines() if "retried after a lost worker" in line)
    n_retried = int(retried_line.split()[0])
    # the killed worker held at least the run it was on; nothing failed for good
    assert n_retried >= 1 and "0 failed for good" in retried_line, out
    assert all(not r["verdict"].startswith("error") for r in rows_dask)
    print(f"\nkilled worker 0 (pid {victim.pid}) after {killed_at}/16 results; {retried_line.strip()}")
    print("16 rows identical to the local pool's")


def test_dask_unreachable_is_one_line_exit_2(tmp_path):
    port = free_base_port()  # held by this process, nothing listens on it
    t0 = time.monotonic()
    proc = _run(
        _sweep_cmd(tmp_path / "x", "--duration", "1", "--dask", f"tcp://127.0.0.1:{port}", "--dask-timeout", "2"),
        timeout=120,
    )
    took = time.monotonic() - t0
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wavehil: error: cannot reach the Dask scheduler"), proc.stderr
    assert "Traceback" not in proc.stderr and not os.path.exists(tmp_path / "x" / "results.csv")
    # 2 s connect timeout + interpreter and distributed import; 30 s leaves a loaded machine room
    assert took < 30, took
    print(f"\n{lines[0]}  ({took:.1f} s)")


@pytest.mark.system
def test_dask_scheduler_without_workers_is_one_line_exit_2(tmp_path):
    cluster = LocalDaskCluster(str(tmp_path), nworkers=0)
    try:
        cluster.wait_for_workers(0, CLUSTER_DEADLINE_S)  # the scheduler answers
        proc = _run(_sweep_cmd(tmp_path / "x", "--duration", "1", "--dask", cluster.address, "--dask-timeout", "2"))
    finally:
        cluster.stop()
        wait_until(lambda: not dask_cluster_processes(cluster.port), 20, what="no scheduler left")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0] == f"wavehil: error: the Dask scheduler at {cluster.address} has no worker after 2 s", lines
    print(f"\n{lines[0]}")


def test_dask_with_jobs_is_refused(tmp_path, capsys):
    from wavehil.app.sweep import main

    rc = main(["--duration", "1", "--dask", "tcp://127.0.0.1:1", "--jobs", "2", "--out", str(tmp_path / "x")])
    assert rc == 2 and "--jobs sets the local pool" in capsys.readouterr().err


@pytest.mark.parametrize("address", ["nonsense", "tcp://127.0.0.1", "127.0.0.1:8786"])
def test_dask_malformed_address_exit_2(tmp_path, address, capsys):
    from wavehil.app.sweep import main

    rc = main(["--duration", "1", "--dask", address, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("wavehil: error: --dask expects"), err
    assert len(err.strip().splitlines()) == 1 and not os.path.exists(tmp_path / "x" / "results.csv")

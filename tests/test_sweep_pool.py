"""The local sweep pool when a worker dies mid-run (wavehil.app.sweep.LocalPool).

Before, the pool was a ``multiprocessing.Pool``: a worker killed mid-run (``kill -9``, the kernel's
out-of-memory killer) left ``imap_unordered`` waiting for its run for good, and the sweep hung.
Now the runs that were running go again one at a time, the one that kills its worker is told apart
from those beside it, and a run that always kills its worker gets an error row.

The work functions below stand in for the simulator (they are what the pool runs, module level so
that the workers can import them); the items are real sweep items.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from wavehil.app.simulator import SimConfig
from wavehil.app.sweep import LOCAL_RETRIES, LocalPool, SweepPoint, run_sweep

pytestmark = pytest.mark.system  # starts worker processes

MARKER_DIR = "WAVEHIL_TEST_MARKERS"


def _items(n: int):
    return [(SweepPoint(k, "passive", "budget", 0.0, 0.0, 0.0, 0), SimConfig(duration_s=1.0)) for k in range(n)]


def _die():
    os.kill(os.getpid(), signal.SIGKILL)


def _work_dies_once(item):
    """Run 2 kills its worker the first time (a marker file remembers it), then works."""
    point, _ = item
    time.sleep(0.05)  # let the runs overlap, so that others are running when the worker dies
    marker = os.path.join(os.environ[MARKER_DIR], f"died-{point.run}")
    if point.run == 2 and not os.path.exists(marker):
        open(marker, "w").close()
        _die()
    return {"run": point.run, "verdict": "ok", "pid": os.getpid()}


def _work_always_dies(item):
    point, _ = item
    time.sleep(0.05)
    if point.run == 3:
        _die()
    return {"run": point.run, "verdict": "ok", "pid": os.getpid()}


def test_a_worker_killed_mid_run_costs_only_that_run_which_is_retried(tmp_path, monkeypatch):
    monkeypatch.setenv(MARKER_DIR, str(tmp_path))
    pool = LocalPool(2, work=_work_dies_once)
    rows = run_sweep(_items(8), executor=pool, progress=False)
    print("rows", [(r["run"], r["verdict"]) for r in rows], "retried", pool.retried)
    assert [r["run"] for r in rows] == list(range(8)) and all(r["verdict"] == "ok" for r in rows)
    assert 2 in pool.retried and (tmp_path / "died-2").exists()
    # only the runs that were running when the worker died ran again: at most the pool's width
    assert len(pool.retried) <= 2


def test_a_run_that_always_kills_its_worker_gets_an_error_row_and_the_others_finish(monkeypatch):
    pool = LocalPool(2, work=_work_always_dies)
    rows = run_sweep(_items(6), executor=pool, progress=False)
    print("rows", [(r["run"], r["verdict"]) for r in rows], "retried", pool.retried)
    verdicts = {r["run"]: r["verdict"] for r in rows}
    assert verdicts[3] == f"error: worker died {LOCAL_RETRIES + 1} times running this run"
    # a run that only ran beside it is not blamed: it finishes normally when run on its own
    assert all(v == "ok" for k, v in verdicts.items() if k != 3) and len(verdicts) == 6
    assert 3 in pool.retried

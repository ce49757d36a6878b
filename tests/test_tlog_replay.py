"""A recorded run can be reported on and replayed into Zenoh (for the dashboard)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.support import signed_endpoint
from tests.test_runtime import ROOT, free_base_port, leftover
from wavehil.app.tlog import iter_records
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint

pytestmark = pytest.mark.system  # real processes / Zenoh sessions on loopback

CLI = [sys.executable, "-m", "wavehil"]


def test_report_and_replay_of_a_recorded_run(tmp_path):
    base = free_base_port()
    run = tmp_path / "run"
    subprocess.run(
        CLI
        + [
            "up",
            "--headless",
            "--quiet",
            "--base-port",
            str(base),
            "--duration",
            "6",
            "--setpoint",
            "1:0.5,0,-0.5,0",
            "--out",
            str(run),
        ],
        cwd=ROOT,
        check=True,
        timeout=120,
    )
    tlog = run / "run.tlog"
    assert tlog.exists() and (run / "run.tlog.keys").exists()
    # report straight from the log: rows rebuilt from the recorded telemetry
    subprocess.run(CLI + ["report", str(tlog), "--quiet"], cwd=ROOT, check=True, timeout=120)
    rep = tmp_path / "run" / "run.tlog.report"
    assert (rep / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((rep / "summary.json").read_text())
    live = json.loads((run / "summary.json").read_text())
    assert summary["stable"] and summary["controller"] == "passive"
    # the last recorded position is ≤ one telemetry period before the end, with the vehicle at rest:
    # the same final error as the live summary's (from the vehicle's own final state) to 1 mm
    assert abs(summary["final_error_m"] - live["final_error_m"]) < 1e-3
    assert abs(summary["packets"]["up"]["sent"] - live["packets"]["up"]["sent"]) <= 10  # stats are sampled at 10 Hz
    # replay into Zenoh at 4x and receive the vehicle's positions as a dashboard would
    rbase = free_base_port()
    transport = TransportConfig(mode="peer", connect=(local_endpoint("vehicle", rbase),))
    ep = signed_endpoint(254, 1)  # the replay signs afresh: a live verifier takes its frames
    seen = []
    # the replay listens where a dashboard looks for the vehicle and waits for a subscriber
    proc = subprocess.Popen(
        CLI + ["tlog", "replay", str(tlog), "--speed", "4", "--base-port", str(rbase)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    with Node("tester", Keys(1), transport) as node:
        node.subscribe(Keys(1).telemetry, "tel")
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        for item in node.drain():
            seen += [m for m in ep.parse(item.payload) if m.get_type() == "LOCAL_POSITION_NED"]
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["records"] > 1000
    assert len(seen) >= 295  # 6 s of 50 Hz positions: all of them (the replay waited for us)
    # every replayed position is the recorded one of its time stamp, to the bit (float32 telemetry),
    # the last one included: what the replay sends is the recording, wherever a loaded machine had
    # flown the vehicle by then (it need not be at the setpoint)
    recorded = {
        r.msg.time_boot_ms: (r.msg.x, r.msg.y, r.msg.z)
        for r in iter_records(str(tlog))
        if r.type == "LOCAL_POSITION_NED"
    }
    print(f"replayed {len(seen)} of {len(recorded)} recorded positions; last x {seen[-1].x:.4f} m")
    assert all((m.x, m.y, m.z) == recorded[m.time_boot_ms] for m in seen)
    assert seen[-1].time_boot_ms == max(recorded)
    assert ep.rejects.total == 0, ep.rejects.as_dict()  # no recorded (stale, replayed) signature was sent
    assert not leftover(base) and not leftover(rbase)

""".tlog recording and replay (wavehil.app.tlog).

A real `wavehil up` run is recorded by a tap on a separate Zenoh node; the log is
then read back three ways (our reader, pymavlink's mavlogdump through the dump
wrapper, replay) and its frame counts are reconciled with what every process
says it sent.  Loopback only, bounded waits, every process checked gone.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from types import SimpleNamespace

import pytest

from tests.support import free_base_port as _free_base_port  # noqa: E402
from tests.support import leftover  # noqa: E402
from wavehil.app.tlog import (
    INDEX_SUFFIX,
    REPLAY_SAFE_KEYS,
    TlogFormatError,
    TlogRecorder,
    attach,
    iter_records,
    read_index,
    read_tlog,
    replay,
    split_frames,
    tlog_counts,
    zenoh_publisher,
)
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.signing import strip_signature  # noqa: E402
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable
WAVE = "WAVEHIL_WAVE_SAMPLE"


def free_base_port() -> int:
    return _free_base_port(10000)


def fast_retry(connect=(), listen=()) -> TransportConfig:
    """Loopback peer that retries its connects every ≤ 200 ms (the default backs off to 4 s)."""
    return TransportConfig(
        mode="peer",
        connect=tuple(connect),
        listen=tuple(listen),
        extra=(("connect/retry", {"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 1.5}),),
    )


# --------------------------------------------------------------------------- recorder / reader units
def test_recorder_reader_roundtrip(tmp_path):
    ep = MavEndpoint(1, 1)
    path = str(tmp_path / "unit.tlog")
    t0 = 1_700_000_000.0
    hb = ep.heartbeat()
    att, pos = ep.attitude(10, 0.1, 0.2, 0.3, 0, 0, 0), ep.local_position_ned(10, 1, 2, 3, 0, 0, 0)
    wave = ep.wave_sample(
        time_usec=1, energy=0.5, seq=7, period_us=20000, vehicle_id=1, direction=0, values=[1.0, 2.0, 3.0, 4.0]
    )
    bad_crc = bytearray(ep.heartbeat())
    bad_crc[-1] ^= 0xFF
    with TlogRecorder(path) as rec:
        assert rec.record(hb, t0, "telemetry") == 1
        assert rec.record(att + pos, t0 + 0.010, "telemetry") == 2  # one payload, two frames, one time
        assert rec.record(wave, t0 + 0.005, "wave/up/raw") == 1  # earlier than the last: clamped
        for junk in (b"", b"garbage", wave[:20], wave + b"\x00", b"\xfe\x09" + bytes(15)):
            assert rec.record(junk, t0 + 0.02, "events") == 0
        assert rec.record(bytes(bad_crc), t0 + 0.03, "telemetry") == 1  # frames fine, CRC bad: kept as it came
        s = rec.summary()
    assert s["records"] == 5 and s["clamped"] == 1 and s["max_clamp_us"] == 5000
    assert s["by_key"] == {
        "telemetry": {"HEARTBEAT": 2, "ATTITUDE": 1, "LOCAL_POSITION_NED": 1},
        "wave/up/raw": {WAVE: 1},
    }
    assert s["unframed"] == {"events": {"empty": 1, "bad_magic": 2, "truncated": 1, "trailing_bytes": 1}}
    # on disk: 8-byte big-endian µs + the raw frame, exactly
    raw = open(path, "rb").read()
    assert raw[:8] == struct.pack(">Q", round(t0 * 1e6)) and raw[8 : 8 + len(hb)] == hb
    assert len(raw) == s["bytes"] == 5 * 8 + len(hb) + len(att) + len(pos) + len(wave) + len(bad_crc)
    recs = list(iter_records(path))
    assert [r.type for r in recs] == ["HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", WAVE, "BAD_DATA"]
    assert [r.key for r in recs] == ["telemetry"] * 3 + ["wave/up/raw", "telemetry"]
    assert [round((r.t_unix - t0) * 1e3, 3) for r in recs] == [0.0, 10.0, 10.0, 10.0, 30.0]
    assert recs[3].msg.seq == 7 and list(recs[3].msg.values[:4]) == [1.0, 2.0, 3.0, 4.0]
    assert recs[1].msg._timestamp == recs[1].t_unix
    assert [m.get_type() for _, m in read_tlog(path)] == ["HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", WAVE]
    assert read_index(path) == ["telemetry"] * 3 + ["wave/up/raw", "telemetry"]
    assert tlog_counts(path)["telemetry"] == {"HEARTBEAT": 1, "ATTITUDE": 1, "LOCAL_POSITION_NED": 1, "BAD_DATA": 1}
    # a writer killed inside a record: the reader stops at the last whole one
    with open(path, "ab") as fh:
        fh.write(struct.pack(">Q", 1) + hb[:5])
    assert len(list(iter_records(path))) == 5
    # a log that is not records fails loudly
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(struct.pack(">Q", 1) + b"\x00" * 20)
    with pytest.raises(TlogFormatError):
        list(iter_records(str(bad)))
    # without an index: keys are None, everything else the same
    os.remove(path + INDEX_SUFFIX)
    assert [r.key for r in iter_records(path)] == [None] * 5
    assert split_frames(hb + hb) == ([hb, hb], None)


def test_signed_frames_are_recorded_and_read(tmp_path):
    """A signed frame (incompat flag 1, +13 bytes) is one record and decodes; the signature is not checked
    offline (a log holds each signed wave frame twice, raw and delivered, which a verifier calls a replay)."""
    from wavehil.shared.mavlink import wavehil_v20 as mav

    signer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.link_id = 2
    signer.signing.timestamp = 1
    signed = signer.heartbeat_encode(2, 12, 0, 0, 4).pack(signer)
    assert signed[2] == 1 and len(signed) == 12 + 9 + 13
    path = str(tmp_path / "signed.tlog")
    with TlogRecorder(path) as rec:
        assert rec.record(signed, 1.0, "telemetry") == 1
        assert rec.record(signed + signed, 2.0, "telemetry") == 2
        assert rec.record(signed[:-1], 3.0, "telemetry") == 0  # signature cut short: not whole frames
    recs = list(iter_records(path))
    assert [r.type for r in recs] == ["HEARTBEAT"] * 3 and all(r.frame == signed for r in recs)
    tampered = bytearray(signed)
    tampered[12] ^= 1  # payload bit: the CRC catches it
    with TlogRecorder(path) as rec:
        rec.record(bytes(tampered), 1.0)
    assert [r.type for r in iter_records(path)] == ["BAD_DATA"]


# --------------------------------------------------------------------------- a recorded run
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """`wavehil up --duration 6` recorded by a tap on a separate node, attached before the run starts."""
    tmp = tmp_path_factory.mktemp("tlog")
    base = free_base_port()
    run_dir = tmp / "run"
    path = str(tmp / "run.tlog")
    peers = [local_endpoint(r, base) for r in ("netem", "vehicle", "ground")]
    node = Node("recorder", Keys(1), fast_retry(connect=peers))
    try:
        tap = attach(node, path)
        t_start = time.time()
        proc = subprocess.run(
            [
                PY,
                "-m",
                "wavehil",
                "up",
                "--headless",
                "--quiet",
                "--duration",
                "6",
                "--base-port",
                str(base),
                "--setpoint",
                "1:1,0.5,-1,0.3",
                "--out",
                str(run_dir),
                "--json",
                str(tmp / "summary.json"),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        t_end = time.time()
        assert proc.returncode == 0, proc.stderr[-3000:]
        children = {r: json.loads((run_dir / f"{r}.json").read_text()) for r in ("vehicle", "ground", "netem")}
        want = {
            ("wave/up/raw", WAVE): children["vehicle"]["up_sent"],
            ("wave/down/raw", WAVE): children["ground"]["down_sent"],
            ("wave/up/delivered", WAVE): children["netem"]["forwarded"]["up"],
            ("wave/down/delivered", WAVE): children["netem"]["forwarded"]["down"],
        }
        # the last frames may still be between the children's sockets and the tap's queue: wait for them (bounded)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(tap.recorder.counts[k] < n for k, n in want.items()):
            time.sleep(0.05)
        assert tap.wait_idle(0.2, 5.0)  # nothing else in flight (what the launcher would do before close)
        summary = tap.close()
    finally:
        node.close()
    assert not leftover(base), "processes left behind"
    return SimpleNamespace(
        path=path,
        summary=summary,
        children=children,
        want=want,
        run_dir=run_dir,
        up=json.loads((tmp / "summary.json").read_text()),
        t_start=t_start,
        t_end=t_end,
    )


@pytest.mark.system
def test_frame_counts_reconcile_with_the_processes(recorded):
    """No frame lost between transport and log: every count is an equality with a sender's own count.

    raw keys = what the vehicle / ground station say they published; delivered keys = what the shim says it
    forwarded (= the `up` summary's `delivered`).  The one count that is not an equality is the shim's own
    `sent` (the `up` summary's `packets.<dir>.sent`): the shim counts a frame when its loop takes it from its
    queue, and at the end the launcher SIGINTs the shim first; frames still queued in the shim then, or
    published by the vehicle / ground station before their own SIGINT takes effect, are in the log (the tap
    is still subscribed) but not in `sent`.  Observed 0 in every run here; bounded by 25 frames (0.5 s at
    T_N = 20 ms, room for a loaded machine).
    """
    rec, want = recorded.summary, recorded.want
    by_key = rec["by_key"]
    for (key, kind), n in want.items():
        assert n > 200, (key, n)  # 6 s at 50 Hz
        assert by_key[key][kind] == n, (key, by_key[key][kind], n)
    assert rec["unframed"] == {} and rec["samples"] == rec["records"]
    # the file says the same as the recorder's counters (per key via the index, per type)
    assert tlog_counts(recorded.path) == by_key
    for d in ("up", "down"):
        p = recorded.up["packets"][d]
        raw = by_key[f"wave/{d}/raw"][WAVE]
        assert by_key[f"wave/{d}/delivered"][WAVE] == p["delivered"] == recorded.children["netem"]["forwarded"][d]
        assert 0 <= raw - p["sent"] <= 25, (d, raw, p["sent"])
        assert p["dropped"] == 0
    # and from the payloads: per key the wave seqs only increase; the shim forwarded the raw stream in order
    # and without loss (delivered = a prefix of raw, the missing tail is the shutdown window above)
    seqs = {k: [] for k in ("wave/up/raw", "wave/up/delivered", "wave/down/raw", "wave/down/delivered")}
    texts = []
    for r in iter_records(recorded.path):
        if r.type == WAVE:
            seqs[r.key].append(r.msg.seq)
            assert r.msg.direction == (0 if "/up/" in r.key else 1)
        elif r.type == "STATUSTEXT":
            texts.append(r.msg.text)
    for d, sender in (("up", "vehicle"), ("down", "ground")):
        raw, delivered = seqs[f"wave/{d}/raw"], seqs[f"wave/{d}/delivered"]
        assert all(b > a for a, b in zip(raw, raw[1:])), f"{d}: duplicate or reordered"
        assert delivered == raw[: len(delivered)]
        # a gap in j is a tick the sender skipped after a stall (this machine is shared), and it says so
        gaps = raw[-1] - raw[0] + 1 - len(raw)
        assert gaps == 0 or any(t.startswith(f"{sender}: stalled") for t in texts), (d, gaps, texts)
    assert seqs["wave/up/raw"][0] == 1  # the passive vehicle sends u_s(j) from j = 1: nothing missed at start
    assert seqs["wave/down/raw"][0] == 0  # the ground station sends v_c(j) from j = 0
    # (the launcher's `start` frames do not reach this tap: the launcher listens on no port, and peers do not
    # forward between peers; a tap inside the launcher records them too)
    for key in ("telemetry", "ground", "netem/stats", "events"):
        assert key in by_key, key
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "WAVEHIL_LOOP_STATUS"} <= set(by_key["telemetry"])


@pytest.mark.system
def test_timestamps_monotonic_and_in_the_run(recorded):
    times = [r.t_unix for r in iter_records(recorded.path, decode=False)]
    assert all(b >= a for a, b in zip(times, times[1:]))
    assert recorded.t_start <= times[0] and times[-1] <= recorded.t_end + 1.0
    assert 6.0 <= times[-1] - times[0] <= recorded.t_end - recorded.t_start
    # the clamp that keeps them monotonic corrects cross-thread enqueue races (µs to a few ms when a Zenoh
    # thread is descheduled between stamping and enqueueing), not the shape of the log
    assert recorded.summary["max_clamp_us"] < 100_000


@pytest.mark.system
def test_mavlogdump_reads_the_log_with_the_project_dialect(recorded):
    proc = subprocess.run(
        [PY, "-m", "wavehil.app.tlog", "dump", recorded.path], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    dumped = Counter()
    for line in proc.stdout.splitlines():
        head, sep, rest = line.partition(": ")
        if sep:
            dumped[rest.split(" ", 1)[0]] += 1
    ours = Counter(m.get_type() for _, m in read_tlog(recorded.path))
    assert dumped == ours
    for kind in (
        WAVE,
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "HEARTBEAT",
        "WAVEHIL_LOOP_STATUS",
        "WAVEHIL_GROUND_STATUS",
        "WAVEHIL_LINK_STATS",
        "STATUSTEXT",
    ):
        assert dumped[kind] > 0, kind
    assert not any(k.startswith("UNKNOWN_") for k in dumped) and "BAD_DATA" not in dumped
    # mavlogdump's own filters work too
    proc = subprocess.run(
        [PY, "-m", "wavehil.app.tlog", "dump", recorded.path, "--types", "WAVEHIL_LOOP_STATUS", "--format", "json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(rows) == ours["WAVEHIL_LOOP_STATUS"] and rows[-1]["data"]["controller"] == 0


@pytest.mark.system
def test_replay_reproduces_sequence_and_timing(recorded):
    """Same frames, same keys, same order, on the recorded schedule.

    Schedule (fake clock and sleep): every record is emitted at its recorded offset / speed, to 1 µs.
    Real time at 4x: the same order, no record ever emitted before its time (1 ms clock slack),
    and the whole replay takes at least the recorded span / 4.  How *late* records are is a
    property of the machine's load, measured by ``bench/bench_replay.py``, not asserted here.
    """
    original = list(iter_records(recorded.path))
    t0 = original[0].t_unix

    class FakeTime:
        now = 1000.0

        def clock(self):
            return self.now

        def sleep(self, dt):
            self.now += dt

    fake = FakeTime()
    emitted = []
    stats = replay(
        recorded.path,
        speed=4.0,
        publish=lambda rec: emitted.append((fake.now, rec)),
        clock=fake.clock,
        sleep=fake.sleep,
    )
    assert [(r.frame, r.key) for _, r in emitted] == [(r.frame, r.key) for r in original]
    assert stats["records"] == len(original)
    assert max(abs((w - 1000.0) - (r.t_unix - t0) / 4.0) for w, r in emitted) < 1e-6
    # real time
    emitted = []
    clock = time.monotonic
    w0 = clock()
    stats = replay(recorded.path, speed=4.0, publish=lambda rec: emitted.append((clock(), rec)))
    assert [(r.frame, r.key) for _, r in emitted] == [(r.frame, r.key) for r in original]
    lead = [(r.t_unix - t0) / 4.0 - (w - w0) for w, r in emitted]  # > 0: emitted before its time
    lateness = sorted(-x for x in lead)
    print(
        f"replay lateness at 4x: median {1e3 * lateness[len(lateness) // 2]:.2f} ms, "
        f"max {1e3 * lateness[-1]:.1f} ms over {len(lateness)} records"
    )
    assert max(lead) < 1e-3, f"a record went out {1e3 * max(lead):.2f} ms early"
    span = (original[-1].t_unix - t0) / 4.0
    assert stats["wall_s"] >= span - 1e-3
    # key filter and early stop
    only = []
    replay(recorded.path, speed=0, publish=only.append, keys=["ground"])
    # the ground key carries the ground status and the commanded (shaped) reference
    assert len(only) == sum(recorded.summary["by_key"]["ground"].values())
    assert set(recorded.summary["by_key"]["ground"]) == {"WAVEHIL_GROUND_STATUS", "POSITION_TARGET_LOCAL_NED"}
    stop = threading.Event()
    stop.set()
    assert replay(recorded.path, speed=1.0, publish=only.append, stop=stop)["records"] == 0


@pytest.mark.system
def test_replay_into_zenoh_for_a_dashboard(recorded):
    """zenoh_publisher re-publishes the dashboard's keys (not wave/setpoint/mode) under another vehicle id."""
    port = free_base_port()
    listen = f"tcp/127.0.0.1:{port}"
    with (
        Node("replayer", Keys(9), fast_retry(listen=[listen])) as pub_node,
        Node("viewer", Keys(9), fast_retry(connect=[listen]), announce=False) as sub_node,
    ):
        pub_node.watch_presence()
        sub_node.watch_presence()
        assert not sub_node.presence.wait_for({"replayer"}, 10)
        sub_node.subscribe("wavehil/9/**", "replayed")
        # the subscriber's declaration must have reached the publisher: probe until a sample gets through
        probe = pub_node.publisher("wavehil/9/probe")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not sub_node.drain():
            probe.put(b"probe")
            time.sleep(0.05)
        stats = replay(recorded.path, speed=20.0, publish=zenoh_publisher(pub_node))
        # without a signer the replay sends each frame unsigned: its recorded signature is stale
        wanted = [
            strip_signature(r.frame) for r in iter_records(recorded.path, decode=False) if r.key in REPLAY_SAFE_KEYS
        ]
        assert stats["records"] == len(list(iter_records(recorded.path, decode=False)))
        got = []
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(got) < len(wanted):
            got += [item.payload for item in sub_node.drain() if item.payload != b"probe"]
            time.sleep(0.02)
    assert len(got) == len(wanted) and sorted(got) == sorted(wanted)

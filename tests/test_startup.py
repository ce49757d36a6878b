"""Start-up: a command imports only what it uses; the compile cache; the first-run message.

Behaviour, not timing (bench/bench_startup.py measures the times): which heavy libraries a
command's ``--help`` loads, seen in ``sys.modules`` of a fresh interpreter; where the numba
cache goes when the kernels' folders are read-only; that a run about to compile says so.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from wavehil.app import cli
from wavehil.shared import jitcache

ROOT = Path(__file__).resolve().parents[1]
#: the libraries that take seconds to load and that only some commands need when they run
HEAVY = ("textual", "zenoh", "numba", "scipy")
#: every command line whose --help is checked: each subcommand, and tlog's own subcommands
HELP_COMMANDS = [
    [],
    ["sim"],
    *([name] for name in cli.COMMANDS),
    ["tlog", "dump"],
    ["tlog", "stats"],
    ["tlog", "replay"],
]

_PROBE = """
import json, sys
from wavehil.app.cli import main
try:
    main(sys.argv[1:] + ["--help"])
except SystemExit as exc:
    code = exc.code
heavy = sorted({m.split(".")[0] for m in sys.modules} & set(%r))
sys.stdout.write("\\n" + json.dumps({"code": code, "heavy": heavy}))
"""


def _help_probe(words: list[str]) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE % (HEAVY,), *words],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    help_text, _, last = proc.stdout.rpartition("\n")
    result = json.loads(last)
    result["help"] = help_text
    return result


@pytest.mark.parametrize("words", HELP_COMMANDS, ids=lambda w: " ".join(w) or "wavehil")
def test_help_loads_no_heavy_library(words):
    got = _help_probe(words)
    print(f"wavehil {' '.join(words)} --help: exit {got['code']}, heavy modules loaded: {got['heavy']}")
    assert got["code"] == 0
    assert "usage: wavehil" in got["help"]
    assert got["heavy"] == []


def test_the_command_table_matches_what_the_modules_register():
    # `wavehil --help` lists the commands from cli.COMMANDS without importing their modules:
    # the table must name the commands the modules really add, with their own one-line help
    full = cli.build_parser(cli.ALL)
    quick = cli.build_parser(None)

    def listing(parser):
        action = next(a for a in parser._actions if a.dest == "command")
        return [(c.dest, c.help) for c in action._choices_actions]

    print(listing(full))
    assert listing(quick) == listing(full)
    assert list(cli.COMMANDS) == [name for name, _ in listing(full) if name != "sim"]
    assert quick.format_help() == full.format_help()


def test_a_subcommand_parser_is_the_full_parsers():
    # built alone (its module only), a command parses exactly as in the complete parser
    argv = ["sweep", "--delay-ms", "0,100", "--seed", "0,1", "--out", "x"]
    assert vars(cli.build_parser("sweep").parse_args(argv)) == vars(cli.build_parser(cli.ALL).parse_args(argv))
    argv = ["sim", "--duration", "2", "--delay-ms", "50"]
    assert vars(cli.build_parser("sim").parse_args(argv)) == vars(cli.build_parser(cli.ALL).parse_args(argv))


def test_cache_dir_is_next_to_the_kernels_and_named_after_their_sources(tmp_path):
    (tmp_path / "pkg").mkdir()  # a writable package folder, no __pycache__ yet
    env: dict[str, str] = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    got = jitcache.configure_cache_dir(env, folders=[str(tmp_path / "pkg" / "__pycache__")], fingerprint="f00d")
    assert got == env["NUMBA_CACHE_DIR"] == str(tmp_path / "pkg" / "__pycache__" / "numba-f00d")
    assert os.path.isdir(got)


def test_the_fingerprint_changes_with_any_kernel_source_and_only_with_them(tmp_path):
    # numba stamps a kernel's cache with its own file only: quadrotor.py's kernels compile
    # backstepping.py's controller in, so an edit there alone must give a fresh cache folder too
    for rel in jitcache.KERNEL_SOURCES:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(f"# {rel}\n")
    (tmp_path / "vehicle" / "node.py").write_text("# not a kernel source\n")
    before = jitcache.kernel_fingerprint(str(tmp_path))
    (tmp_path / "vehicle" / "node.py").write_text("# edited\n")
    assert jitcache.kernel_fingerprint(str(tmp_path)) == before
    (tmp_path / "vehicle" / "backstepping.py").write_text("# the controller changed\n")
    after = jitcache.kernel_fingerprint(str(tmp_path))
    assert after != before and len(after) == 16
    # the installed package's own sources are all there (a missing one would hash as missing)
    here = os.path.dirname(os.path.dirname(jitcache.__file__))
    assert all(os.path.isfile(os.path.join(here, rel)) for rel in jitcache.KERNEL_SOURCES)


def test_cache_dir_falls_back_to_the_user_cache_when_the_package_is_read_only(tmp_path):
    pkg = tmp_path / "site-packages" / "wavehil" / "vehicle"
    pkg.mkdir(parents=True)
    pkg.chmod(0o555)  # an installed wheel the user cannot write to
    try:
        if os.access(pkg, os.W_OK):
            pytest.skip("running as a user who can write to read-only folders (root)")
        env: dict[str, str] = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
        got = jitcache.configure_cache_dir(env, folders=[str(pkg / "__pycache__")], fingerprint="f00d")
    finally:
        pkg.chmod(0o755)
    print("cache dir:", got)
    assert got == str(tmp_path / "cache" / "wavehil" / "numba" / "f00d") == env["NUMBA_CACHE_DIR"]
    assert os.path.isdir(got)


def test_cache_dir_decision_with_a_folder_nobody_can_create(tmp_path):
    # as root nothing is read-only, so the "not writable" case is made of a path under a file
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    env: dict[str, str] = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    got = jitcache.configure_cache_dir(env, folders=[str(blocker / "pkg" / "__pycache__")], fingerprint="f00d")
    assert got == env["NUMBA_CACHE_DIR"] == str(tmp_path / "cache" / "wavehil" / "numba" / "f00d")
    # the user cache unusable too: the temporary directory's folder
    env = {"XDG_CACHE_HOME": str(blocker / "cache")}
    got = jitcache.configure_cache_dir(env, folders=[str(blocker / "pkg" / "__pycache__")], fingerprint="f00d")
    assert got == env["NUMBA_CACHE_DIR"] and os.path.basename(got) == "f00d"
    assert os.path.dirname(os.path.dirname(got)) == tempfile.gettempdir()
    assert os.path.basename(os.path.dirname(got)).startswith("wavehil-numba-") and os.path.isdir(got)


def test_the_users_own_numba_cache_dir_wins(tmp_path):
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "mine")}
    assert jitcache.configure_cache_dir(env, folders=["/nonexistent/x/__pycache__"]) == str(tmp_path / "mine")
    assert env == {"NUMBA_CACHE_DIR": str(tmp_path / "mine")}


_ANNOUNCE = """
import sys
from wavehil.app.warmup import announce_compile
printed = announce_compile(sys.stderr, "probe")
if "--compile" in sys.argv:
    from wavehil.app.simulator import SimConfig, simulate
    simulate(SimConfig(duration_s=0.2))
print(printed)
"""


def test_first_run_message_shown_when_compiling_and_not_after(tmp_path):
    # a fresh compile cache: the run must compile and says so; once compiled, it says nothing
    # (under the JIT: with the ahead-of-time extension nothing compiles, tests/test_aot.py)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "WAVEHIL_AOT": "0"}

    def probe(*flags):
        proc = subprocess.run(
            [sys.executable, "-c", _ANNOUNCE, *flags], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        print(proc.stderr.strip() or "(nothing on stderr)")
        return proc.stdout.split()[-1] == "True", proc.stderr

    printed, err = probe("--compile")
    assert printed and jitcache.COMPILING_MESSAGE in err
    printed, err = probe()
    assert not printed and jitcache.COMPILING_MESSAGE not in err


def test_the_local_mesh_retries_connects_within_half_a_second():
    # `wavehil up` opens its session before its children listen, and a child may start before the
    # others: with Zenoh's default retry (1 s doubling to 4 s) a connection came up to 4 s after the
    # peer's port opened.  Every local-mesh config, the launcher's included, retries faster.
    from wavehil.shared.transport import LOCAL_CONNECT_RETRY_MS, TransportConfig, local_mesh

    for role in ("vehicle", "ground", "netem", "dashboard"):
        retry = json.loads(local_mesh(role, 20000).zenoh_config().get_json("connect/retry"))
        print(role, retry)
        assert retry["period_init_ms"] == LOCAL_CONNECT_RETRY_MS[0] <= 100
        assert retry["period_max_ms"] == LOCAL_CONNECT_RETRY_MS[1] <= 500
    # a user's own Zenoh settings (--zenoh-config) still win
    mine = {"period_init_ms": 2000, "period_max_ms": 8000, "period_increase_factor": 2}
    cfg = TransportConfig(connect_retry_ms=LOCAL_CONNECT_RETRY_MS, extra=(("connect/retry", mine),)).zenoh_config()
    assert json.loads(cfg.get_json("connect/retry")) == mine


def test_the_local_mesh_opens_without_waiting_for_its_peers():
    # in peer mode zenoh.open waits up to 500 ms for its connect endpoints; on the local mesh every
    # process of `wavehil up` opened before the others listened and sat the wait out before building.
    # The local mesh (and the launcher's session) return at once; the liveliness tokens say when
    # the peers are there.  Elsewhere (--connect, routers) Zenoh's default stays.
    from wavehil.shared.transport import TransportConfig, local_mesh

    key = "open/return_conditions/connect_scouted"
    for role in ("vehicle", "ground", "netem", "dashboard"):
        got = json.loads(local_mesh(role, 20000).zenoh_config().get_json(key))
        print(role, key, got)
        assert got is False
    assert json.loads(TransportConfig(connect=("tcp/10.0.0.1:7447",)).zenoh_config().get_json(key)) is None
    # a user's own setting wins
    cfg = TransportConfig(wait_for_peers_at_open=False, extra=((key, True),)).zenoh_config()
    assert json.loads(cfg.get_json(key)) is True


_WARM_UP_PROBE = """
import numpy as np
import wavehil.shared.sampling, wavehil.shared.waves, wavehil.vehicle.backstepping, wavehil.vehicle.quadrotor
from wavehil.groundstation.node import GroundNode
from wavehil.shared.config import LoopConfig
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.vehicle.node import VehicleNode

from wavehil.shared import kernels

def loaded():  # every kernel's compiled signatures (numba's dispatcher of each, wavehil.shared.kernels)
    return {(k.key, s) for k in kernels.registered() for s in k.dispatcher.signatures}

codec = MavlinkWaveCodec(4, system_id=1)
cfg = LoopConfig()
vehicle, ground = VehicleNode(cfg, codec), GroundNode(cfg, codec)
vehicle.warm_up()
ground.warm_up()
before = loaded()
down = []
for j in range(60):  # a step at t = 0.4 s: every stage of a tick runs
    t = j * cfg.period_s
    up = vehicle.sample(j, t)
    out = ground.tick(j, t, [("up", f) for f in up])
    vehicle.receive(j, t, [("down", f) for f in down])
    down = out.frames
    vehicle.advance_block()
    vehicle.loop.outputs()
print(sorted(loaded() - before))
"""


def test_warm_up_loads_every_kernel_a_tick_uses():
    # a kernel first loaded (on a first run: compiled, ~20 s) in flight stalls the real-time loop; in a
    # fresh process nothing is loaded until used, so what a tick loads after warm_up() is what it missed
    # under the JIT (with the ahead-of-time extension nothing loads in flight: tests/test_aot.py
    # checks that a run never imports numba)
    env = {**os.environ, "WAVEHIL_AOT": "0"}
    out = subprocess.run([sys.executable, "-c", _WARM_UP_PROBE], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    print("loaded in flight after warm_up:", out.stdout.strip())
    assert out.stdout.strip() == "[]"


_BLAS_PROBE = """
import json, sys
from wavehil.app.simulator import SimConfig, simulate
simulate(SimConfig(duration_s=0.2))
import numba.np.arraymath
print(json.dumps({"scipy.linalg": "scipy.linalg" in sys.modules, "blas": numba.np.arraymath._HAVE_BLAS}))
"""


def test_a_run_skips_numbas_blas_probe():
    # numba's array-math registry probes for SciPy's BLAS when the first kernel loads, importing the
    # whole of scipy.linalg (0.4 s of every start); a run loads its kernels without that import
    env = {**os.environ, "WAVEHIL_AOT": "0"}  # the JIT's start (the ahead-of-time kernels never import numba)
    proc = subprocess.run(
        [sys.executable, "-c", _BLAS_PROBE], cwd=ROOT, capture_output=True, text=True, timeout=600, env=env
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    print(got)
    assert got == {"scipy.linalg": False, "blas": False}
    # afterwards scipy.linalg imports as usual (the lag model's expm needs it)
    assert jitcache.skip_blas_probe() in (True, False)
    import scipy.linalg

    assert callable(scipy.linalg.expm)


def test_no_kernel_uses_what_the_blas_probe_decides():
    # the probe's answer only picks numba's implementation of np.correlate / np.convolve: with no
    # kernel calling them, skipping it cannot change a compiled kernel
    import inspect

    from wavehil.app.warmup import flight_kernels

    kernels = flight_kernels()
    assert len(kernels) > 10
    for kernel in kernels:
        source = inspect.getsource(kernel.py_func)
        assert "correlate" not in source and "convolve" not in source, kernel.py_func.__qualname__

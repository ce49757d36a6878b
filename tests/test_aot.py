"""The ahead-of-time flight kernels (``wavehil compile``, wavehil.shared.kernels): same rows, no numba.

The runs use an extension in a temporary folder (``XDG_CACHE_HOME`` points there and the
kernels' own ``__pycache__`` is hidden from the search): a copy of the one ``wavehil compile``
built for these sources (scripts/test.sh builds it), else one built here once per module (~20 s).
The runs are subprocesses, so that each starts with no kernel loaded.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wavehil.shared import kernels
from wavehil.shared.jitcache import kernel_fingerprint

ROOT = Path(__file__).resolve().parents[1]

#: a short run through the impaired link, the sensor noise and the failsafe: rows, summary, and
#: what the process loaded (the extension or numba)
_RUN = """
import json, sys
import numpy as np
from wavehil.shared import kernels
kernels.extension_folders = lambda environ=None, _f=kernels.extension_folders: _f(environ)[1:]  # not the checkout's
from wavehil.app.cli import build_parser
from wavehil.app.flags import resolve_loop, sim_config
from wavehil.app.simulator import Simulation
argv = ["sim", "--duration", "3", "--setpoint", "0.5:1,0.5,-1,0.3", "--delay-ms", "80", "--jitter-ms", "20",
        "--loss", "0.1", "--blackout", "1:2", "--failsafe", "hold", "--sensor-noise", "position=0.02,velocity=0.05",
        "--wind", "1,2,0", "--seed", "5"]
args = build_parser("sim").parse_args(argv)
resolve_loop(args)
r = Simulation(sim_config(args)).run(None)
np.save(sys.argv[1], np.ascontiguousarray(r.rows))
from wavehil.app.warmup import announce_compile
said = announce_compile(sys.stderr, "probe") if "--announce" in sys.argv else None
print(json.dumps({"aot": kernels.aot_loaded(), "numba": "numba" in sys.modules, "reason": kernels.aot_reason(),
                  "said": said}))
"""


def _env(tmp: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != kernels.AOT_ENV}
    env["XDG_CACHE_HOME"] = str(tmp / "cache")
    env.update(extra)
    return env


def _run(tmp: Path, name: str, env: dict[str, str], *flags: str) -> tuple[np.ndarray, dict, str]:
    out = tmp / f"{name}.npy"
    proc = subprocess.run(
        [sys.executable, "-c", _RUN, str(out), *flags], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    print(name, info, proc.stderr.strip()[-500:])
    return np.load(out), info, proc.stderr


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(temporary folder, extension path): ``wavehil compile`` run into ``tmp/cache/wavehil/aot``."""
    from wavehil.app.compile import c_compiler

    if c_compiler() is None:
        pytest.skip("no C compiler: wavehil compile builds nothing (tested in test_compile_without_a_c_compiler)")
    tmp = tmp_path_factory.mktemp("aot")
    folder = tmp / "cache" / "wavehil" / "aot"
    mine = kernels.find_extension()
    if mine is not None and _build_of(mine) == kernels.build_tag():
        # the one scripts/test.sh built (`wavehil compile`) for these sources: copied, not rebuilt (~20 s)
        folder.mkdir(parents=True)
        for name in kernels.extension_files(mine):
            shutil.copy(name, folder / os.path.basename(name))
        print("using the built extension", mine)
    else:
        script = (
            "import sys\n"
            "from wavehil.shared import kernels\n"
            "kernels.extension_folders = lambda environ=None, _f=kernels.extension_folders: _f(environ)[1:]\n"
            "from wavehil.app.cli import main\n"
            "sys.exit(main(['compile', '--force']))\n"
        )
        proc = subprocess.run(
            [sys.executable, "-c", script], cwd=ROOT, env=_env(tmp), capture_output=True, text=True, timeout=900
        )
        print(proc.stderr)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "wrote" in proc.stderr and "signatures" in proc.stderr
    path = tmp / "cache" / "wavehil" / "aot" / (kernels.extension_name() + kernels.extension_suffix())
    files = kernels.extension_files(str(path))
    assert len(files) >= 3 and all(os.path.isfile(f) for f in files), files
    return tmp, path


def _build_of(path: str) -> object:
    try:
        return json.loads(Path(path + ".json").read_text()).get("build")
    except (OSError, ValueError):
        return None


def test_aot_rows_are_the_jits_bit_for_bit_and_numba_is_not_imported(built):
    tmp, _ = built
    rows_aot, info_aot, _ = _run(tmp, "aot", _env(tmp))
    assert info_aot["aot"] is True and info_aot["numba"] is False
    rows_jit, info_jit, _ = _run(tmp, "jit", _env(tmp, **{kernels.AOT_ENV: "0"}))
    assert info_jit["aot"] is False and info_jit["numba"] is True and kernels.AOT_ENV in info_jit["reason"]
    assert rows_aot.shape == rows_jit.shape and rows_aot.shape[0] > 100
    assert rows_aot.tobytes() == rows_jit.tobytes()


def test_a_stale_extension_is_ignored_and_the_run_says_to_rebuild(built, tmp_path):
    # an edit of a kernel source changes the fingerprint: the extension built for the old
    # sources must not run (the JIT does, and says so when its cache is cold)
    tmp, path = built
    folder = tmp_path / "cache" / "wavehil" / "aot"
    folder.mkdir(parents=True)
    old = folder / (kernels.EXTENSION_PREFIX + "0123456789abcdef" + kernels.extension_suffix())
    for name in kernels.extension_files(str(path)):  # the same files, under another fingerprint's manifest
        shutil.copy(name, folder / os.path.basename(name))
    os.rename(folder / (path.name + ".json"), str(old) + ".json")
    assert kernel_fingerprint() != "0123456789abcdef"
    _, info, _ = _run(tmp_path, "stale", _env(tmp_path))  # (numba's cache: this process's, warm)
    assert info["aot"] is False and info["numba"] is True and "no extension" in info["reason"]
    # with a cold JIT cache the first-run message names the stale extension
    env = _env(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "numba-cold"))
    probe = (
        "import sys\n"
        "from wavehil.shared import kernels\n"
        "kernels.extension_folders = lambda environ=None, _f=kernels.extension_folders: _f(environ)[1:]\n"
        "from wavehil.app.warmup import announce_compile\n"
        "print(announce_compile(sys.stderr, 'probe'))\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    print(proc.stderr)
    assert proc.returncode == 0 and proc.stdout.split()[-1] == "True", proc.stderr[-2000:]
    assert "compiling flight kernels" in proc.stderr and "wavehil compile" in proc.stderr and str(old) in proc.stderr


def test_an_extension_for_another_build_is_ignored(built, tmp_path):
    # same sources, but built for another numpy / numba / CPU: its code may not run here
    tmp, path = built
    folder = tmp_path / "cache" / "wavehil" / "aot"
    folder.mkdir(parents=True)
    copy = folder / path.name
    for name in kernels.extension_files(str(path)):
        shutil.copy(name, folder / os.path.basename(name))
    manifest = json.loads(Path(str(path) + ".json").read_text())
    manifest["build"]["cpu"] = "another-cpu"
    Path(str(copy) + ".json").write_text(json.dumps(manifest))
    _, info, _ = _run(tmp_path, "other-build", _env(tmp_path))
    assert info["aot"] is False and info["numba"] is True and "another-cpu" in info["reason"]


def test_arguments_the_extension_was_not_built_for_go_to_the_jit(built):
    # the extension's functions do not check their arguments: a call of other types (here a strided
    # array where a C-contiguous one was recorded) must reach numba's dispatcher, not the extension,
    # and give the same numbers (read as C-contiguous it would filter the wrong memory)
    tmp, _ = built
    probe = """
import json, sys
import numpy as np
from wavehil.shared import kernels
kernels.extension_folders = lambda environ=None, _f=kernels.extension_folders: _f(environ)[1:]
from wavehil.shared.sampling import _filter_downsample  # an entry every run calls from Python: exported
b, a = np.array([0.5, 0.5]), np.array([1.0, -0.25])
x = np.arange(12.0).reshape(6, 2)
def filtered(x):
    zi, y, us = np.zeros((1, 2)), np.zeros((6, 2)), np.zeros(2)
    energy = _filter_downsample(b, a, x, zi, y, us, 0.5)
    return [y.tolist(), us.tolist(), energy]
first = filtered(x)
loaded = "numba" in sys.modules
same_types = filtered(np.ascontiguousarray(x.copy()))  # the exported types again: the extension
wide = np.zeros((6, 4)); wide[:, ::2] = x
strided = filtered(wide[:, ::2])  # not C-contiguous: the JIT
print(json.dumps({"aot": kernels.aot_loaded(), "numba_after_aot_calls": loaded, "numba": "numba" in sys.modules,
                  "same": [same_types == first, strided == first]}))
"""
    proc = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, env=_env(tmp), capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    print(got)
    assert got == {"aot": True, "numba_after_aot_calls": False, "numba": True, "same": [True, True]}


def test_compile_without_a_c_compiler_says_so_and_builds_nothing(tmp_path):
    script = "import sys\nfrom wavehil.app.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    env = _env(tmp_path, PATH=str(tmp_path / "empty"), CC="no-such-cc")
    for flags, code in ((["compile", "--force"], 1), (["compile", "--force", "--optional"], 0)):
        proc = subprocess.run(
            [sys.executable, "-c", script, *flags], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
        )
        print(proc.stderr)
        assert proc.returncode == code, proc.stderr[-2000:]
        assert "no C compiler" in proc.stderr and "nothing built" in proc.stderr
    assert not (tmp_path / "cache" / "wavehil" / "aot").exists()


def test_a_failing_build_says_so_and_the_optional_install_step_carries_on(tmp_path):
    # the compiler is there but the build breaks (here: pycc's compile raises): one line, no
    # traceback, exit 1, or 0 with --optional (the README's demo command and the image go on to JIT)
    script = (
        "import sys\n"
        "import wavehil.app.compile as c\n"
        "def broken(*a, **k):\n"
        "    raise RuntimeError('linker exploded')\n"
        "c.build_extension = broken\n"
        "from wavehil.app.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    for flags, code in ((["compile", "--force"], 1), (["compile", "--force", "--optional"], 0)):
        proc = subprocess.run(
            [sys.executable, "-c", script, *flags],
            cwd=ROOT,
            env=_env(tmp_path),
            capture_output=True,
            text=True,
            timeout=300,
        )
        print(proc.stderr[-1500:])
        assert proc.returncode == code, proc.stderr[-2000:]
        assert "building the extension failed (RuntimeError: linker exploded)" in proc.stderr
        assert "Traceback" not in proc.stderr


_INLINE_PROBE = r"""
import sys, types
from wavehil.shared import kernels

SOURCE = '''
from wavehil.shared.kernels import njit

@njit(inline="always")
def inner(x):
    return x * 3.0 + 1.0

@njit()
def outer(x):
    return inner(x) - 2.0
'''

def toy(name):
    mod = types.ModuleType(name)
    sys.modules[name] = mod
    exec(compile(SOURCE, name, "exec"), mod.__dict__)
    return mod

def calls_inner(mod):
    # inlined by numba, the callee is never compiled on its own; called, it has its own overload
    return len(mod.inner.dispatcher.overloads) > 0

kernels.start_recording()
recorded, bare = toy("toy_recorded"), toy("toy_bare")
assert recorded.outer(1.5) == 3.5
bare.outer.dispatcher(1.5)  # numba's dispatcher with the module's LazyKernel globals: the old recording's compile
print("recorded", "calls" if calls_inner(recorded) else "inlines", "bare", "calls" if calls_inner(bare) else "inlines")
"""


def test_recording_compiles_inline_callees_inlined(tmp_path):
    """``wavehil compile`` records the kernels' types under the JIT, and what numba compiles then is
    cached and built into the extension: a callee declared ``inline="always"`` must be inlined there
    as in a plain JIT run.  numba inlines it only when the global it reads at compile time is its
    dispatcher, not a :class:`LazyKernel`: else the callee is compiled on its own and called (the
    bare compile of the probe, the negative control).  The recording binds the dispatchers while
    numba compiles (``_compiling_with_dispatchers``).  The flight block compiled the other way took
    78 µs a call instead of 40."""
    env = {**os.environ, "WAVEHIL_AOT": "0", "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    out = subprocess.run([sys.executable, "-c", _INLINE_PROBE], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    print(out.stdout.strip())
    assert out.stdout.split() == ["recorded", "inlines", "bare", "calls"], out.stdout

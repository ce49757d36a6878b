"""``wavehil compile``: build the flight kernels ahead of time, once per install (:mod:`wavehil.shared.kernels`).

Without it the first run of a fresh install JIT-compiles the numba kernels (~45 s) and every
later process still imports numba and loads its cache (~0.7 s).  The command

1. learns the types every kernel is called with from Python: it flies a few short runs under the
   JIT that take every path of the loop (impairments, sensor noise and wind, the naive
   controller, a blackout with the failsafe, the monitors, the receivers and discretisations,
   telemetry, no anti-aliasing), recording ``numba.typeof`` of the arguments of each call;
2. exports those signatures with ``numba.pycc`` (``target_cpu = "host"``): one trampoline per
   kernel and signature calling numba's dispatcher, so each kernel is numba's own code with its
   own options and the results are bit for bit the JIT's;
3. writes the extension, named after the kernels' sources (``kernel_fingerprint``): two modules
   (the ``_nrt=False`` kernels built without numba's reference counting, the others with it),
   the argument check (``shared/argcheck.c``) and, last and atomically, the manifest (kernel,
   argument types → module and function; what it was built for), into the first writable of
   :func:`wavehil.shared.kernels.extension_folders`.

An edit of a kernel source changes the fingerprint: the old extension is ignored (the runs JIT
and say so) until ``wavehil compile`` runs again.  Without a C compiler the command says so and
builds nothing; the runs keep JIT-compiling.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from typing import Any, TextIO

__all__ = ["REPRESENTATIVE_RUNS", "build_extension", "c_compiler", "cmd_compile", "record_signatures", "register"]

#: ``wavehil sim`` flags of the short runs whose kernel calls are recorded: together they take
#: every path of a tick that calls a kernel
REPRESENTATIVE_RUNS: tuple[tuple[str, ...], ...] = (
    ("--duration", "1", "--setpoint", "0.2:1,0.5,-1,0.3"),
    ("--duration", "1", "--setpoint", "0.2:1,0,-1,0", "--delay-ms", "60", "--jitter-ms", "30", "--reorder",
     "--duplicate", "0.05", "--corrupt", "0.03", "--loss", "0.2", "--loss-corr", "0.5"),
    ("--duration", "1.5", "--setpoint", "0.2:2,0,-1,0", "--delay-ms", "100", "--blackout", "0.3:1.2",
     "--failsafe", "hold"),
    ("--duration", "1", "--setpoint", "0.2:1,0.5,-1,0.3", "--sensor-noise",
     "position=0.02,velocity=0.05,attitude=0.005,rate=0.001,attitude_bias=0.01/0/0", "--turbulence", "moderate",
     "--wind", "1,2,0", "--gust", "0.5:0.3:1,0,0", "--drag", "0.1"),
    ("--duration", "1", "--setpoint", "0.2:1,0.5,-1,0.3", "--controller", "naive", "--delay-ms", "100"),
    ("--duration", "1", "--setpoint", "0.2:1,0.5,-1,0.3", "--receiver", "playout", "--model", "exact",
     "--delay-ms", "150", "--anti-windup"),
    ("--duration", "1", "--setpoint", "0.2:1,0.5,-1,0.3", "--receiver", "zero", "--discretisation", "ipesh",
     "--jitter-ms", "40", "--delay-ms", "80", "--jitter-dist", "paretonormal", "--no-shaper"),
    ("--duration", "1", "--setpoint", "0.2:1,0.5,-1,0.3", "--telemetry-hz", "10", "--no-anti-aliasing"),
)  # fmt: skip


def c_compiler() -> str | None:
    """The C compiler numba.pycc would use, if it compiles a file including ``Python.h``; else None."""
    import subprocess
    import sysconfig

    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()[0]
    path = shutil.which(cc) or shutil.which("cc") or shutil.which("gcc")
    if path is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "probe.c")
        with open(src, "w") as fh:
            fh.write("#include <Python.h>\nint probe(void) { return 0; }\n")
        command = [path, "-I", sysconfig.get_paths()["include"], "-c", src, "-o", os.path.join(tmp, "probe.o")]
        try:
            done = subprocess.run(command, capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            return None
    return path if done.returncode == 0 else None


def record_signatures(runs: tuple[tuple[str, ...], ...] = REPRESENTATIVE_RUNS) -> dict[str, dict[Any, Any]]:
    """Fly ``runs`` under the JIT in this process and return each kernel's recorded argument types.

    Must run before any kernel call of the process (see :func:`wavehil.shared.kernels.start_recording`).
    """
    from wavehil.shared import kernels

    from .cli import build_parser
    from .flags import resolve_loop, sim_config

    kernels.start_recording()
    from .simulator import Simulation

    parser = build_parser("sim")
    for argv in runs:
        args = parser.parse_args(["sim", *argv])
        resolve_loop(args)
        Simulation(sim_config(args)).run(None)
    return kernels.recorded()


def _write_atomically(path: str, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def target_folder(folders: list[str] | None = None) -> str:
    """The first folder of ``folders`` (default: the extension folders) that can be made and written."""
    from wavehil.shared import kernels

    for folder in kernels.extension_folders() if folders is None else folders:
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK | os.X_OK):
            return folder
    raise OSError("no writable folder for the kernels' extension")


def build_extension(
    signatures: dict[str, dict[Any, Any]], folder: str, log: TextIO | None = None, fingerprint: str | None = None
) -> str:
    """Build the extension exporting ``signatures`` (of :func:`record_signatures`) into ``folder``; its path.

    ``fingerprint`` names it (default: the current kernel sources': a different one is for tests).
    """
    import numba.pycc.platform
    from numba.pycc import CC

    from wavehil.shared import kernels

    name = kernels.extension_name(fingerprint)
    manifest: dict[str, Any] = {"fingerprint": name[len(kernels.EXTENSION_PREFIX) :], "kernels": {}}
    # numba's toolchain check also wants a C++ compiler, which the extension (C sources only)
    # never uses: c_compiler() has checked the C compiler already
    numba.pycc.platform.external_compiler_works = lambda: True
    # two modules: the kernels compiled without numba's reference counting (``_nrt=False``, the
    # per-tick ones) in one built without it, whose calls skip a meminfo per array argument
    # (advance_block: ~1 µs a call instead of ~4 µs), the others in one with it
    modules = {False: CC(name + "_plain"), True: CC(name + "_nrt")}
    for nrt, cc in modules.items():
        cc.target_cpu = "host"
        cc.verbose = False
        cc.use_nrt = nrt
    used: set[bool] = set()
    n = 0
    for kernel_key, entries in sorted(signatures.items()):
        kernel = kernels.kernel_by_key(kernel_key)
        dispatcher = kernel.dispatcher
        nrt = kernel.options.get("_nrt", True) is not False
        cc = modules[nrt]
        used.add(nrt)
        rows = []
        for arg_key, types in entries.items():
            ret = dispatcher.overloads[types].signature.return_type
            params = ", ".join(f"a{j}" for j in range(len(types)))
            scope: dict[str, Any] = {"_kernel": dispatcher}
            exec(f"def entry({params}):\n    return _kernel({params})\n", scope)  # a trampoline: the kernel's own code
            symbol = f"k{n}"
            cc.export(symbol, ret(*types))(scope["entry"])
            rows.append([kernels.key_to_json(arg_key), cc.name + kernels.extension_suffix(), symbol])
            n += 1
        manifest["kernels"][kernel_key] = rows
    manifest["build"] = kernels.build_tag()
    checker = name + "_check"
    manifest["checker"] = checker + kernels.extension_suffix()
    manifest["modules"] = sorted(modules[nrt].name + kernels.extension_suffix() for nrt in used)
    if log is not None:
        log.write(f"  exporting {n} signatures of {len(signatures)} kernels (target CPU: host)\n")
        log.flush()
    path = os.path.join(folder, name + kernels.extension_suffix())
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
        built = []
        for nrt in sorted(used):
            cc = modules[nrt]
            cc.output_dir = tmp
            cc.compile()
            out = os.path.join(tmp, cc.output_file)
            if not os.path.isfile(out) or os.path.basename(out) != cc.name + kernels.extension_suffix():
                raise OSError(f"numba.pycc wrote {os.listdir(tmp)}, not {cc.name + kernels.extension_suffix()}")
            built.append(out)
        built.append(_build_checker(checker, tmp))
        # the modules first, the manifest last: an extension whose manifest exists is complete
        for out in built:
            os.replace(out, os.path.join(folder, os.path.basename(out)))
        _write_atomically(path + ".json", json.dumps(manifest, indent=1).encode())
    return path


def _build_checker(name: str, build_dir: str) -> str:
    """Compile shared/argcheck.c into the extension module ``name`` in ``build_dir``; its path."""
    import numpy as np
    from numba.pycc.platform import Toolchain

    from wavehil.shared import kernels

    source = os.path.join(os.path.dirname(os.path.abspath(kernels.__file__)), "argcheck.c")
    toolchain = Toolchain()
    objects = toolchain.compile_objects(
        [source],
        build_dir,
        include_dirs=[*toolchain.get_python_include_dirs(), np.get_include()],
        macros=[("WAVEHIL_ARGCHECK_NAME", name)],
    )
    output = os.path.join(build_dir, name + kernels.extension_suffix())
    toolchain.link_shared(
        output,
        objects,
        toolchain.get_python_libraries(),
        toolchain.get_python_library_dirs(),
        export_symbols=[f"PyInit_{name}"],
    )
    return output


def cmd_compile(args) -> int:
    from wavehil.shared import kernels
    from wavehil.shared.jitcache import kernel_fingerprint

    out = sys.stderr
    t0 = time.perf_counter()
    fp = kernel_fingerprint()
    existing = kernels.find_extension(fp)
    if existing and not args.force and _built_for(existing) == kernels.build_tag():
        out.write(f"[wavehil compile] the kernels' extension for these sources is built: {existing}\n")
        return 0
    compiler = c_compiler()
    if compiler is None:
        out.write(
            "[wavehil compile] no C compiler found that builds against Python.h (numba.pycc needs one: e.g. "
            "apt-get install gcc python3-dev): nothing built; "
            "runs JIT-compile the kernels on their first call as before\n"
        )
        return 0 if args.optional else 1
    out.write(f"[wavehil compile] kernel sources {fp}; C compiler {compiler}\n")
    out.write("[wavehil compile] 1/2 learning the kernels' argument types from short runs under the JIT")
    out.write(" (the first time on this install: JIT-compiling them, ~40 s)\n" if not _jit_cached() else "\n")
    out.flush()
    signatures = record_signatures()
    t1 = time.perf_counter()
    out.write(
        f"[wavehil compile]     {sum(len(v) for v in signatures.values())} signatures of "
        f"{len(signatures)} kernels in {t1 - t0:.1f} s\n"
    )
    folder = target_folder()
    out.write(f"[wavehil compile] 2/2 building the extension with numba.pycc into {folder} (~10 s)\n")
    out.flush()
    try:
        path = build_extension(signatures, folder, log=out)
    except Exception as exc:  # noqa: BLE001 - pycc/distutils/the compiler fail in many ways; each is one line here
        out.write(
            f"[wavehil compile] building the extension failed ({type(exc).__name__}: {str(exc).strip()[:300]}): "
            "nothing built; runs JIT-compile the kernels on their first call as before\n"
        )
        return 0 if args.optional else 1
    t2 = time.perf_counter()
    out.write(f"[wavehil compile] wrote {path}.json and its modules in {t2 - t1:.1f} s (total {t2 - t0:.1f} s)\n")
    for old in kernels.stale_extensions():
        if os.path.dirname(old) == folder:
            for stale in (
                old,
                old + ".json",
                old[: -len(kernels.extension_suffix())] + "_check" + kernels.extension_suffix(),
            ):
                try:
                    os.unlink(stale)
                except OSError:
                    pass
    return 0


def _built_for(path: str) -> object:
    """The build tag in the manifest of the extension at ``path`` (None if unreadable)."""
    try:
        with open(path + ".json", encoding="utf-8") as fh:
            return json.load(fh).get("build")
    except (OSError, ValueError):
        return None


def _jit_cached() -> bool:
    from wavehil.shared.jitcache import kernels_cached

    from .warmup import flight_kernels

    return kernels_cached(flight_kernels())


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``wavehil compile [--force] [--optional]``."""
    p = subparsers.add_parser(
        "compile",
        help="build the flight kernels ahead of time (once per install: later runs start without numba)",
        description="Build the numba flight kernels into a compiled extension with numba.pycc (needs a C "
        "compiler), so that runs start without importing numba or JIT-compiling. Runs a few short "
        "simulations to learn the kernels' argument types first. Writes next to the kernels when that is "
        "writable, else to $XDG_CACHE_HOME/wavehil/aot. WAVEHIL_AOT=0 makes runs ignore it.",
    )
    p.add_argument("--force", action="store_true", help="build again even if an extension for these sources exists")
    p.add_argument(
        "--optional",
        action="store_true",
        help="exit 0 without a C compiler (install scripts: the runs then JIT-compile as before)",
    )
    p.set_defaults(func=cmd_compile)
    return p

"""The flight kernels: compiled ahead of time when an extension for them is built, by numba's JIT otherwise.

The kernel modules (``shared/waves.py``, ``shared/sampling.py``, ``shared/monitor_kernels.py``,
``vehicle/backstepping.py``, ``vehicle/quadrotor.py``) decorate their kernels with :func:`njit`
of this module, not numba's.  It returns a :class:`LazyKernel`: the Python function and numba's
options, nothing compiled and numba not imported.  A kernel called from Python then runs

- the function of the ahead-of-time extension (``wavehil compile``, :mod:`wavehil.app.compile`)
  when one matching the kernels' sources (:func:`wavehil.shared.jitcache.kernel_fingerprint`),
  this Python, numpy and numba and this CPU is installed and it exports the kernel for the
  arguments' types.  numba is never imported then: a process starts ~0.7 s sooner;
- otherwise numba's dispatcher, exactly as before: the first such call imports numba, makes the
  dispatcher of every registered kernel (``njit(cache=True, …)`` with the kernel's own options)
  and compiles, or loads from numba's cache, as today.  ``WAVEHIL_AOT=0`` in the environment
  always takes this path.

Kernel-to-kernel calls compile as before: numba sees a :class:`LazyKernel` as its dispatcher
(``_numba_type_``), so a kernel's body calling another kernel, or a kernel passed to one as an
argument, is typed and linked as the dispatcher itself.

The extension's functions are numba's own compiled code for the same kernels (``wavehil compile``
exports thin trampolines that call the dispatchers, so each kernel keeps its options), hence the
results are bit for bit those of the JIT (tests/test_aot.py compares them).

Argument checks: numba's dispatcher picks (or compiles) code for the types of the arguments.
The extension's functions do not check them (an array of another dimension would be read as
the exported shape), so every call is checked first, in C as numba's dispatcher does it, by the
extension's companion module (``shared/argcheck.c``, built with it): the arguments' types (arrays:
exact ``ndarray``, dtype in native byte order, dimensions, numba's layout, writeable, aligned;
scalars: exact type, a Python int within int64) must be a signature the extension exports, or
the call goes to the JIT.  The signature the last call matched is tried first.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import numpy as np

from .jitcache import kernel_fingerprint

_Fn = TypeVar("_Fn", bound=Callable[..., Any])

#: an environment variable: "0" makes every kernel run under numba's JIT (no extension loaded)
AOT_ENV = "WAVEHIL_AOT"
#: the extension's module name before the fingerprint
EXTENSION_PREFIX = "wavehil_kernels_"

_ND = np.ndarray
#: scalar argument types and their numba types (numba.typeof of a Python int that fits is int64)
_SCALARS: dict[type, str] = {float: "float64", int: "int64", bool: "boolean", np.float64: "float64"}

#: every kernel made by :func:`njit`, in the order of definition
_REGISTRY: list[LazyKernel] = []
#: the process's choice, made at the first kernel call: None (not yet), or the extension's tables
_aot_tables: dict[str, list[_Entry]] | None = None
#: why no extension is used (None while undecided or when one is loaded)
_aot_reason: str | None = None
#: the recording of ``wavehil compile``: kernel key -> {argument key: numba types}, or None
_recording: dict[str, dict[tuple[Any, ...], tuple[Any, ...]]] | None = None
_numba_ready = False
#: no extension in this process: the modules' kernel names are numba's dispatchers (see _rebind_to_dispatchers)
_jit_only = False

#: an argument spec (see shared/argcheck.c) and the extension's function for it
_Entry = tuple[tuple[Any, ...], Callable[..., Any]]


def _no_extension(spec: tuple[Any, ...], args: tuple[Any, ...]) -> bool:
    return False


#: the argument check of the loaded extension (argcheck.c's ``matches``)
_matches: Callable[[tuple[Any, ...], tuple[Any, ...]], bool] = _no_extension


def njit(**options: Any) -> Callable[[_Fn], _Fn]:
    """``numba.njit(**options)`` made lazy: the decorated function becomes a :class:`LazyKernel`.

    Typed as returning the function itself: a :class:`LazyKernel` is called with the same
    arguments and returns the same results (mypy keeps the kernels' signatures).
    """

    def decorate(fn: _Fn) -> _Fn:
        kernel = LazyKernel(fn, options)
        if _jit_only:  # a module imported after the process chose the JIT: numba's dispatcher, as before
            return kernel.dispatcher  # type: ignore[no-any-return]
        return kernel  # type: ignore[return-value]  # called like fn (see the docstring)

    return decorate


def arg_key(value: Any) -> Any:
    """What determines numba's type of an argument, or None for a kind the extension never takes.

    Arrays: (dtype, ndim, numba's layout "C", "F" or "A", writeable, aligned); scalars: their type's name.
    """
    t = type(value)
    if t is _ND:
        flags = value.flags
        layout = "C" if flags.c_contiguous else "F" if flags.f_contiguous else "A"
        return (value.dtype.str, value.ndim, layout, flags.writeable, flags.aligned)
    if t in _SCALARS:
        if t is int and not -(2**63) <= value < 2**63:
            return None
        return t.__name__
    return None


def _key_to_json(key: tuple[Any, ...]) -> list[Any]:
    return [list(k) if isinstance(k, tuple) else k for k in key]


def _key_from_json(items: list[Any]) -> tuple[Any, ...]:
    return tuple(tuple(k) if isinstance(k, list) else k for k in items)


class LazyKernel:
    """A kernel: its Python function ``py_func``, numba's options, and the code it runs.

    Called like the function.  ``dispatcher`` is numba's (made on first use of the JIT).
    """

    __slots__ = ("py_func", "options", "key", "_dispatcher", "_table", "_hot", "__wrapped__")

    def __init__(self, fn: Callable[..., Any], options: dict[str, Any]) -> None:
        self.py_func = fn
        self.options = dict(options)
        self.key = f"{fn.__module__}:{fn.__qualname__}"
        self.__wrapped__ = fn
        self._dispatcher: Any = None
        #: the extension's (argument spec, function) pairs of this kernel (None: not looked up yet)
        self._table: list[_Entry] | None = None
        #: the pair the last call matched
        self._hot: _Entry | None = None
        if any(k.key == self.key for k in _REGISTRY):
            self.key = f"{self.key}#{len(_REGISTRY)}"
        _REGISTRY.append(self)
        if _numba_ready:
            self._make_dispatcher()

    def __repr__(self) -> str:
        return f"<flight kernel {self.key}>"

    @property
    def __name__(self) -> str:  # the function's name, as a dispatcher has
        return self.py_func.__name__

    def __call__(self, *args: Any) -> Any:
        hot = self._hot
        if hot is not None and _matches(hot[0], args):  # the types of the last call again (checked in C)
            return hot[1](*args)
        return self._call(args)

    def _call(self, args: tuple[Any, ...]) -> Any:
        table = self._table
        if table is None:
            table = self._table = _tables().get(self.key, [])
        for entry in table:
            if _matches(entry[0], args):
                self._hot = entry
                return entry[1](*args)
        dispatcher = self.dispatcher
        if _recording is None and _aot_tables == {} and not _jit_only:
            _rebind_to_dispatchers()  # no extension in this process: the modules call numba's dispatchers directly
        if LazyKernel in map(type, args):  # a kernel passed to a kernel: numba's own object
            args = tuple(a.dispatcher if type(a) is LazyKernel else a for a in args)
        if _recording is None:
            if _jit_only:
                return dispatcher(*args)
            return _compiling_with_dispatchers(dispatcher, args)  # an extension's miss: numba may compile
        import numba

        typeof: Callable[[Any], Any] = numba.typeof
        types = tuple(typeof(a) for a in args)
        result = _compiling_with_dispatchers(dispatcher, args)
        key = tuple(map(arg_key, args))
        if None not in key and types in dispatcher.overloads:  # exactly this overload ran
            _recording.setdefault(self.key, {})[key] = types
        return result

    @property
    def dispatcher(self) -> Any:
        """numba's dispatcher of this kernel (imports numba and makes every kernel's at the first use)."""
        if self._dispatcher is None:
            _ready_numba()
        return self._dispatcher

    @property
    def _numba_type_(self) -> Any:
        """numba's type of this object: its dispatcher's (a kernel calling a kernel compiles as before)."""
        import numba

        typeof: Callable[[Any], Any] = numba.typeof
        return typeof(self.dispatcher)

    def _make_dispatcher(self) -> None:
        import numba

        self._dispatcher = numba.njit(**self.options)(self.py_func)


def _ready_numba() -> None:
    """Import numba (without its BLAS probe) and make the dispatcher of every registered kernel."""
    global _numba_ready
    if not _numba_ready:
        import numba  # noqa: F401 - imported here, at the first kernel the JIT runs

        from .jitcache import skip_blas_probe

        skip_blas_probe()  # before any kernel loads: numba's BLAS probe would import scipy.linalg (0.4 s)
        _numba_ready = True
    for kernel in _REGISTRY:
        if kernel._dispatcher is None:
            kernel._make_dispatcher()


def _compiling_with_dispatchers(dispatcher: Any, args: tuple[Any, ...]) -> Any:
    """``dispatcher(*args)`` with every kernel name of the kernel modules bound to numba's dispatcher
    meanwhile, then back to its :class:`LazyKernel`.

    numba reads a kernel's globals when it compiles it, and inlines a callee declared
    ``inline="always"`` only when the global is numba's dispatcher: with a :class:`LazyKernel`
    there the callee is compiled on its own and called (LLVM may still inline that call, but
    without what numba's inlining lets it prove, such as the masked layout offsets being
    non-negative).  That is what ``wavehil compile``'s recording (and an extension's
    miss) used to compile and cache: measured, the block with the controller called instead of
    inlined took 78 µs a call instead of 40 µs, the JIT cache kept that code for later processes
    and the extension was built from it.  The modules' own Python calls keep going through their
    :class:`LazyKernel` (recorded, or served by the extension) once this call returns.
    """
    swapped = []
    for space in {id(k.py_func.__globals__): k.py_func.__globals__ for k in _REGISTRY}.values():
        for name, value in list(space.items()):
            if type(value) is LazyKernel:
                space[name] = value.dispatcher
                swapped.append((space, name, value))
    try:
        return dispatcher(*args)
    finally:
        for space, name, value in swapped:
            space[name] = value


def _rebind_to_dispatchers() -> None:
    """Replace every kernel name in the kernel modules by numba's dispatcher (no extension in this process).

    A module's own Python calls of its kernels then cost what they cost before the kernels were
    lazy (numba's dispatcher, no :meth:`LazyKernel.__call__` in between); other modules holding a
    :class:`LazyKernel` still reach the same dispatcher through it.
    """
    global _jit_only
    _jit_only = True
    _ready_numba()
    spaces = {id(k.py_func.__globals__): k.py_func.__globals__ for k in _REGISTRY}
    for space in spaces.values():
        for name, value in list(space.items()):
            if type(value) is LazyKernel:
                space[name] = value.dispatcher


def registered() -> list[LazyKernel]:
    """Every kernel made so far (import the kernel modules first)."""
    return list(_REGISTRY)


def dispatchers(kernels: Iterable[LazyKernel] | None = None) -> list[Any]:
    """numba's dispatchers of ``kernels`` (default: every registered one); imports numba."""
    return [k.dispatcher for k in (_REGISTRY if kernels is None else kernels)]


# ----------------------------------------------------------------------------- the extension


def build_tag() -> dict[str, str]:
    """What an extension must have been built for, besides the kernels' sources: Python, numpy, numba, CPU.

    Cheap to compute (no numba import): numba's version is read from its package's version file,
    the CPU is the hash of its feature flags (``target_cpu = "host"`` code may use every one).
    """
    import hashlib
    import re
    import sys

    numba_version = "?"
    spec = importlib.util.find_spec("numba")
    if spec is not None and spec.origin:
        try:
            with open(os.path.join(os.path.dirname(spec.origin), "_version.py"), encoding="utf-8") as fh:
                found = re.search(r'"version":\s*"([^"]+)"', fh.read())
            numba_version = found.group(1) if found else "?"
        except OSError:
            pass
    cpu = os.uname().machine if hasattr(os, "uname") else sys.platform
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    cpu += " " + " ".join(sorted(line.split(":", 1)[1].split()))
                    break
    except OSError:
        pass
    return {
        "python": sys.version.split()[0] + " " + sys.implementation.cache_tag,
        "numpy": np.__version__,
        "numba": numba_version,
        "cpu": hashlib.sha256(cpu.encode()).hexdigest()[:16],
    }


def extension_name(fingerprint: str | None = None) -> str:
    """The extension's module name for the kernels' sources ``fingerprint`` (default: the current)."""
    return EXTENSION_PREFIX + (fingerprint if fingerprint is not None else kernel_fingerprint())


def extension_folders(environ: dict[str, str] | None = None) -> list[str]:
    """Where an extension is looked for, first choice first (``wavehil compile`` writes to the first it can).

    Like the compile cache's (:mod:`wavehil.shared.jitcache`): the kernels' ``__pycache__`` when
    writable, ``$XDG_CACHE_HOME/wavehil/aot`` (``~/.cache/…``), one under the temporary directory.
    """
    import tempfile

    from .jitcache import kernel_cache_folders

    env = os.environ if environ is None else environ
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return [
        kernel_cache_folders()[0],
        os.path.join(base, "wavehil", "aot"),
        os.path.join(tempfile.gettempdir(), f"wavehil-aot-{uid}"),
    ]


def extension_suffix() -> str:
    return importlib.machinery.EXTENSION_SUFFIXES[0]


def find_extension(fingerprint: str | None = None) -> str | None:
    """Nominal path of the installed extension for ``fingerprint`` (default: the current sources), or None.

    The extension is its manifest ``PATH.json`` (written last, atomically) and the modules it lists.
    """
    name = extension_name(fingerprint) + extension_suffix()
    for folder in extension_folders():
        path = os.path.join(folder, name)
        if os.path.isfile(path + ".json"):
            return path
    return None


def extension_files(path: str) -> list[str]:
    """The files of the extension at nominal ``path``: its manifest and what it lists."""
    files = [path + ".json"]
    try:
        with open(path + ".json", encoding="utf-8") as fh:
            manifest = json.load(fh)
        listed = [*manifest.get("modules", []), manifest.get("checker")]
        files += [os.path.join(os.path.dirname(path), n) for n in listed if isinstance(n, str) and os.sep not in n]
    except (OSError, ValueError, AttributeError):
        pass
    return files


def stale_extensions() -> list[str]:
    """Extensions built for other kernel sources (an edit or upgrade since ``wavehil compile``)."""
    current = extension_name() + extension_suffix() + ".json"
    tail = extension_suffix() + ".json"
    found = []
    for folder in extension_folders():
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        found += [
            os.path.join(folder, n[: -len(".json")])
            for n in names
            if n.startswith(EXTENSION_PREFIX) and n.endswith(tail) and n != current
        ]
    return found


#: numpy's array flags (numpy/ndarraytypes.h) that decide numba's type of an array
_C_CONTIGUOUS, _F_CONTIGUOUS, _ALIGNED, _WRITEABLE = 0x1, 0x2, 0x100, 0x400
_SCALAR_TYPES = {t.__name__: t for t in _SCALARS}


def _spec(key: tuple[Any, ...]) -> tuple[Any, ...] | None:
    """argcheck.c's spec of an argument key (:func:`arg_key`), or None if it cannot check that key."""
    out: list[Any] = []
    for item in key:
        if isinstance(item, str):
            if item not in _SCALAR_TYPES:
                return None
            out.append(_SCALAR_TYPES[item])
            continue
        dtype_str, ndim, layout, writeable, aligned = item
        dtype = np.dtype(dtype_str)
        if not dtype.isnative or dtype.kind not in "biufc":
            return None
        mask, want = {"C": (_C_CONTIGUOUS, _C_CONTIGUOUS), "F": (_C_CONTIGUOUS | _F_CONTIGUOUS, _F_CONTIGUOUS)}.get(
            layout, (_C_CONTIGUOUS | _F_CONTIGUOUS, 0)
        )
        mask |= _WRITEABLE | _ALIGNED
        want |= (_WRITEABLE if writeable else 0) | (_ALIGNED if aligned else 0)
        out.append((dtype.num, int(ndim), mask, want))
    return tuple(out)


def _load_module(name: str, path: str) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _load_extension(path: str) -> dict[str, list[_Entry]]:
    """The per-kernel tables of the extension at ``path``: (argument spec, compiled function) pairs."""
    global _aot_reason, _matches
    with open(path + ".json", encoding="utf-8") as fh:
        manifest = json.load(fh)
    if manifest.get("build") != build_tag():
        _aot_reason = (
            f"the kernels' extension {path} was built for {manifest.get('build')}, this is {build_tag()}: "
            "run `wavehil compile` again"
        )
        return {}
    folder = os.path.dirname(path)
    checker = manifest["checker"]
    matches = _load_module(checker[: -len(extension_suffix())], os.path.join(folder, checker)).matches
    modules = {n: _load_module(n[: -len(extension_suffix())], os.path.join(folder, n)) for n in manifest["modules"]}
    tables: dict[str, list[_Entry]] = {}
    for kernel_key, entries in manifest["kernels"].items():
        rows = []
        for key, module, symbol in entries:
            spec = _spec(_key_from_json(key))
            if spec is not None:
                rows.append((spec, getattr(modules[module], symbol)))
        tables[kernel_key] = rows
    _matches = matches
    return tables


def _tables() -> dict[str, list[_Entry]]:
    """The extension's tables, decided once per process (empty: every kernel JITs)."""
    global _aot_tables, _aot_reason
    if _aot_tables is None:
        if os.environ.get(AOT_ENV, "1") == "0":
            _aot_reason = f"{AOT_ENV}=0"
            _aot_tables = {}
        elif _recording is not None:
            _aot_reason = "recording the kernels' signatures (wavehil compile)"
            _aot_tables = {}
        else:
            path = find_extension()
            if path is None:
                _aot_reason = "no extension built for these kernel sources (`wavehil compile` builds one)"
                _aot_tables = {}
            else:
                try:
                    _aot_tables = _load_extension(path)
                except (OSError, ImportError, ValueError, KeyError, AttributeError) as exc:
                    _aot_reason = f"the kernels' extension {path} did not load ({exc}): run `wavehil compile` again"
                    _aot_tables = {}
    return _aot_tables


def aot_loaded() -> bool:
    """True if this process runs the kernels from an ahead-of-time extension (loads it if need be)."""
    return bool(_tables())


def aot_reason() -> str | None:
    """Why this process has no extension loaded (None when it has one)."""
    _tables()
    return _aot_reason


def start_recording() -> None:
    """From now on every kernel called from Python JITs and records its argument types (``wavehil compile``).

    Must run before the first kernel call of the process.
    """
    global _recording, _aot_tables
    if _aot_tables:
        raise RuntimeError("the kernels' extension is loaded already: record in a fresh process")
    _recording = {}
    _aot_tables = {}
    for kernel in _REGISTRY:
        kernel._table = None
        kernel._hot = None


def recorded() -> dict[str, dict[tuple[Any, ...], tuple[Any, ...]]]:
    """What :func:`start_recording` has seen: kernel key -> {argument key: numba argument types}."""
    return {} if _recording is None else {k: dict(v) for k, v in _recording.items()}


def kernel_by_key(key: str) -> LazyKernel:
    """The registered kernel named ``key`` (``module:qualname``)."""
    for kernel in _REGISTRY:
        if kernel.key == key:
            return kernel
    raise KeyError(key)


def key_to_json(key: tuple[Any, ...]) -> list[Any]:
    """An argument key as JSON (the extension's manifest)."""
    return _key_to_json(key)

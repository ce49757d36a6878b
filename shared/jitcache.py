"""Where the compiled flight kernels are cached, and whether a run will have to compile them.

Every numba kernel of the loop is ``njit(cache=True)``: numba compiles it on its first call
and keeps the machine code next to the source (``__pycache__`` of the kernel's package), so
later processes only load it.  Next to the source is not always writable: an installed wheel
in a system ``site-packages``, a read-only container image.  numba then tries the user-wide
cache dir, and when that is not writable either it refuses to cache at all (an error at
import).  :func:`configure_cache_dir` runs before numba is imported (``wavehil/__init__.py``)
and, unless the user has chosen ``NUMBA_CACHE_DIR``, points numba at a folder named after the
kernels' sources (:func:`kernel_fingerprint`): ``numba-<fingerprint>`` in the kernels'
``__pycache__`` when that is writable, else ``$XDG_CACHE_HOME/wavehil/numba/<fingerprint>``
(``~/.cache/…``), else one under the temporary directory.  Children (``wavehil up``'s
processes, sweep workers) inherit the choice through the environment.

Why a fingerprint: numba stamps a kernel's cache with its *own* source file only, and the plant
kernels of ``vehicle/quadrotor.py`` compile the controller of ``vehicle/backstepping.py`` into
themselves.  An edit or upgrade of backstepping.py alone left quadrotor.py's cache "fresh", and
the loop flew the old controller (a 20 m step flew away with the old command-filter bounds).
A folder per fingerprint of every kernel source makes any such change a fresh cache.

:func:`kernels_cached` tells whether the cache holds code for every given kernel, so the
commands can say so before a first run compiles ("compiling flight kernels, first run only").

:func:`skip_blas_probe`: loading the first kernel (compiled or cached) makes numba import its
lowering registries, and one of them, ``numba.np.arraymath``, probes for SciPy's BLAS at import
(``import scipy.linalg.cython_blas``, which loads the whole of ``scipy.linalg``: 0.4 s of every
process start).  The probe's answer only chooses how numba compiles ``np.correlate`` and
``np.convolve``, which no kernel calls (tests/test_startup.py checks the sources); the function
imports that registry with ``scipy.linalg`` hidden, so the probe answers "no" at once.
``np.dot`` and ``np.linalg`` in a kernel would still work: they look for BLAS themselves when
they compile, after the probe.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping, MutableMapping
from typing import Any

#: the packages whose modules hold ``njit(cache=True)`` kernels (folders next to this one)
KERNEL_PACKAGES = ("shared", "vehicle")

#: every source file with ``njit(cache=True)`` kernels, and the lazy ``njit`` that compiles them,
#: relative to the folder holding the packages
KERNEL_SOURCES = (
    "shared/kernels.py",  # how they are compiled: which callees numba inlines depends on it
    "shared/sampling.py",
    "shared/waves.py",
    "shared/monitor_kernels.py",
    "vehicle/backstepping.py",
    "vehicle/quadrotor.py",
)

#: what a command prints before a run that compiles the kernels
COMPILING_MESSAGE = "compiling flight kernels, first run only (about 45 s; later runs load them)"


def skip_blas_probe() -> bool:
    """Import numba's array-math registry without its SciPy BLAS probe (see the module docstring).

    Call it before the first kernel is compiled or loaded.  Does nothing when the registry is
    loaded already or ``scipy.linalg`` is (then the probe costs nothing).  Returns True if it
    imported the registry with the probe skipped.
    """
    import sys

    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        return False
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # an import of it now fails at once
    try:
        import numba.np.arraymath  # noqa: F401 - imported for its side effect on numba's registries
    finally:
        del sys.modules["scipy.linalg"]
    return True


def _writable(folder: str) -> bool:
    """True if ``folder`` (or, when it does not exist yet, its parent) accepts new files."""
    probe = folder if os.path.isdir(folder) else os.path.dirname(folder)
    return os.access(probe, os.W_OK | os.X_OK)


def kernel_cache_folders() -> list[str]:
    """The ``__pycache__`` folders numba writes the kernels of :data:`KERNEL_PACKAGES` to by default.

    Installed, the packages are ``wavehil/shared`` and ``wavehil/vehicle``; in the checkout
    ``shared/`` and ``vehicle/``: side by side either way, so they are found from this file.
    """
    parent = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return [os.path.join(parent, name, "__pycache__") for name in KERNEL_PACKAGES]


def kernel_fingerprint(root: str | None = None) -> str:
    """16 hex digits of SHA-256 over the contents of every :data:`KERNEL_SOURCES` file (under ``root``)."""
    parent = root if root is not None else os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    digest = hashlib.sha256()
    for rel in KERNEL_SOURCES:
        digest.update(rel.encode() + b"\0")
        try:
            with open(os.path.join(parent, rel), "rb") as fh:
                digest.update(fh.read())
        except OSError:
            digest.update(b"missing\0")
    return digest.hexdigest()[:16]


def user_cache_dir(environ: Mapping[str, str]) -> str:
    """``$XDG_CACHE_HOME/wavehil/numba``, or ``~/.cache/wavehil/numba``."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wavehil", "numba")


def configure_cache_dir(
    environ: MutableMapping[str, str] | None = None,
    folders: Iterable[str] | None = None,
    fingerprint: str | None = None,
) -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to a folder for this version of the kernels' sources.

    Parameters
    ----------
    environ : mutable mapping, optional
        The environment to read and update (default ``os.environ``; numba reads it when it is
        first imported).
    folders : iterable of str, optional
        The kernels' ``__pycache__`` folders (default :func:`kernel_cache_folders`); the first
        holds the cache when all are writable.
    fingerprint : str, optional
        The sources' fingerprint (default :func:`kernel_fingerprint`).

    Returns
    -------
    str or None
        The cache folder set, the user's own ``NUMBA_CACHE_DIR`` if there is one, or None when
        no candidate folder could be made (numba then compiles in every process; it still runs).
    """
    env: MutableMapping[str, str] = os.environ if environ is None else environ
    chosen = env.get("NUMBA_CACHE_DIR")
    if chosen:
        return chosen
    fp = fingerprint if fingerprint is not None else kernel_fingerprint()
    pycache = list(kernel_cache_folders() if folders is None else folders)
    candidates = []
    if pycache and all(_writable(f) for f in pycache):
        candidates.append(os.path.join(pycache[0], f"numba-{fp}"))
    candidates.append(os.path.join(user_cache_dir(env), fp))
    import tempfile  # only here: wavehil's import (every command, --help too) stays lean

    uid = os.getuid() if hasattr(os, "getuid") else "user"
    candidates.append(os.path.join(tempfile.gettempdir(), f"wavehil-numba-{uid}", fp))
    for candidate in candidates:
        try:
            os.makedirs(candidate, exist_ok=True)
        except OSError:
            continue
        if _writable(candidate):
            env["NUMBA_CACHE_DIR"] = candidate
            return candidate
    return None


def kernels_cached(dispatchers: Iterable[Any]) -> bool:
    """True if numba's cache holds up-to-date code for the kernels of every source file of ``dispatchers``.

    numba stamps a kernel's cache index with the hash of its source file, so a fresh install or
    an edit of the file makes every kernel of that file stale together.  A file counts as cached
    when one of its kernels has a fresh index listing a compiled signature (not all: some kernels
    only run in tests or inlined into others).  This reads numba's cache index the way numba
    does; should that ever fail, the file counts as cached (no message rather than a wrong one).
    """
    cached: dict[str, bool] = {}
    for dispatcher in dispatchers:
        code = getattr(getattr(dispatcher, "py_func", None), "__code__", None)
        source = code.co_filename if code is not None else repr(dispatcher)
        if cached.get(source):
            continue
        try:  # a NullCache (cache=False) has no _cache_file: counted as cached, it never loads
            cached[source] = bool(dispatcher._cache._cache_file._load_index())
        except Exception:  # noqa: BLE001 - a numba internal changed: say nothing
            cached[source] = True
    return all(cached.values())

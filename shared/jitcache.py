"""Where the compiled flight kernels are cached, and whether a run will have to compile them.

Every numba kernel of the loop is ``njit(cache=True)``: numba compiles it on its first call
and keeps the machine code next to the source (``__pycache__`` of the kernel's package), so
later processes only load it.  Next to the source is not always writable: an installed wheel
in a system ``site-packages``, a read-only container image.  numba then tries the user-wide
cache dir, and when that is not writable either it refuses to cache at all (an error at
import).  :func:`configure_cache_dir` runs before numba is imported (``wavehil/__init__.py``)
and, when the kernels' folders are not writable and the user has not chosen
``NUMBA_CACHE_DIR``, points numba at a folder the user can write: ``$XDG_CACHE_HOME/wavehil/
numba`` (``~/.cache/wavehil/numba``), else one under the temporary directory.  Children
(``wavehil up``'s processes, sweep workers) inherit the choice through the environment.

:func:`kernels_cached` tells whether the cache holds code for every given kernel, so the
commands can say so before a first run compiles ("compiling flight kernels, first run only").
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, MutableMapping
from typing import Any

#: the packages whose modules hold ``njit(cache=True)`` kernels (folders next to this one)
KERNEL_PACKAGES = ("shared", "vehicle")

#: what a command prints before a run that compiles the kernels
COMPILING_MESSAGE = "compiling flight kernels, first run only (about 10-20 s; later runs load them)"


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


def user_cache_dir(environ: Mapping[str, str]) -> str:
    """``$XDG_CACHE_HOME/wavehil/numba``, or ``~/.cache/wavehil/numba``."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wavehil", "numba")


def configure_cache_dir(
    environ: MutableMapping[str, str] | None = None, folders: Iterable[str] | None = None
) -> str | None:
    """Set ``NUMBA_CACHE_DIR`` when numba could not cache next to the kernels' source.

    Parameters
    ----------
    environ : mutable mapping, optional
        The environment to read and update (default ``os.environ``; numba reads it when it is
        first imported).
    folders : iterable of str, optional
        The folders numba would cache in by default (default :func:`kernel_cache_folders`).

    Returns
    -------
    str or None
        The cache folder set, the user's own ``NUMBA_CACHE_DIR`` if there is one, or None when
        numba's default (next to the source) is writable and nothing was changed.
    """
    env: MutableMapping[str, str] = os.environ if environ is None else environ
    chosen = env.get("NUMBA_CACHE_DIR")
    if chosen:
        return chosen
    if all(_writable(f) for f in (kernel_cache_folders() if folders is None else folders)):
        return None
    import tempfile  # only on this path: wavehil's import (every command, --help too) stays lean

    for candidate in (
        user_cache_dir(env),
        os.path.join(tempfile.gettempdir(), f"wavehil-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}"),
    ):
        try:
            os.makedirs(candidate, exist_ok=True)
        except OSError:
            continue
        if _writable(candidate):
            env["NUMBA_CACHE_DIR"] = candidate
            return candidate
    return None  # nowhere to write: numba compiles in every process (it still runs)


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

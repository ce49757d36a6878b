"""Say so before a run compiles the flight kernels (``wavehil.shared.jitcache``).

The first run after an install (or after a kernel's source changed) compiles the numba kernels
of the plant, the controller, the wave transform and the sampler; later runs load them from the
cache.  :func:`announce_compile` prints :data:`~wavehil.shared.jitcache.COMPILING_MESSAGE` when
that first run is about to happen, so the wait is not silent.  With the ahead-of-time extension
(``wavehil compile``, :mod:`wavehil.shared.kernels`) nothing compiles and numba is not imported.
"""

from __future__ import annotations

import importlib
import os
from typing import Any, TextIO

from wavehil.shared import kernels
from wavehil.shared.jitcache import COMPILING_MESSAGE, kernels_cached

#: the modules whose module-level numba kernels a run calls
KERNEL_MODULES = (
    "wavehil.shared.waves",
    "wavehil.shared.sampling",
    "wavehil.shared.monitor_kernels",
    "wavehil.vehicle.backstepping",
    "wavehil.vehicle.quadrotor",
)


def import_kernel_modules() -> None:
    """Import every module of :data:`KERNEL_MODULES` (their kernels register themselves)."""
    for name in KERNEL_MODULES:
        importlib.import_module(name)


def flight_kernels() -> list[Any]:
    """numba's dispatcher of every kernel of :data:`KERNEL_MODULES` (imports numba)."""
    import_kernel_modules()
    return kernels.dispatchers()


def announce_compile(stream: TextIO, prefix: str = "wavehil") -> bool:
    """Print the first-run message on ``stream`` if the run will JIT-compile the kernels; True if printed.

    Nothing to say (and numba not imported) when the ahead-of-time extension is loaded.  When the
    run compiles and an extension for older kernel sources exists, also a hint to rebuild it.
    """
    import_kernel_modules()
    if kernels.aot_loaded() or kernels_cached(flight_kernels()):
        return False
    stream.write(f"[{prefix}] {COMPILING_MESSAGE}\n")
    if os.environ.get(kernels.AOT_ENV, "1") != "0":
        stale = kernels.stale_extensions()
        if kernels.find_extension() is not None:  # built for these sources, but not for this build or CPU
            stream.write(f"[{prefix}] {kernels.aot_reason()}\n")
        elif stale:
            stream.write(
                f"[{prefix}] the kernels' ahead-of-time extension ({stale[0]}) is for other kernel sources: "
                "run `wavehil compile` again to start without compiling\n"
            )
        else:
            stream.write(f"[{prefix}] `wavehil compile` builds them once per install instead (needs a C compiler)\n")
    stream.flush()
    return True

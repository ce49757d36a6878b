"""Say so before a run compiles the flight kernels (``wavehil.shared.jitcache``).

The first run after an install (or after a kernel's source changed) compiles the numba kernels
of the plant, the controller, the wave transform and the sampler; later runs load them from the
cache.  :func:`announce_compile` prints :data:`~wavehil.shared.jitcache.COMPILING_MESSAGE` when
that first run is about to happen, so the wait is not silent.
"""

from __future__ import annotations

import importlib
from typing import Any, TextIO

from wavehil.shared.jitcache import COMPILING_MESSAGE, kernels_cached

#: the modules whose module-level numba kernels a run calls
KERNEL_MODULES = (
    "wavehil.shared.waves",
    "wavehil.shared.sampling",
    "wavehil.shared.monitor_kernels",
    "wavehil.vehicle.backstepping",
    "wavehil.vehicle.quadrotor",
)


def flight_kernels() -> list[Any]:
    """Every ``njit`` dispatcher defined at module level in :data:`KERNEL_MODULES`."""
    from numba.core.registry import CPUDispatcher

    found: dict[int, Any] = {}
    for name in KERNEL_MODULES:
        for value in vars(importlib.import_module(name)).values():
            if isinstance(value, CPUDispatcher):
                found[id(value)] = value
    return list(found.values())


def announce_compile(stream: TextIO, prefix: str = "wavehil") -> bool:
    """Print the first-run message on ``stream`` if the kernels are not cached; True if printed."""
    if kernels_cached(flight_kernels()):
        return False
    stream.write(f"[{prefix}] {COMPILING_MESSAGE}\n")
    stream.flush()
    return True

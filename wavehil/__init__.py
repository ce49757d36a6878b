"""wavehil: emulate passivity-based networked control of a quadrotor.

Everything installed lives under this one name.  The layers, lowest first
(docs/architecture.md §1; checked by import-linter, see ``.importlinter``):

- ``wavehil.shared`` loop pieces (waves, sampling, receivers, lag, options) and the
  wire (packets, MAVLink codec and dialect, signing, transport, process runtime);
- ``wavehil.vehicle``, ``wavehil.groundstation``, ``wavehil.netem``: the three sides;
- ``wavehil.app``: the application (command line, launcher, simulator, scenarios,
  sweeps, reports, tlogs, GCS bridge, router, dashboard).
"""

__version__ = "0.1.0"

# before numba is first imported: a compile cache the user can write (wavehil.shared.jitcache)
from wavehil.shared.jitcache import configure_cache_dir  # noqa: E402

configure_cache_dir()

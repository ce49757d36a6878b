"""The wavehil MAVLink 2 dialect (messages and keys: docs/architecture.md §3).

``wavehil.xml`` defines the project messages (ids 25000..25099) on top of
pymavlink's ``common.xml``.  ``tools/gen_dialect.py`` generates two modules from it
(MAVLink 2, committed):

- ``wavehil_v20.py``, the whole dialect (every ``common.xml`` message, 1.8 MB, half a
  second to load when no ``.pyc`` can be kept): the GCS bridge and the tlog tools;
- ``wavelink_v20.py``, the wave link's slice of it: every project message and enum, the
  standard messages the processes exchange among themselves (HEARTBEAT, SYSTEM_TIME,
  ATTITUDE, LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED, POSITION_TARGET_LOCAL_NED,
  STATUSTEXT) and the enums they name.  Same ids, CRC extras and frames as the whole
  dialect (tests/test_wavelink.py); the loop's processes load only this one.

Import a generated module directly, not through ``mavutil`` or the
``MAVLINK_DIALECT`` environment variable::

    from wavehil.shared.mavlink import wavelink_v20 as mav

This package imports neither itself, so importing ``wavehil.shared.mavlink`` stays
cheap. For framing, wave-sample coding and message builders use
:mod:`wavehil.shared.mavcodec` and :class:`wavehil.shared.mavendpoint.MavEndpoint`
(``dialect=`` picks the whole dialect).
"""

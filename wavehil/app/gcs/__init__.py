"""Bridge to a real ground-control station: standard MAVLink 2 on UDP (QGroundControl, MAVProxy, MAVSDK).

:mod:`.geo`
    the flat-earth NED -> geodetic conversion, the home and the UDP endpoint texts
:mod:`.params`
    the parameter table the GCS reads and sets (:class:`~.params.Param`, :data:`~.params.PARAMS`)
:mod:`.link`
    :class:`~.link.UdpLink`, the UDP socket to the ground stations (a bridge's own, or a fleet's shared one)
:mod:`.bridge`
    :class:`~.bridge.GcsBridge`, the component that lives in a process with a Zenoh node
:mod:`.fleetbridge`
    :class:`~.fleetbridge.FleetBridge`, every vehicle of a fleet its own MAVLink system behind one endpoint
:mod:`.arguments`
    ``--gcs`` / ``--gcs-home`` for ``wavehil up`` and ``wavehil ground``, and the bridge they build
:mod:`.process`
    ``wavehil gcs-bridge``, the bridge as its own process (also ``python -m wavehil.app.gcs``)
"""

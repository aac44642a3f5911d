"""The MAVLink autopilot emulation (ArduPilot Copter and PX4 flavours) of the SITL, as a package.

- :mod:`~sitl.autopilot.core`: :class:`Autopilot`, one emulated autopilot over a vehicle model;
- :mod:`~sitl.autopilot.modes`: the flight-mode machine run once per physics step;
- :mod:`~sitl.autopilot.messages`, :mod:`~sitl.autopilot.commands`: incoming messages and commands;
- :mod:`~sitl.autopilot.telemetry` (message builders), :mod:`~sitl.autopilot.streams` (when each is sent);
- :mod:`~sitl.autopilot.link`: the transports (TCP server, UDP links, tlog);
- :mod:`~sitl.autopilot.flavor`, :mod:`~sitl.autopilot.params`, :mod:`~sitl.autopilot.control`,
  :mod:`~sitl.autopilot.frames`, :mod:`~sitl.autopilot.signing`: flavour tables, parameters,
  guidance and geofence, frame conversions, MAVLink signing;
- :mod:`~sitl.autopilot.view`: the protocols between them (no module imports the autopilot itself).
"""

from sitl.autopilot.core import Autopilot
from sitl.autopilot.view import AutopilotView, Outbox, VehicleLike

__all__ = ["Autopilot", "AutopilotView", "Outbox", "VehicleLike"]

"""The MAVLink layer that the ground station and the emulators share.

``gcs`` and ``vehicle_sim`` both speak it and may not import each other, so it is its own
package; it imports neither of them, nor ``planner``. Every MAVLink constant of the project is
defined here once, by name:

- ``swarmtrack.xml`` / ``swarmtrack.py``: the dialect (common.xml plus the radar and
  simulator-channel messages) and its generated pymavlink module.
- :mod:`swarmlink.px4`: PX4's mode numbers, setpoint masks, the force-arm magic number and the
  signing epoch.
- :mod:`swarmlink.signing`: the signature check every parser uses, and key files.

- ``swarmtrack.xml``: the dialect source (it ``<include>``s common.xml). Message ids
  59800-59809, outside every allocated block (see the XML's header comment).
- ``swarmtrack.py``: Python code generated from it by pymavlink's mavgen (MAVLink 2);
  regenerate with ``python -m swarmlink.generate`` after editing the XML (a test checks
  that the two agree).

Use ``from swarmlink import swarmtrack as mavlink`` like any pymavlink dialect module,
e.g. ``mavutil.mavlink_connection(url, dialect=...)`` is not needed: pass
``mavlink.MAVLink(file, srcSystem, srcComponent)`` or set ``mavutil.mavlink = mavlink``.

Identifiers of the simulator channel:
"""

from __future__ import annotations

#: System id of the simulator (the world) on its simulator channel; no vehicle uses it.
SIM_SYSTEM_ID = 250
#: Component id of simulator messages (MAV_COMP_ID_USER1), both from the world and from the
#: per-vehicle SWARMTRACK_SIM_STEP on each API link.
SIM_COMPONENT_ID = 25
#: First and last message id of the dialect's block.
MESSAGE_ID_FIRST = 59800
MESSAGE_ID_LAST = 59809

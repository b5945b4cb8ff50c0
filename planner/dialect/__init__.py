"""The swarmtrack MAVLink dialect: common.xml plus the radar and simulator-channel messages.

Why it lives in ``planner/``: both the ground station (``gcs``) and the vehicle emulators
(``vehicle_sim``) speak it, and the project's dependency rule forbids imports between
``gcs`` and ``vehicle_sim``; ``planner`` is the package both may import.

- ``swarmtrack.xml``: the dialect source (it ``<include>``s common.xml). Message ids
  59800-59809, outside every allocated block (see the XML's header comment).
- ``swarmtrack.py``: Python code generated from it by pymavlink's mavgen (MAVLink 2);
  regenerate with ``python -m planner.dialect.generate`` after editing the XML (a test checks
  that the two agree).

Use ``from planner.dialect import swarmtrack as mavlink`` like any pymavlink dialect module,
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

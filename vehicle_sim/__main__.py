"""``python -m vehicle_sim SCENARIO ...``: the same as ``swarmtrack sim``."""

from vehicle_sim.cli import main

raise SystemExit(main())

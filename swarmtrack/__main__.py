"""``python -m swarmtrack COMMAND ...``: the same as the ``swarmtrack`` console command."""

from swarmtrack.cli import main

raise SystemExit(main())

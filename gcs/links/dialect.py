"""Which generated pymavlink dialect module the links use.

The project's dialect (``swarmlink.swarmtrack``: common.xml plus the radar and lockstep
messages) when it is importable, else ``pymavlink.dialects.v20.common``. Every link takes the
module as a parameter, so tests and tools can pass either explicitly.
"""

from __future__ import annotations

import importlib
from types import ModuleType

PROJECT_DIALECT = "swarmlink.swarmtrack"
FALLBACK_DIALECT = "pymavlink.dialects.v20.common"


def default_dialect() -> ModuleType:
    """The project dialect if present, otherwise pymavlink's MAVLink 2 common set."""
    try:
        return importlib.import_module(PROJECT_DIALECT)
    except ImportError:
        return importlib.import_module(FALLBACK_DIALECT)

"""The component-information files a vehicle serves over MAVLink FTP.

COMPONENT_METADATA points at :data:`GENERAL_PATH`, the general metadata file
(``COMP_METADATA_TYPE_GENERAL``, QGroundControl's ``general.schema.json``), which names the
parameter metadata file (``COMP_METADATA_TYPE_PARAMETER``, ``parameter.schema.json``): every
parameter's type, default, range, allowed values and whether it can be written, from the
vehicle's own :class:`~vehicle_sim.params.ParamStore`.
"""

from __future__ import annotations

import json
import math
import zlib

from vehicle_sim.params import MAV_PARAM_TYPE_INT32, ParamStore

GENERAL_PATH = "/general.json"
PARAMETERS_PATH = "/parameters.json"
GENERAL_URI = "mftp://" + GENERAL_PATH
COMP_METADATA_TYPE_PARAMETER = 1


def parameter_metadata(params: ParamStore) -> bytes:
    rows = []
    for p in params.params:
        row: dict[str, object] = {
            "name": p.name,
            "type": "Int32" if p.param_type == MAV_PARAM_TYPE_INT32 else "Float",
            "default": p.value,
            "volatile": False,
            "readOnly": not p.writable,
        }
        if math.isfinite(p.minimum):
            row["min"] = p.minimum
        if math.isfinite(p.maximum):
            row["max"] = p.maximum
        if p.choices:
            row["values"] = [{"value": c, "description": str(c)} for c in p.choices]
        rows.append(row)
    return json.dumps({"version": 1, "parameters": rows}, indent=1).encode()


def metadata_files(params: ParamStore, firmware: str) -> dict[str, bytes]:
    """The served tree: ``{path: content}``, the general file first."""
    parameters = parameter_metadata(params)
    general = {
        "version": 1,
        "vendorName": "swarmtrack",
        "modelName": "swarmtrack vehicle emulator",
        "firmwareVersion": firmware,
        "hardwareVersion": "SITL",
        "metadataTypes": [{
            "type": COMP_METADATA_TYPE_PARAMETER,
            "uri": "mftp://" + PARAMETERS_PATH,
            "fileCrc": zlib.crc32(parameters) & 0xFFFFFFFF,
        }],
    }
    return {GENERAL_PATH: json.dumps(general, indent=1).encode(), PARAMETERS_PATH: parameters}

"""The files the service serves over MAVLink FTP, all from the parameter table
(``ParamTable``):

- ``general.json``, the component information protocol's general metadata file, whose URI and
  CRC32 COMPONENT_METADATA gives (https://mavlink.io/en/services/component_information.html);
  it names ``parameters.json``;
- ``parameters.json``, the parameter metadata in the format QGroundControl reads
  (COMP_METADATA_TYPE_PARAMETER; checked in the tests against
  ``protocols/component_metadata/parameter.schema.json``);
- ``@PARAM/param.pck``, the parameters and their values packed as ArduPilot serves them
  (``?withdefaults=1`` adds the defaults), built when it is opened.

The two JSON files are built once, at the start: the protocol takes metadata to be fixed from
boot.
"""

from __future__ import annotations

import json
import zlib
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from protocols import mavlink_ftp
from protocols.generated import uavbrake as dialect
from service.daemon.param_table import ParamTable

GENERAL_FILE = "general.json"
PARAMETERS_FILE = "parameters.json"
PARAM_PCK = "@PARAM/param.pck"
METADATA_VERSION = 3
"""``version`` of parameters.json: the current MAVLink schema's minimum."""
VENDOR = "uavbrake"


def firmware_version() -> str:
    """The installed package's version, ``major.minor.patch`` ("0.0.0" if not installed)."""
    try:
        number = version("uavbrake")
    except PackageNotFoundError:
        return "0.0.0"
    parts = [*number.split("+")[0].split("."), "0", "0"][:3]
    return ".".join(p if p.isdigit() else "0" for p in parts)


def parameter_metadata(table: ParamTable) -> dict[str, Any]:
    """parameters.json: one entry per parameter, in index order. Every value goes out as
    MAV_PARAM_TYPE_REAL32, so every type is Float; a whole-number parameter shows 0 decimals.
    The default is the configured value, the range the one a set is checked against."""
    entries = []
    for param in table.params.values():
        d = param.definition
        where = (f"gain {d.gain} of [{table.controller}] in the gains file" if d.gain
                 else f"[{d.setting.replace('.', '] ', 1)} in the service config")
        entry: dict[str, Any] = {
            "name": d.name, "type": "Float", "shortDesc": d.description,
            "longDesc": f"Sets {where}." + (" Takes effect at the next start." if d.restart
                                            else ""),
            "units": d.unit, "default": param.default, "min": param.min, "max": param.max,
            "decimalPlaces": 0 if param.integer else d.decimals,
            "rebootRequired": d.restart, "group": d.group,
            "category": "Standard" if d.setting else "Advanced"}
        if param.integer:
            entry["increment"] = 1
        entries.append(entry)
    return {"version": METADATA_VERSION, "parameters": entries}


def general_metadata(parameters_crc: int) -> dict[str, Any]:
    """general.json: who we are, and where the parameter metadata is."""
    return {"version": 1, "vendorName": VENDOR, "modelName": "uavbrake brake controller",
            "firmwareVersion": firmware_version(),
            "metadataTypes": [{"type": dialect.COMP_METADATA_TYPE_PARAMETER,
                               "uri": f"mftp://{PARAMETERS_FILE}",
                               "fileCrc": parameters_crc}]}


def _json_bytes(data: dict[str, Any]) -> bytes:
    return (json.dumps(data, indent=1, sort_keys=False) + "\n").encode("utf-8")


class ComponentFiles:
    """What MAVLink FTP serves, by path (a leading "/" is ignored)."""

    def __init__(self, table: ParamTable) -> None:
        self.table = table
        self.parameters = _json_bytes(parameter_metadata(table))
        self.general = _json_bytes(general_metadata(zlib.crc32(self.parameters)))
        self.general_crc = zlib.crc32(self.general)

    def read(self, path: str) -> bytes | None:
        """The file's bytes, or None if there is no such file."""
        name, _, query = path.lstrip("/").partition("?")
        if name == GENERAL_FILE:
            return self.general
        if name == PARAMETERS_FILE:
            return self.parameters
        if name == PARAM_PCK:
            return self.param_pck("withdefaults=1" in query.split("&"))
        return None

    def listing(self) -> list[tuple[str, int]]:
        """(name, size) of the files at the root."""
        return [(GENERAL_FILE, len(self.general)), (PARAMETERS_FILE, len(self.parameters))]

    def param_pck(self, with_defaults: bool) -> bytes:
        table = self.table
        return mavlink_ftp.encode_param_pck([
            (name, table.value(name), table.params[name].default if with_defaults else None)
            for name in table.ids])

    def component_metadata(self, time_boot_ms: int) -> Any:
        """COMPONENT_METADATA: where general.json is, and its CRC32."""
        return dialect.MAVLink_component_metadata_message(
            time_boot_ms & 0xFFFFFFFF, self.general_crc, f"mftp://{GENERAL_FILE}".encode())

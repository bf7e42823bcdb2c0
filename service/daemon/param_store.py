"""The parameters set over MAVLink, kept across restarts in one JSON file (``[mavlink]
param_file``), written atomically at every accepted set.

The file holds one set of gains per controller, as the gains file does, and one of service
settings::

    {"format": "uavbrake-params", "version": 1,
     "controllers": {"adaptive-optimal": {"BRK_K1": 45.0}}, "service": {"BRK_LOOP_HZ": 1000.0}}

At the next start the values of the running controller and the service's apply over the config
and gains files (``ParamTable.apply_stored``). A file that cannot be read or parsed is skipped
whole with a warning, a bad value alone: a stored parameter never stops the service from
starting. ``uavbrake service --reset-params`` removes the file.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

from service.runtime.atomic_file import write_atomically

FORMAT = "uavbrake-params"
VERSION = 1


class ParamStoreError(Exception):
    """The file cannot be written; the message names it."""


class ParamStore:
    """The file at ``path``. ``load`` once at the start; ``save`` from any thread."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._data: dict[str, Any] = {"format": FORMAT, "version": VERSION,
                                      "controllers": {}, "service": {}}

    def load(self, controller: str) -> tuple[dict[str, Any], list[str]]:
        """The stored values of ``controller`` and of the service, by name, and a warning for
        each part skipped. No file: nothing, no warning (a first start)."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {}, []
        except (OSError, UnicodeDecodeError) as e:
            return {}, [f"parameter file {self.path}: cannot read it ({e}); stored values "
                        f"skipped"]
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            return {}, [f"parameter file {self.path}: not JSON ({e}); stored values skipped"]
        if not isinstance(data, dict) or data.get("format") != FORMAT or \
                data.get("version") != VERSION:
            return {}, [f"parameter file {self.path}: not a {FORMAT} version {VERSION} file; "
                        f"stored values skipped"]
        warnings = []
        controllers = data.get("controllers")
        if not isinstance(controllers, dict):
            warnings.append(f"parameter file {self.path}: 'controllers' is not an object; "
                            f"its values skipped")
            controllers = {}
        service = data.get("service")
        if not isinstance(service, dict):
            warnings.append(f"parameter file {self.path}: 'service' is not an object; its "
                            f"values skipped")
            service = {}
        mine = controllers.get(controller, {})
        if not isinstance(mine, dict):
            warnings.append(f"parameter file {self.path}: controller {controller!r} is not "
                            f"an object; its values skipped")
            mine = {}
        # Keep what is readable, so the next save does not drop another controller's values.
        self._data = {"format": FORMAT, "version": VERSION,
                      "controllers": {k: v for k, v in controllers.items()
                                      if isinstance(v, dict)},
                      "service": dict(service)}
        return {**service, **mine}, warnings

    def save(self, controller: str, name: str, value: float, service_setting: bool) -> None:
        """Store ``name = value`` and write the file atomically (``write_atomically``: a power
        cut leaves the old file or the new one).
        ParamStoreError if it cannot be written; the value is then stored in memory only."""
        with self._lock:
            if service_setting:
                self._data["service"][name] = value
            else:
                self._data["controllers"].setdefault(controller, {})[name] = value
            try:
                write_atomically(self.path, json.dumps(self._data, indent=1, sort_keys=True)
                                 + "\n")
            except OSError as e:
                raise ParamStoreError(f"parameter file {self.path}: cannot write: "
                                      f"{e.strerror}") from None


def reset(path: Path) -> bool:
    """Remove the stored values; returns whether there were any."""
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    return True

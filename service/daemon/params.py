"""The service as a MAVLink component that a ground station presents well, answered on the
receive threads:

- the parameter protocol (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET) over the table of
  ``service.daemon.param_table``; a previous name (``legacy_name``) still works, answered with
  the new one;
- MAVLink FTP (``FtpServer``) for ``@PARAM/param.pck`` and the component metadata files
  (``ComponentFiles``);
- MAV_CMD_REQUEST_MESSAGE for COMPONENT_METADATA.

An accepted set is stored (``ParamStore``, when ``[mavlink] param_file`` names one) before it
is answered. What the control thread must do or say comes out of ``updates()`` between two
loops: new gains, and the notes (a set, a refusal and its bound, a previous name used, a store
that failed), which it says as STATUSTEXT and logs.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from protocols.generated import uavbrake as dialect
from service.daemon.component_metadata import ComponentFiles
from service.daemon.counters import Counters
from service.daemon.ftp_server import FtpServer
from service.daemon.param_store import ParamStore, ParamStoreError
from service.daemon.param_table import ParamTable
from service.runtime.transports import MavlinkLink


@dataclass(frozen=True, slots=True)
class ParamUpdate:
    """For the control thread: a note to say and, for a live gain's set, the new gains."""

    severity: int
    """MAV_SEVERITY of the note."""
    text: str
    gains: Any = None
    """The whole new gains (None: nothing to apply)."""


def _param_id(raw: str | bytes) -> str:
    return (raw if isinstance(raw, str) else raw.decode(errors="replace")).rstrip("\0")


class ParamServer:
    """Answers for ``table`` as (``system_id``, ``component_id``). A PARAM_SET is answered on
    every link with the value now in force (the new one, or the unchanged one after a refusal,
    counted in ``counters.param_rejects``). ``store``: where accepted sets are kept (None: not
    kept, and a parameter that needs a restart cannot be set). ``time_boot_ms()``: for
    COMPONENT_METADATA."""

    def __init__(self, table: ParamTable, system_id: int, component_id: int,
                 links: Sequence[MavlinkLink], counters: Counters,
                 store: ParamStore | None = None,
                 time_boot_ms: Callable[[], int] = lambda: 0) -> None:
        self.table = table
        self.system_id = system_id
        self.component_id = component_id
        self.links = links
        self.counters = counters
        self.store = store
        self.time_boot_ms = time_boot_ms
        self.files = ComponentFiles(table)
        self.ftp = FtpServer(self.files.read, self.files.listing)
        self._updates: queue.SimpleQueue[ParamUpdate] = queue.SimpleQueue()
        self._set_lock = threading.Lock()
        """Two links' receive threads may set at once: one set (check, store, apply) at a
        time."""

    def handle(self, link: MavlinkLink, msg: Any) -> bool:
        """A message received on ``link`` (a receive thread): True if it was for this server
        (a PARAM_* request, FILE_TRANSFER_PROTOCOL, or a request for COMPONENT_METADATA)."""
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            if msg.command != dialect.MAV_CMD_REQUEST_MESSAGE or \
                    round(msg.param1) != dialect.MAVLINK_MSG_ID_COMPONENT_METADATA:
                return False
            if self._for_us(msg):
                self._component_metadata(link, msg)
            return True
        if not kind.startswith("PARAM_") and kind != "FILE_TRANSFER_PROTOCOL":
            return False
        if kind == "FILE_TRANSFER_PROTOCOL":
            if msg.target_system == self.system_id and \
                    msg.target_component == self.component_id:
                for payload in self.ftp.handle(bytes(msg.payload)):
                    link.send(dialect.MAVLink_file_transfer_protocol_message(
                        0, msg.get_srcSystem(), msg.get_srcComponent(), payload))
            return True
        if not self._for_us(msg):
            return True
        ids = self.table.ids
        if kind == "PARAM_REQUEST_LIST":
            for i, name in enumerate(ids):
                link.send(self._param_value(name, i))
        elif kind == "PARAM_REQUEST_READ":
            found = ids[msg.param_index] if 0 <= msg.param_index < len(ids) \
                else self._resolve(_param_id(msg.param_id))
            if found is not None:
                link.send(self._param_value(found, ids.index(found)))
        elif kind == "PARAM_SET":
            self._set(_param_id(msg.param_id), float(msg.param_value))
        return True

    def _for_us(self, msg: Any) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.system_id) and \
            getattr(msg, "target_component", 0) in (0, self.component_id)

    def _resolve(self, pid: str) -> str | None:
        """The parameter ``pid`` names; a previous name is noted with its replacement."""
        name = self.table.resolve(pid)
        if name is not None and name != pid:
            self._note(dialect.MAV_SEVERITY_NOTICE, f"param {pid} is now {name}")
        return name

    def _set(self, pid: str, value: float) -> None:
        name = self._resolve(pid)
        if name is None:
            return
        with self._set_lock:
            why = self.table.refusal(name, value)
            restart = self.table.params[name].definition.restart
            if why is None and restart and self.store is None:
                why = f"{name} = {value:g} refused: no param_file"
            if why is None:
                why = self._accept(name, value, restart)
            if why is not None:
                self.counters.param_rejects += 1
                self._note(dialect.MAV_SEVERITY_WARNING, why)
            reply = self._param_value(name, self.table.ids.index(name))
        for out in self.links:
            out.send(reply)

    def _accept(self, name: str, value: float, restart: bool) -> str | None:
        """Store, then apply ``name = value``; the refusal if a restart parameter cannot be
        stored (it would never take effect)."""
        stored_error = None
        if self.store is not None:
            try:
                self.store.save(self.table.controller, name, value,
                                bool(self.table.params[name].definition.setting))
            except ParamStoreError as e:
                if restart:
                    return f"{name} = {value:g} refused: not stored ({e})"
                stored_error = str(e)
        gains = self.table.set(name, value)
        shown = self.table.value(name)
        text = f"param {name} = {shown:g}" + (" at next start" if restart else "")
        self._note(dialect.MAV_SEVERITY_NOTICE, text, gains)
        if stored_error is not None:
            self._note(dialect.MAV_SEVERITY_WARNING, f"param {name} not stored: {stored_error}")
        return None

    def _note(self, severity: int, text: str, gains: Any = None) -> None:
        self._updates.put(ParamUpdate(severity, text, gains))

    def _param_value(self, name: str, index: int) -> Any:
        return dialect.MAVLink_param_value_message(
            name.encode(), self.table.value(name), dialect.MAV_PARAM_TYPE_REAL32,
            len(self.table.ids), index)

    def _component_metadata(self, link: MavlinkLink, msg: Any) -> None:
        link.send(dialect.MAVLink_command_ack_message(
            msg.command, dialect.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(),
            msg.get_srcComponent()))
        link.send(self.files.component_metadata(self.time_boot_ms()))

    def updates(self) -> list[ParamUpdate]:
        """What was noted since the last call, oldest first (the control thread)."""
        out = []
        while True:
            try:
                out.append(self._updates.get_nowait())
            except queue.Empty:
                return out

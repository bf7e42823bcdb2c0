"""The service as a MAVLink component: MAVLink FTP, the packed parameter file (decoded by
MAVProxy's own decoder), the component metadata (against the JSON Schemas in protocols/), and
the one parameter table behind all of them and docs/service.md."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import jsonschema
import pytest

from protocols import mavlink_ftp as ftp
from protocols.generated import uavbrake as dialect
from protocols.mavlink_ftp import FtpError, FtpPayload, Opcode
from service.config import load_service_config
from service.core import controllers
from service.daemon.component_metadata import ComponentFiles
from service.daemon.counters import Counters
from service.daemon.ftp_server import BURST_PACKETS, MAX_SESSIONS, FtpServer
from service.daemon.param_table import ParamTable, markdown
from service.daemon.params import ParamServer
from tests.service.support import FakeLink

ROOT = Path(__file__).resolve().parents[2]
CONTROLLER = "adaptive-optimal"


def _table() -> ParamTable:
    return ParamTable(CONTROLLER, controllers.controller_class(CONTROLLER),
                      controllers.load_gains(CONTROLLER), load_service_config())


def _request(opcode: int, seq: int = 7, session: int = 3, offset: int = 0,
             data: bytes = b"", size: int = -1) -> bytes:
    return FtpPayload(seq, session, opcode, 0, False, offset, data, size).encode()


def _replies(server: FtpServer, payload: bytes) -> list[FtpPayload]:
    return [ftp.decode(p) for p in server.handle(payload)]


def _files(content: bytes) -> FtpServer:
    return FtpServer(lambda path: content if path.lstrip("/") == "f.bin" else None,
                     lambda: [("f.bin", len(content))])


@pytest.mark.parametrize("length", [0, 1, 238, 239, 240, 478, 1000, 239 * BURST_PACKETS,
                                    239 * BURST_PACKETS + 5, 25_000])
def test_a_burst_read_returns_the_file_and_ends_as_mavlink_ftp_says(length: int) -> None:
    """As MAVProxy reads: burst after burst from where the last one ended, until a short
    chunk or EndOfFile."""
    content = (bytes(range(256)) * 100)[:length]
    server = _files(content)
    (ack,) = _replies(server, _request(Opcode.OPEN_FILE_RO, data=b"f.bin"))
    assert (ack.opcode, ack.req_opcode, ack.seq, ack.session) == (Opcode.ACK,
                                                                   Opcode.OPEN_FILE_RO, 8, 3)
    assert struct.unpack("<I", ack.data) == (length,)
    data, offset, seq, last = b"", 0, 8, None
    while True:
        burst = _replies(server, _request(Opcode.BURST_READ_FILE, seq=seq, offset=offset,
                                          size=239))
        assert 1 <= len(burst) <= BURST_PACKETS
        assert [r.seq for r in burst] == list(range(seq + 1, seq + 1 + len(burst)))
        acks = [r for r in burst if r.opcode == Opcode.ACK]
        assert [r.offset for r in acks] == list(range(offset, offset + 239 * len(acks), 239))
        assert burst[-1].burst_complete and all(not r.burst_complete for r in burst[:-1])
        data += b"".join(r.data for r in burst if r.opcode == Opcode.ACK)
        last = burst[-1]
        if last.opcode == Opcode.NAK or len(last.data) < 239:
            break
        offset, seq = last.offset + len(last.data), last.seq
    assert data == content
    if length % 239:  # a short last chunk is the end of the file
        assert last.opcode == Opcode.ACK and len(last.data) < 239
    else:  # after a full one, the next burst is EndOfFile
        assert last.opcode == Opcode.NAK and last.data == bytes([FtpError.EOF])
    (term,) = _replies(server, _request(Opcode.TERMINATE_SESSION))
    assert term.opcode == Opcode.ACK
    (again,) = _replies(server, _request(Opcode.BURST_READ_FILE, size=239))
    assert again.opcode == Opcode.NAK and again.data == bytes([FtpError.INVALID_SESSION])


def test_read_file_list_and_the_errors() -> None:
    server = _files(b"x" * 300)
    (nak,) = _replies(server, _request(Opcode.OPEN_FILE_RO, data=b"/nope.json"))
    assert nak.opcode == Opcode.NAK and nak.data == bytes([FtpError.FILE_NOT_FOUND])
    _replies(server, _request(Opcode.OPEN_FILE_RO, data=b"/f.bin\0"))
    (part,) = _replies(server, _request(Opcode.READ_FILE, offset=239, size=100))
    assert part.opcode == Opcode.ACK and part.data == b"x" * 61 and part.offset == 239
    (end,) = _replies(server, _request(Opcode.READ_FILE, offset=300, size=100))
    assert end.opcode == Opcode.NAK and end.data == bytes([FtpError.EOF])
    (listing,) = _replies(server, _request(Opcode.LIST_DIRECTORY, data=b"/"))
    assert listing.data == b"Ff.bin\t300\0"
    (done,) = _replies(server, _request(Opcode.LIST_DIRECTORY, data=b"/", offset=1))
    assert done.opcode == Opcode.NAK and done.data == bytes([FtpError.EOF])
    (write,) = _replies(server, _request(Opcode.CREATE_FILE, data=b"/f.bin"))
    assert write.opcode == Opcode.NAK and write.data == bytes([FtpError.UNKNOWN_COMMAND])
    for session in range(MAX_SESSIONS):
        _replies(server, _request(Opcode.OPEN_FILE_RO, session=10 + session, data=b"f.bin"))
    (full,) = _replies(server, _request(Opcode.OPEN_FILE_RO, session=99, data=b"f.bin"))
    assert full.data == bytes([FtpError.NO_SESSIONS_AVAILABLE])
    (reset,) = _replies(server, _request(Opcode.RESET_SESSIONS))
    assert reset.opcode == Opcode.ACK
    (ok,) = _replies(server, _request(Opcode.OPEN_FILE_RO, session=99, data=b"f.bin"))
    assert ok.opcode == Opcode.ACK
    assert server.handle(b"\x01\x02") == []  # shorter than a header: no reply


@pytest.mark.parametrize("with_defaults", [False, True])
def test_mavproxys_decoder_reads_our_param_pck_as_the_table(with_defaults: bool) -> None:
    param_ftp = pytest.importorskip("MAVProxy.modules.lib.param_ftp",
                                    reason="MAVProxy is not installed (requirements.lock)")
    table = _table()
    table.set("BRK_K1", 45.0)
    files = ComponentFiles(table)
    data = files.read("@PARAM/param.pck" + ("?withdefaults=1" if with_defaults else ""))
    assert data is not None
    decoded = param_ftp.ftp_param_decode(data)
    assert [(n.decode(), v) for n, v, _ in decoded.params] == [
        (name, pytest.approx(table.value(name), rel=1e-6)) for name in table.ids]
    assert all(ptype == ftp.PCK_FLOAT for _, _, ptype in decoded.params)
    if with_defaults:
        assert [(n.decode(), v) for n, v, _ in decoded.defaults] == [
            (name, pytest.approx(table.params[name].default, rel=1e-6)) for name in table.ids]
        assert dict((n.decode(), v) for n, v, _ in decoded.defaults)["BRK_K1"] == 40.0
    else:
        assert decoded.defaults is None
    # Shared prefixes are packed: well under the 2 + 16 + 4 bytes a name would take alone.
    assert len(data) < 6 + len(table.ids) * 16


def _schema(name: str) -> dict:
    return json.loads((ROOT / "protocols" / name).read_text())


def test_the_metadata_validates_against_the_schemas_and_agrees_with_the_table() -> None:
    table = _table()
    files = ComponentFiles(table)
    general = json.loads(files.read("/general.json") or b"")
    parameters = json.loads(files.read("parameters.json") or b"")
    jsonschema.validate(general, _schema("general_metadata_schema.json"))
    jsonschema.validate(parameters, _schema("parameter_metadata_schema.json"))
    (entry,) = general["metadataTypes"]
    assert entry == {"type": dialect.COMP_METADATA_TYPE_PARAMETER,
                     "uri": "mftp://parameters.json", "fileCrc": zlib.crc32(files.parameters)}
    assert [p["name"] for p in parameters["parameters"]] == table.ids
    for p in parameters["parameters"]:
        param = table.params[p["name"]]
        d = param.definition
        assert (p["min"], p["max"], p["default"], p["units"], p["shortDesc"], p["group"],
                p["rebootRequired"]) == (param.min, param.max, param.default, d.unit,
                                         d.description, d.group, d.restart)
        assert p["decimalPlaces"] == (0 if param.integer else d.decimals)
    msg = files.component_metadata(1234)
    assert msg.file_crc == zlib.crc32(files.general) and msg.uri == "mftp://general.json"


def test_the_schema_refuses_what_a_ground_station_could_not_read() -> None:
    parameters = json.loads(ComponentFiles(_table()).parameters)
    schema = _schema("parameter_metadata_schema.json")
    for broken in ({"name": "A_NAME_OF_SEVENTEEN"}, {"type": "Double"}, {"min": "0"}):
        bad = json.loads(json.dumps(parameters))
        bad["parameters"][0].update(broken)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)


def test_the_component_answers_a_request_for_its_metadata_and_ftp_on_the_asking_link(
        ) -> None:
    asking, other = FakeLink(), FakeLink()
    server = ParamServer(_table(), 1, 191, [asking, other], Counters(),
                         time_boot_ms=lambda: 42)
    request = dialect.MAVLink_command_long_message(
        1, 191, dialect.MAV_CMD_REQUEST_MESSAGE, 0,
        dialect.MAVLINK_MSG_ID_COMPONENT_METADATA, 0, 0, 0, 0, 0, 0)
    request._header = dialect.MAVLink_header(request.id, srcSystem=255, srcComponent=190)
    assert server.handle(asking, request)
    ack, meta = asking.sent
    assert ack.get_type() == "COMMAND_ACK" and ack.result == dialect.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert meta.get_type() == "COMPONENT_METADATA" and meta.time_boot_ms == 42
    asking.sent.clear()
    open_ro = dialect.MAVLink_file_transfer_protocol_message(
        0, 1, 191, list(_request(Opcode.OPEN_FILE_RO, data=b"general.json")))
    open_ro._header = dialect.MAVLink_header(open_ro.id, srcSystem=255, srcComponent=190)
    assert server.handle(asking, open_ro)
    (reply,) = asking.sent
    assert (reply.target_system, reply.target_component) == (255, 190)
    assert ftp.decode(reply.payload).opcode == Opcode.ACK and other.sent == []
    other_command = dialect.MAVLink_command_long_message(1, 191, 511, 0, 0, 0, 0, 0, 0, 0, 0)
    assert not server.handle(asking, other_command)  # not ours: an input's


def test_the_parameter_list_in_the_docs_is_the_table() -> None:
    text = (ROOT / "docs" / "service.md").read_text()
    begin, end = "<!-- parameters: begin (uavbrake params --markdown) -->\n", \
        "<!-- parameters: end -->"
    assert begin in text and end in text, "docs/service.md lost its parameter list markers"
    listed = text[text.index(begin) + len(begin):text.index(end)]
    assert listed == markdown(), "regenerate the list: uavbrake params --markdown"

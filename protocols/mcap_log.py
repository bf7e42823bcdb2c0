"""The MCAP log: a writer that never blocks the control loop, and a reader that recovers.

Channels (JSON messages with JSON-schema schemas, so Foxglove and PlotJuggler open the file):

======================  ==========================  =====================================
topic                   schema file                 content
======================  ==========================  =====================================
/uavbrake/loop          log_schema.json             one record per control loop
/uavbrake/event         event_schema.json           mode transitions, faults
/uavbrake/can_raw       can_raw_schema.json         every CAN frame sent or received
/uavbrake/mavlink_raw   mavlink_raw_schema.json     every MAVLink frame sent or received
/uavbrake/run           run_schema.json             once at the start: what produced the log
/uavbrake/clock         clock_schema.json           1 Hz: the autopilot's clock (TIMESYNC)
======================  ==========================  =====================================

``LogWriter``: the ``write_*`` methods only put a tuple on a bounded queue (never waiting;
when it is full the record is dropped and counted). A writer thread JSON-encodes, adds to the
mcap ``Writer``, closes a chunk (compression and the file write) once its first message is
``chunk_age_s`` old, and fsyncs every ``fsync_period_s``. Any failure there (a full disk)
degrades logging: writing stops, ``health()`` says why, and the caller never sees an exception.

``read_log``: every complete chunk of a truncated or damaged file, plus a ``LossReport``.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, BinaryIO

import orjson
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from protocols.errors import ProtocolError

TOPIC_LOOP = "/uavbrake/loop"
TOPIC_EVENT = "/uavbrake/event"
TOPIC_CAN_RAW = "/uavbrake/can_raw"
TOPIC_MAVLINK_RAW = "/uavbrake/mavlink_raw"
TOPIC_RUN = "/uavbrake/run"
TOPIC_CLOCK = "/uavbrake/clock"
SCHEMA_FILES = {
    TOPIC_RUN: ("uavbrake.Run", "run_schema.json"),
    TOPIC_LOOP: ("uavbrake.Loop", "log_schema.json"),
    TOPIC_EVENT: ("uavbrake.Event", "event_schema.json"),
    TOPIC_CAN_RAW: ("uavbrake.CanRaw", "can_raw_schema.json"),
    TOPIC_MAVLINK_RAW: ("uavbrake.MavlinkRaw", "mavlink_raw_schema.json"),
    TOPIC_CLOCK: ("uavbrake.Clock", "clock_schema.json"),
}
"""topic -> (schema name, file in protocols/)."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 256 << 20
"""The reader refuses chunks that claim more uncompressed bytes [bytes]."""
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


def load_schema(topic: str) -> dict[str, Any]:
    """The JSON schema of ``topic`` (one of SCHEMA_FILES), parsed."""
    _, filename = SCHEMA_FILES[topic]
    schema: dict[str, Any] = json.loads(
        resources.files("protocols").joinpath(filename).read_text("utf-8"))
    return schema


def encode_record(record: Any) -> bytes:
    """Compact JSON of ``record`` (orjson); NaN and inf become null (JSON has neither, and
    Foxglove's parser rejects a file's message that contains them), numpy arrays and scalars
    become lists and numbers, an enum its value, a non-string key its string. TypeError
    (``orjson.JSONEncodeError``) if not serialisable; the writer counts such a record as
    unencodable and drops it."""
    return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


@dataclass(frozen=True, slots=True)
class LogWriterConfig:
    """LogWriter settings."""

    queue_size: int = 8192
    """Records the queue holds [-]: 8192 is 16 s of loops at 500 Hz before anything drops."""
    chunk_age_s: float = 0.5
    """A chunk is closed (compressed, written, flushed to the OS) once its first record is this
    old [s]; bounds what a process crash loses."""
    fsync_period_s: float = 0.5
    """Written data is fsync'ed this often [s]; bounds what a power cut loses."""
    chunk_size_bytes: int = 1 << 20
    """A chunk is also closed at this uncompressed size [bytes]."""
    compression: str = "zstd"
    """zstd, lz4 or none; Foxglove and PlotJuggler read all three."""
    drop_when_full: bool = True
    """True (real time): a full queue drops the record. False (the lockstep simulator, which
    runs faster than the disk): the producer waits for room instead."""

    def __post_init__(self) -> None:
        if self.compression not in _COMPRESSION:
            raise ProtocolError(f"compression {self.compression!r} not one of {list(_COMPRESSION)}")
        if self.queue_size < 1 or self.chunk_age_s <= 0 or self.fsync_period_s <= 0:
            raise ProtocolError("queue_size, chunk_age_s and fsync_period_s must be positive")


@dataclass(frozen=True, slots=True)
class LogHealth:
    """A snapshot of the writer's state."""

    degraded: bool
    """True once writing has stopped because of an error."""
    error: str | None
    """The error that degraded it."""
    records_written: int
    """Records handed to the mcap writer."""
    records_dropped: int
    """Records dropped because the queue was full."""
    records_lost: int
    """Records not written because logging had degraded."""
    records_unencodable: int
    """Records that were not JSON-serialisable."""
    bytes_written: int
    """Bytes that reached the file (or stream)."""
    flushes: int
    """Chunks closed on age, or at close (closes on size happen inside the mcap writer)."""
    fsyncs: int
    queue_depth: int


class _CountingSink:
    """Counts bytes on their way to the real stream, and answers ``tell`` without asking it."""

    def __init__(self, stream: BinaryIO) -> None:
        self.stream = stream
        self.bytes_written = 0

    def write(self, data: bytes) -> int:
        self.stream.write(data)
        self.bytes_written += len(data)
        return len(data)

    def tell(self) -> int:
        return self.bytes_written

    def flush(self) -> None:
        self.stream.flush()


_STOP = object()
WRITER_PERIOD_S = 0.02
"""The writer thread takes what is queued this often [s] (chunks still close on
``chunk_age_s``, so a crash loses at most that plus this)."""


class LogWriter:
    """An MCAP log written off the control thread. Thread-safe producers, one writer thread.

    ``sink``: a path (the file is created) or a binary stream positioned at 0 (tests pass
    BytesIO). Call ``close()`` to drain the queue and write the summary and footer.
    """

    def __init__(self, sink: str | os.PathLike[str] | BinaryIO,
                 config: LogWriterConfig | None = None, *,
                 clock_s: Callable[[], float] = time.monotonic) -> None:
        """``clock_s``: the writer thread's clock for chunk age and fsync period [s]."""
        self.config = config or LogWriterConfig()
        self._clock_s = clock_s
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=self.config.queue_size)
        self._wake = threading.Event()
        """Set by ``close``: the writer thread takes its batch at once."""
        self._drop_lock = threading.Lock()
        self._dropped = 0
        self._written = 0
        self._lost = 0
        self._unencodable = 0
        self._flushes = 0
        self._fsyncs = 0
        self._error: str | None = None
        self._closed = False
        self._owns_stream = isinstance(sink, str | os.PathLike)
        self._sink: _CountingSink | None = None
        try:
            stream = (open(sink, "wb") if isinstance(sink, str | os.PathLike)  # noqa: SIM115 (closed in close())
                      else sink)
            self._sink = _CountingSink(stream)
        except OSError as error:
            self._error = f"cannot open {sink}: {error}"
        self._thread = threading.Thread(target=self._run, name="mcap-log-writer", daemon=True)
        self._thread.start()

    # --- producer side: never blocks -------------------------------------------------------

    def _put(self, item: tuple[Any, ...]) -> bool:
        if not self.config.drop_when_full and self._error is None:
            self._queue.put(item)
            return True
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._drop_lock:
                self._dropped += 1
            return False
        return True

    def write_loop(self, record: dict[str, Any], *, log_time_ns: int | None = None) -> bool:
        """Enqueue one loop record (log_schema.json). ``log_time_ns``: MCAP log time [ns],
        default ``time.time_ns()`` now. False if dropped (queue full). Never raises or waits.

        The record is encoded later on the writer thread: do not mutate it after the call."""
        return self._put((TOPIC_LOOP, time.time_ns() if log_time_ns is None else log_time_ns,
                          record))

    def write_run(self, info: dict[str, Any], *, log_time_ns: int | None = None) -> bool:
        """Enqueue the run description (run_schema.json); write it first, once."""
        return self._put((TOPIC_RUN, time.time_ns() if log_time_ns is None else log_time_ns,
                          info))

    def write_event(self, t_s: float, severity: int, source: str, text: str, *,
                    log_time_ns: int | None = None) -> bool:
        """Enqueue an event (event_schema.json); severity is MAV_SEVERITY 0..7."""
        return self._put((TOPIC_EVENT, time.time_ns() if log_time_ns is None else log_time_ns,
                          {"t_s": t_s, "severity": severity, "source": source, "text": text}))

    def write_can_raw(self, t_s: float, arbitration_id: int, data: bytes, direction: str, *,
                      extended: bool = False, log_time_ns: int | None = None) -> bool:
        """Enqueue a raw CAN frame (can_raw_schema.json); direction "rx" or "tx"."""
        return self._put((TOPIC_CAN_RAW, time.time_ns() if log_time_ns is None else log_time_ns,
                          (t_s, arbitration_id, bytes(data), direction, extended)))

    def write_mavlink_raw(self, t_s: float, msg_id: int, data: bytes, direction: str, *,
                          log_time_ns: int | None = None) -> bool:
        """Enqueue a raw MAVLink frame (mavlink_raw_schema.json); msg_id -1 if not parsed."""
        return self._put((TOPIC_MAVLINK_RAW,
                          time.time_ns() if log_time_ns is None else log_time_ns,
                          (t_s, msg_id, bytes(data), direction)))

    def write_encoded(self, topic: str, log_time_ns: int, data: bytes) -> bool:
        """Enqueue a record of ``topic`` that is already encoded (``encode_record``), for a
        producer in another process (``service.runtime.log_process``)."""
        if topic not in SCHEMA_FILES:
            raise ProtocolError(f"no channel {topic!r}")
        return self._put((topic, log_time_ns, bytes(data)))

    def health(self) -> LogHealth:
        """Counters and state now; cheap, callable from any thread."""
        return LogHealth(
            degraded=self._error is not None, error=self._error,
            records_written=self._written, records_dropped=self._dropped,
            records_lost=self._lost, records_unencodable=self._unencodable,
            bytes_written=self._sink.bytes_written if self._sink else 0,
            flushes=self._flushes, fsyncs=self._fsyncs, queue_depth=self._queue.qsize())

    def close(self, timeout_s: float = 10.0) -> LogHealth:
        """Drain the queue, finish the file (summary, footer), close it if we opened it.

        Blocks up to ``timeout_s`` [s]: call it at shutdown, not from the control loop. If the
        writer thread is stuck in a write that long (a hung disk), it returns anyway and the
        file stays unfinished (``read_log`` still recovers its complete chunks)."""
        if not self._closed:
            self._closed = True
            with contextlib.suppress(queue.Full):
                self._queue.put(_STOP, timeout=timeout_s)
            self._wake.set()
            self._thread.join(timeout_s)
        return self.health()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- writer thread -----------------------------------------------------------------------

    def _degrade(self, error: BaseException) -> None:
        if self._error is None:
            self._error = f"{type(error).__name__}: {error}"

    def _run(self) -> None:
        writer = self._start()
        chunk_opened_s: float | None = None
        last_fsync_s = self._clock_s()
        unsynced = False
        stopping = False
        while not stopping:
            # A batch every WRITER_PERIOD_S, not a wake-up per record: each wake-up takes the
            # GIL from a control loop that is about to run (docs/profile.md).
            self._wake.wait(WRITER_PERIOD_S)
            self._wake.clear()
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is _STOP:
                    stopping = True
                    break
                if writer is not None and self._error is None:
                    self._add(writer, item)
                    if chunk_opened_s is None:
                        chunk_opened_s = self._clock_s()
                else:
                    self._lost += 1
            now_s = self._clock_s()
            if writer is None or self._error is not None:
                continue
            try:
                if chunk_opened_s is not None and now_s - chunk_opened_s >= self.config.chunk_age_s:
                    writer.flush()
                    self._flushes += 1
                    chunk_opened_s = None
                    unsynced = True
                if unsynced and now_s - last_fsync_s >= self.config.fsync_period_s:
                    self._fsync()
                    last_fsync_s = now_s
                    unsynced = False
            except Exception as error:  # a full disk, a closed stream: degrade, never die
                self._degrade(error)
        self._finish(writer)

    def _start(self) -> Writer | None:
        if self._sink is None:
            return None
        try:
            # mcap's Writer asks for a file object but calls only write, tell and flush on it.
            writer = Writer(self._sink, chunk_size=self.config.chunk_size_bytes,  # type: ignore[arg-type]
                            compression=_COMPRESSION[self.config.compression])
            writer.start(profile="", library="uavbrake")
            self._channels = {}
            for topic, (name, filename) in SCHEMA_FILES.items():
                schema = resources.files("protocols").joinpath(filename).read_bytes()
                schema_id = writer.register_schema(name, "jsonschema", schema)
                self._channels[topic] = writer.register_channel(topic, "json", schema_id)
            return writer
        except Exception as error:
            self._degrade(error)
            return None

    def _add(self, writer: Writer, item: tuple[Any, ...]) -> None:
        topic, log_time_ns, payload = item
        try:
            if isinstance(payload, bytes):  # encoded by the producer (write_encoded)
                data = payload
            else:
                if topic == TOPIC_CAN_RAW:
                    t_s, arbitration_id, raw, direction, extended = payload
                    payload = {"t_s": t_s, "id": arbitration_id, "extended": extended,
                               "data_hex": raw.hex(), "direction": direction}
                elif topic == TOPIC_MAVLINK_RAW:
                    t_s, msg_id, raw, direction = payload
                    payload = {"t_s": t_s, "id": msg_id, "data_hex": raw.hex(),
                               "direction": direction}
                data = encode_record(payload)
        except (TypeError, ValueError, RecursionError):
            self._unencodable += 1
            return
        try:
            writer.add_message(self._channels[topic], log_time=log_time_ns, data=data,
                               publish_time=log_time_ns, sequence=self._written)
            self._written += 1
        except Exception as error:  # the writer may close a full chunk here
            self._lost += 1
            self._degrade(error)

    def _fsync(self) -> None:
        assert self._sink is not None
        self._sink.flush()
        try:
            fileno = self._sink.stream.fileno()
        except (AttributeError, OSError, io.UnsupportedOperation):
            return  # an in-memory stream: nothing to sync
        os.fsync(fileno)
        self._fsyncs += 1

    def _finish(self, writer: Writer | None) -> None:
        while True:  # what arrived after the stop (a racing producer) is lost, and counted
            try:
                self._queue.get_nowait()
                self._lost += 1
            except queue.Empty:
                break
        if writer is not None and self._error is None:
            try:
                writer.finish()
                self._flushes += 1
                self._fsync()
            except Exception as error:
                self._degrade(error)
        if self._owns_stream and self._sink is not None:
            try:
                self._sink.stream.close()
            except OSError as error:
                self._degrade(error)


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One message read back."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: Any
    """Decoded JSON for json channels, raw bytes otherwise."""


@dataclass(frozen=True, slots=True)
class LossReport:
    """What ``read_log`` could not recover."""

    complete: bool
    """Footer reached and nothing damaged: the file is whole."""
    truncated: bool
    """The file ends before its footer (a crash, a full disk)."""
    damaged_records: int
    """Records skipped because they failed to parse or their CRC (the reader resyncs)."""
    undecodable_messages: int
    """Messages in good chunks whose JSON, or channel, was bad."""
    bytes_total: int
    bytes_unread: int
    """Bytes after the last record that parsed."""
    messages_recovered: int
    last_good_log_time_ns: int | None
    """Latest log time among recovered messages; None if none."""
    error: str | None
    """The first problem met, for humans."""


class _Recovery:
    """Walks an MCAP byte string record by record, keeping everything that parses."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: dict[str, list[LogMessage]] = {}
        self.damaged = 0
        self.undecodable = 0
        self.error: str | None = None
        self.last_time_ns: int | None = None
        self.count = 0

    def note(self, problem: str) -> None:
        if self.error is None:
            self.error = problem

    def record_at(self, pos: int) -> tuple[int, int] | None:
        """(opcode, end) of the record at ``pos`` if its header and body are in the data."""
        if pos + 9 > len(self.data):
            return None
        length = int.from_bytes(self.data[pos + 1:pos + 9], "little")
        end = pos + 9 + length
        return (self.data[pos], end) if end <= len(self.data) else None

    def parse_chunk(self, body: bytes) -> list[Any]:
        """The records of a chunk, its CRC checked (when written); raises on any damage."""
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        if chunk.uncompressed_size > MAX_CHUNK_BYTES:
            # a damaged size field would make the decompressor allocate it
            raise ProtocolError(f"chunk claims {chunk.uncompressed_size} bytes")
        return breakup_chunk(chunk, validate_crc=True)

    def handle(self, opcode: int, body: bytes) -> None:
        records: list[Any]
        if opcode == Opcode.CHUNK:
            records = self.parse_chunk(body)
        elif opcode == Opcode.SCHEMA:
            records = [Schema.read(ReadDataStream(io.BytesIO(body)))]
        elif opcode == Opcode.CHANNEL:
            records = [Channel.read(ReadDataStream(io.BytesIO(body)))]
        elif opcode == Opcode.MESSAGE:
            records = [Message.read(ReadDataStream(io.BytesIO(body)), len(body))]
        else:
            return  # indexes, statistics, ...: the data is in the chunks
        for record in records:
            if isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                self.channels[record.id] = record
            elif isinstance(record, Message):
                self.add_message(record)

    def add_message(self, message: Message) -> None:
        channel = self.channels.get(message.channel_id)
        if channel is None:
            self.undecodable += 1
            self.note(f"message on unknown channel {message.channel_id}")
            return
        data: Any = message.data
        if channel.message_encoding == "json":
            try:
                data = orjson.loads(message.data)
            except ValueError:
                self.undecodable += 1
                self.note(f"bad JSON on {channel.topic}")
                return
        self.messages.setdefault(channel.topic, []).append(LogMessage(
            channel.topic, message.log_time, message.publish_time, message.sequence, data))
        self.count += 1
        if self.last_time_ns is None or message.log_time > self.last_time_ns:
            self.last_time_ns = message.log_time

    def resync(self, start: int) -> int | None:
        """Offset of the next chunk at or after ``start`` that parses with a good CRC."""
        pos = start
        while True:
            pos = self.data.find(bytes([Opcode.CHUNK]), pos)
            if pos < 0:
                return None
            found = self.record_at(pos)
            if found is not None:
                try:
                    self.parse_chunk(self.data[pos + 9:found[1]])
                    return pos
                except Exception:  # not a chunk after all; keep looking
                    pass
            pos += 1


def read_log(source: str | os.PathLike[str] | bytes | BinaryIO
             ) -> tuple[dict[str, list[LogMessage]], LossReport]:
    """Every message of every complete chunk, by topic in file order, and what was lost.

    Works on truncated and damaged files; raises ProtocolError only if ``source`` is not MCAP
    at all (or cannot be read). A file cut inside its magic reads as empty and truncated.
    The whole file is read into memory: logs are bounded per run (issue 5)."""
    if isinstance(source, bytes | bytearray):
        data = bytes(source)
    elif hasattr(source, "read"):
        data = source.read()
    else:
        try:
            data = Path(source).read_bytes()
        except OSError as error:
            raise ProtocolError(f"cannot read {source}: {error}") from error
    if not (data[:len(MCAP_MAGIC)] == MCAP_MAGIC or MCAP_MAGIC.startswith(data)):
        raise ProtocolError("not an MCAP file (bad magic)")
    walk = _Recovery(data)
    pos = len(MCAP_MAGIC)
    good_end = min(len(data), pos)
    footer = False
    while pos < len(data):
        found = walk.record_at(pos)
        if found is None:
            nxt = walk.resync(pos + 1)
            if nxt is None:
                break  # the tail: a cut record
            walk.damaged += 1
            walk.note(f"bad record length at offset {pos}")
            pos = nxt
            continue
        opcode, end = found
        try:
            walk.handle(opcode, data[pos + 9:end])
        except Exception as error:  # mcap, struct, zstd, lz4, unicode: all mean damage here
            walk.damaged += 1
            walk.note(f"offset {pos}: {type(error).__name__}: {error}")
            nxt = walk.resync(pos + 1)
            if nxt is None:
                break
            pos = nxt
            continue
        pos = good_end = end
        if opcode == Opcode.FOOTER:
            footer = True
            if data[end:end + len(MCAP_MAGIC)] == MCAP_MAGIC:
                good_end += len(MCAP_MAGIC)
            break
    truncated = not footer
    if truncated:
        walk.note(f"no footer: file ends at {len(data)} bytes")
    report = LossReport(
        complete=footer and walk.damaged == 0 and walk.undecodable == 0,
        truncated=truncated, damaged_records=walk.damaged, undecodable_messages=walk.undecodable,
        bytes_total=len(data), bytes_unread=len(data) - good_end,
        messages_recovered=walk.count, last_good_log_time_ns=walk.last_time_ns, error=walk.error)
    return walk.messages, report


def export_can_raw_candump(source: str | os.PathLike[str] | bytes, path: str | Path,
                           channel: str = "can0") -> int:
    """Write a log's /uavbrake/can_raw frames as a ``candump -L`` file; returns the count.

    Timestamps are the MCAP log times [s]. Recovers what it can from a damaged log."""
    # Imported here: the daemon's log writer process imports this module and needs neither
    # cantools nor python-can (a third of its start-up).
    from protocols.can_codec import RawFrame, write_candump_log

    messages, _ = read_log(source)
    frames = []
    for message in messages.get(TOPIC_CAN_RAW, []):
        try:
            frames.append(RawFrame(message.log_time_ns * 1e-9, int(message.data["id"]),
                                   bytes.fromhex(message.data["data_hex"]),
                                   message.data["direction"] == "rx",
                                   bool(message.data.get("extended", False))))
        except (KeyError, TypeError, ValueError):
            continue  # a record that does not follow the schema: skip it, keep the rest
    return write_candump_log(path, frames, channel)


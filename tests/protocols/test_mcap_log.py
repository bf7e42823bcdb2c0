"""MCAP log: schema, writer guarantees (non-blocking, bounded age, full disk), recovering reader."""

from __future__ import annotations

import errno
import io
import json
import math
import random
import threading
import time
from typing import Any

import can
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from protocols import ProtocolError
from protocols.mcap_log import (
    MCAP_MAGIC,
    SCHEMA_FILES,
    TOPIC_CAN_RAW,
    TOPIC_EVENT,
    TOPIC_LOOP,
    TOPIC_MAVLINK_RAW,
    LogWriter,
    LogWriterConfig,
    encode_record,
    export_can_raw_candump,
    load_schema,
    read_log,
)


def loop_record(index: int, wheels: int = 2, truth: bool = True) -> dict[str, Any]:
    """A loop record as the sim and daemon produce it (log_schema.json)."""
    record: dict[str, Any] = {
        "t_s": index * 0.002,
        "loop": {"index": index, "start_ns": 1_000_000 + index * 2_000_000,
                 "compute_us": 150.0 + index % 7, "lateness_us": 80.5, "overruns": index // 500},
        "aircraft": {"speed_mps": 60.0 - index * 0.01, "speed_age_s": 0.04, "accel_mps2": -3.2,
                     "accel_age_s": 0.002, "mode": "BRAKING"},
        "wheels": [{"wheel_speed_radps": 190.0 + w, "wheel_speed_age_s": 0.002,
                    "motor_current_a": 12.5, "clamp_force_n": 21000.0 + index,
                    "motor_speed_radps": -3.0, "ema_age_s": 0.0015, "slip": 0.09,
                    "slip_reference": 0.1, "current_cmd_a": 13.0, "mode": "BRAKING",
                    "controller": {"theta_hat_0": 0.8, "critic_w_0": 1.5e-3, "excitation": 0.01,
                                   "optimal_slip": 0.11}} for w in range(wheels)],
    }
    if truth:
        record["truth"] = {"position_m": index * 0.1, "speed_mps": 60.0,
                           "wheels": [{"slip": 0.09, "mu": 0.7, "load_n": 9000.0,
                                       "clamp_force_n": 21010.0}] * wheels}
    return record


def write_log(sink: Any, records: int, config: LogWriterConfig | None = None) -> LogWriter:
    writer = LogWriter(sink, config or LogWriterConfig(chunk_size_bytes=16_384))
    for i in range(records):
        assert writer.write_loop(loop_record(i), log_time_ns=1_000_000_000 + i * 2_000_000)
        if i % 100 == 0:
            writer.write_event(i * 0.002, 6, "aircraft", f"event {i}",
                               log_time_ns=1_000_000_000 + i * 2_000_000)
            writer.write_can_raw(i * 0.002, 0x110, bytes([i % 256, 1, 2]), "rx",
                                 log_time_ns=1_000_000_000 + i * 2_000_000)
            writer.write_mavlink_raw(i * 0.002, 74, b"\xfd\x01", "tx",
                                     log_time_ns=1_000_000_000 + i * 2_000_000)
    return writer


RECORDS = 1500


@pytest.fixture(scope="module")
def intact() -> bytes:
    buf = io.BytesIO()
    health = write_log(buf, RECORDS).close()
    assert not health.degraded and health.records_written == RECORDS * 103 // 100
    return buf.getvalue()


def test_schemas_are_valid_and_records_conform() -> None:
    for topic in SCHEMA_FILES:
        jsonschema.Draft202012Validator.check_schema(load_schema(topic))
    validator = jsonschema.Draft202012Validator(load_schema(TOPIC_LOOP))
    validator.validate(json.loads(encode_record(loop_record(3))))
    validator.validate(json.loads(encode_record(loop_record(3, wheels=4, truth=False))))
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({"t_s": 0.0, "loop": {}, "aircraft": {}, "wheels": []})


def test_non_finite_numbers_become_null_and_still_conform() -> None:
    record = loop_record(1)
    record["aircraft"]["speed_mps"] = math.nan
    record["wheels"][0]["controller"]["theta_hat_0"] = -math.inf
    text = encode_record(record)
    back = json.loads(text)  # strict JSON: no NaN tokens
    assert b"NaN" not in text and b"Infinity" not in text
    assert back["aircraft"]["speed_mps"] is None
    assert back["wheels"][0]["controller"]["theta_hat_0"] is None
    jsonschema.Draft202012Validator(load_schema(TOPIC_LOOP)).validate(back)


def test_numpy_values_are_numbers_and_lists_and_an_unknown_type_is_a_type_error() -> None:
    record = loop_record(1)
    record["wheels"][0]["controller"]["theta_hat_0"] = np.float64(np.nan)
    record["wheels"][0]["controller"]["gram"] = np.array([[1.5, np.inf], [0.25, 2.0]])
    back = json.loads(encode_record(record))
    assert back["wheels"][0]["controller"]["theta_hat_0"] is None
    assert back["wheels"][0]["controller"]["gram"] == [[1.5, None], [0.25, 2.0]]
    assert json.loads(encode_record({"counts": {3: 1}})) == {"counts": {"3": 1}}  # as json did
    with pytest.raises(TypeError):
        encode_record({"t_s": object()})


def test_written_file_reads_back_complete(intact: bytes) -> None:
    messages, report = read_log(intact)
    assert report.complete and not report.truncated and report.bytes_unread == 0
    assert [m.data for m in messages[TOPIC_LOOP]] == [
        json.loads(encode_record(loop_record(i))) for i in range(RECORDS)]
    assert [m.data["text"] for m in messages[TOPIC_EVENT]] == [f"event {i}"
                                                                for i in range(0, RECORDS, 100)]
    assert messages[TOPIC_CAN_RAW][1].data == {"t_s": 0.2, "id": 0x110, "extended": False,
                                               "data_hex": "640102", "direction": "rx"}
    assert messages[TOPIC_MAVLINK_RAW][0].data["data_hex"] == "fd01"
    assert report.last_good_log_time_ns == 1_000_000_000 + (RECORDS - 1) * 2_000_000
    # mcap's own seeking reader agrees (the summary and footer are right)
    summary = make_reader(io.BytesIO(intact)).get_summary()
    assert summary is not None and summary.statistics.message_count == report.messages_recovered
    assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
        t: "json" for t in SCHEMA_FILES}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}


def _chunk_layout(data: bytes) -> list[tuple[int, int, int]]:
    """(start offset, end offset, message count) of each chunk, from the intact file's index."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
              if isinstance(r, Chunk)]
    counts = [sum(isinstance(r, Message) for r in breakup_chunk(c)) for c in chunks]
    assert len(summary.chunk_indexes) == len(counts) > 10
    return [(i.chunk_start_offset, i.chunk_start_offset + i.chunk_length, count)
            for i, count in zip(summary.chunk_indexes, counts, strict=True)]


def test_truncated_file_yields_every_complete_chunk(intact: bytes) -> None:
    layout = _chunk_layout(intact)
    everything, _ = read_log(intact)
    in_file_order = sorted((m for ms in everything.values() for m in ms),
                           key=lambda m: m.sequence)
    rng = random.Random(20260415)
    cuts = [rng.randrange(len(intact)) for _ in range(47)] + [0, 5, layout[3][1]]
    for cut in cuts:
        messages, report = read_log(intact[:cut])
        expected = sum(count for _, end, count in layout if end <= cut)
        got = sorted((m for ms in messages.values() for m in ms), key=lambda m: m.sequence)
        assert len(got) == expected == report.messages_recovered, cut
        assert got == in_file_order[:expected], cut
        assert report.truncated and not report.complete and report.damaged_records == 0
        assert report.bytes_total == cut and report.bytes_unread <= cut


def test_damaged_chunk_is_skipped_and_the_rest_recovered(intact: bytes) -> None:
    layout = _chunk_layout(intact)
    total = sum(count for _, _, count in layout)
    damaged = bytearray(intact)
    damaged[layout[4][1] - 50] ^= 0xFF  # inside chunk 5's compressed data
    _, report = read_log(bytes(damaged))
    assert report.damaged_records == 1 and not report.complete
    assert report.messages_recovered == total - layout[4][2]
    # a damaged length field: the reader resyncs on the next chunk
    damaged = bytearray(intact)
    start = layout[5][0]
    damaged[start + 1:start + 9] = (2**40).to_bytes(8, "little")
    _, report = read_log(bytes(damaged))
    assert report.damaged_records == 1
    assert report.messages_recovered == total - layout[5][2]


def test_reader_never_dies_on_garbage_after_the_magic() -> None:
    rng = random.Random(7)
    for _ in range(200):
        junk = MCAP_MAGIC + rng.randbytes(rng.randrange(0, 400))
        messages, report = read_log(junk)
        assert report.truncated or report.damaged_records >= 0
        assert isinstance(messages, dict)


def test_not_mcap_is_a_protocol_error(tmp_path) -> None:
    with pytest.raises(ProtocolError):
        read_log(b"hello, world")
    with pytest.raises(ProtocolError):
        read_log(tmp_path / "missing.mcap")
    messages, report = read_log(MCAP_MAGIC[:3])  # cut inside the magic: empty, truncated
    assert messages == {} and report.truncated


class BlockingStream(io.BytesIO):
    """A disk that stalls until released."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()

    def write(self, data: Any) -> int:
        self.release.wait(30)
        return super().write(data)


def test_enqueue_never_blocks_and_counts_drops_when_the_queue_is_full() -> None:
    stream = BlockingStream()
    writer = LogWriter(stream, LogWriterConfig(queue_size=100))
    durations_s = []
    accepted = 0
    for i in range(1000):
        t0 = time.perf_counter()
        accepted += writer.write_loop(loop_record(i))
        durations_s.append(time.perf_counter() - t0)
    # the writer thread is stuck in write() for up to 30 s; the caller never waits for it
    # (the bound is for a loaded CI machine's scheduling, not for the writer)
    assert max(durations_s) < 1.0
    health = writer.health()
    assert health.records_dropped == 1000 - accepted and health.records_dropped >= 899
    stream.release.set()
    health = writer.close()
    assert health.records_written == accepted and not health.degraded
    messages, report = read_log(stream.getvalue())
    assert report.complete and len(messages[TOPIC_LOOP]) == accepted


class FullDisk(io.BytesIO):
    """Accepts ``capacity`` bytes, then every write fails with ENOSPC."""

    def __init__(self, capacity: int) -> None:
        super().__init__()
        self.capacity = capacity

    def write(self, data: Any) -> int:
        if self.tell() + len(data) > self.capacity:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)


def test_full_disk_degrades_logging_and_keeps_what_was_written() -> None:
    stream = FullDisk(capacity=60_000)
    writer = LogWriter(stream, LogWriterConfig(chunk_size_bytes=8_000))
    durations_s = []
    for i in range(4000):
        t0 = time.perf_counter()
        writer.write_loop(loop_record(i), log_time_ns=i)
        durations_s.append(time.perf_counter() - t0)
        if i % 500 == 0:
            time.sleep(0.01)  # let the writer thread meet the full disk mid-run
    assert max(durations_s) < 1.0
    health = writer.close()
    assert health.degraded and "No space left" in (health.error or "")
    assert health.records_lost > 0
    assert health.records_written + health.records_lost + health.records_dropped == 4000
    messages, report = read_log(stream.getvalue())
    assert report.truncated and report.messages_recovered > 0
    assert [m.data["loop"]["index"] for m in messages[TOPIC_LOOP]] == list(
        range(report.messages_recovered))


def test_unwritable_path_degrades_instead_of_raising(tmp_path) -> None:
    writer = LogWriter(tmp_path / "no" / "such" / "dir" / "run.mcap")
    assert writer.write_loop(loop_record(0))
    health = writer.close()
    assert health.degraded and "cannot open" in (health.error or "")


def test_chunks_close_on_age_and_fsync_runs_on_period(tmp_path) -> None:
    path = tmp_path / "run.mcap"
    writer = LogWriter(path, LogWriterConfig(chunk_age_s=0.1, fsync_period_s=0.1))
    writer.write_loop(loop_record(0))
    deadline = time.monotonic() + 5.0
    while writer.health().flushes == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    # what a crash now would leave on disk: the record is already readable
    messages, report = read_log(path.read_bytes())
    assert len(messages[TOPIC_LOOP]) == 1 and report.truncated
    writer.write_loop(loop_record(1))
    while writer.health().fsyncs == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert writer.health().fsyncs >= 1
    writer.close()
    messages, report = read_log(path)
    assert report.complete and len(messages[TOPIC_LOOP]) == 2


def test_unencodable_records_are_counted_not_raised() -> None:
    buf = io.BytesIO()
    writer = LogWriter(buf)
    assert writer.write_loop({"t_s": 0.0, "bad": object()})
    assert writer.write_loop(loop_record(0))
    health = writer.close()
    assert health.records_unencodable == 1 and health.records_written == 1


def test_compression_choices_all_read_back() -> None:
    for compression in ("zstd", "lz4", "none"):
        buf = io.BytesIO()
        write_log(buf, 300, LogWriterConfig(compression=compression)).close()
        messages, report = read_log(buf.getvalue())
        assert report.complete and len(messages[TOPIC_LOOP]) == 300
    with pytest.raises(ProtocolError):
        LogWriterConfig(compression="bz2")


def test_can_raw_exports_to_candump(tmp_path, intact: bytes) -> None:
    path = tmp_path / "bus.log"
    assert export_can_raw_candump(intact, path) == RECORDS // 100
    frames = list(can.LogReader(str(path)))
    assert len(frames) == RECORDS // 100 and frames[1].arbitration_id == 0x110
    assert bytes(frames[1].data) == bytes([100, 1, 2])

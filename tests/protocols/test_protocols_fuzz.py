"""Arbitrary bytes into every decoder: a value or ProtocolError, never another exception.

Over 100,000 generated inputs in all: seeded random loops carry the volume (hypothesis is too
slow for it), hypothesis adds shrinking, structure-aware examples on top.
"""

from __future__ import annotations

import contextlib
import io
import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import ProtocolError
from protocols import mavlink_codec as mc
from protocols.can_codec import (
    DATABASE,
    EmaCommand,
    EmaMode,
    EmaStatus,
    FrameKind,
    FrameValidator,
    RejectCause,
    decode_frame,
    encode_command,
    encode_status,
)
from protocols.mcap_log import MCAP_MAGIC, LogWriter, LogWriterConfig, read_log

CAN_INPUTS = 60_000
MAVLINK_INPUTS = 40_000
MCAP_INPUTS = 1_500
EMA_IDS = [m.frame_id for m in DATABASE.messages]


def _within_dbc(arbitration_id: int, data: bytes) -> bool:
    message = DATABASE.get_message_by_frame_id(arbitration_id)
    values = message.decode(data, decode_choices=False)
    return all(s.minimum <= values[s.name] <= s.maximum and math.isfinite(values[s.name])
               for s in message.signals)


def _can_input(rng: random.Random, seeds: list[tuple[int, bytes]]) -> tuple[str, int, bytes]:
    roll = rng.random()
    if roll < 0.1:
        return ("valid", *rng.choice(seeds))
    if roll < 0.4:  # a valid frame with one to three distinct bits flipped
        arbitration_id, data = rng.choice(seeds)
        flipped = bytearray(data)
        for bit in rng.sample(range(8 * len(data)), rng.randint(1, 3)):
            flipped[bit // 8] ^= 1 << bit % 8
        return "flipped", arbitration_id, bytes(flipped)
    arbitration_id = rng.choice(EMA_IDS) if roll < 0.9 else rng.randrange(0x800)
    return "random", arbitration_id, rng.randbytes(
        rng.choice([0, 1, 3, 4, 5, 7, 8, 8, 8, 9, 12, 64]))


def test_can_decoders_on_random_frames() -> None:
    rng = random.Random(1)
    seeds = [encode_status(n, EmaStatus(rng.uniform(-50, 50), rng.uniform(0, 60000),
                                        rng.uniform(-1000, 1000), 50.0), rng.randrange(16))
             for n in range(4) for _ in range(8)]
    seeds += [encode_command(n, EmaCommand(rng.uniform(-40, 40), EmaMode.CURRENT),
                             rng.randrange(16)) for n in range(4) for _ in range(8)]
    controller = FrameValidator(range(4), [FrameKind.STATUS, FrameKind.HEARTBEAT], max_age_s=0.01)
    ema = FrameValidator([0], [FrameKind.COMMAND], max_age_s=0.01)
    decoded = 0
    for i in range(CAN_INPUTS):
        origin, arbitration_id, data = _can_input(rng, seeds)
        try:
            decode_frame(arbitration_id, data, is_extended_id=i % 97 == 0)
            decoded += 1
            # CRC8H2F has Hamming distance 4 here: 1-3 flipped bits are always caught
            assert origin != "flipped"
        except ProtocolError:
            pass
        for validator in (controller, ema):
            frame = validator.accept(arbitration_id, data, rx_time_s=i * 1e-3,
                                     now_s=i * 1e-3 + rng.choice([0.0, 0.005, 0.02]))
            if frame is not None:  # what reaches a controller is always in range
                assert frame.kind in validator.kinds and frame.node in validator.expected_nodes
                assert _within_dbc(arbitration_id, data)
    # the corpus reaches every layer: some frames decode, some are rejected for each cause
    assert decoded > 1000
    assert controller.accepted > 100 and ema.accepted > 10
    for cause in RejectCause:
        assert controller.rejected[cause] + ema.rejected[cause] > 0, cause


@settings(max_examples=1000, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=16), st.booleans())
def test_can_decode_hypothesis(arbitration_id: int, data: bytes, extended: bool) -> None:
    with contextlib.suppress(ProtocolError):
        decode_frame(arbitration_id, data, is_extended_id=extended)


def _mavlink_seeds() -> list[bytes]:
    tx = mc.MavlinkEndpoint(1, 1)
    signed = mc.MavlinkEndpoint(1, 1, mc.SigningConfig(bytes(32), 10**9))
    messages = [
        mc.build_wheel_distance(1, [1.0, 2.0]), mc.build_global_position_int(5, 30.0, 1.0),
        mc.build_vfr_hud(30.0), mc.build_scaled_imu(5, -3.0), mc.build_highres_imu(5, -3.0),
        mc.build_extended_sys_state(mc.LandedState.ON_GROUND),
        mc.build_brake_command(mc.BrakeCommand(1, 191, 0, 0.5, True)),
        mc.build_brake_status(mc.BrakeStatus(1, 30.0, mc.BrakeMode.BRAKING, mc.BrakeFault(0), (
            mc.WheelTelemetry(0.1, 0.1, 5.0, 9000.0, 0.8, 0.12, mc.BrakeMode.BRAKING, 0),))),
        mc.build_statustext(4, "ARMED -> BRAKING"), mc.build_heartbeat(),
    ]
    return [tx.pack(m) for m in messages] + [signed.pack(m) for m in messages]


def _check_parsed(messages: list[mc.MAVLinkMessage]) -> int:
    parsed = 0
    for msg in messages:
        try:
            mc.parse_message(msg)
            parsed += 1
        except ProtocolError:
            pass
    return parsed


def test_mavlink_endpoint_on_random_bytes() -> None:
    rng = random.Random(2)
    seeds = _mavlink_seeds()
    plain = mc.MavlinkEndpoint(1, 191)
    signing = mc.MavlinkEndpoint(1, 191, mc.SigningConfig(bytes(32), 10**9))
    parsed = 0
    for _ in range(MAVLINK_INPUTS):
        roll = rng.random()
        if roll < 0.5:  # a valid frame, damaged, maybe cut, maybe glued to another
            data = bytearray(rng.choice(seeds))
            for _ in range(rng.randint(0, 3)):
                data[rng.randrange(len(data))] = rng.randrange(256)
            if rng.random() < 0.3:
                del data[rng.randrange(len(data)):]
            data += rng.choice(seeds) if rng.random() < 0.3 else b""
        elif roll < 0.7:  # random bytes after a frame marker, random length field
            data = bytearray([rng.choice([0xFD, 0xFE])]) + rng.randbytes(rng.randrange(1, 300))
        else:
            data = bytearray(rng.randbytes(rng.randrange(0, 64)))
        for endpoint in (plain, signing):
            parsed += _check_parsed(endpoint.feed(bytes(data)))
    assert plain.counters.parser_errors == 0 and signing.counters.parser_errors == 0
    assert plain.counters.accepted > 1000 and parsed > 1000
    assert plain.counters.bad_crc > 0 and plain.counters.garbage_bytes > 0
    assert signing.counters.unsigned_rejected > 0 and signing.counters.bad_signature > 0


@settings(max_examples=500, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=5))
def test_mavlink_feed_hypothesis(chunks: list[bytes]) -> None:
    endpoint = mc.MavlinkEndpoint(1, 191, mc.SigningConfig(bytes(32), 0))
    for chunk in chunks:
        _check_parsed(endpoint.feed(chunk))


def _small_log() -> bytes:
    buf = io.BytesIO()
    writer = LogWriter(buf, LogWriterConfig(chunk_size_bytes=512))
    for i in range(60):
        writer.write_loop({"t_s": i * 0.002, "loop": {"index": i}}, log_time_ns=i)
        writer.write_event(i * 0.002, 6, "test", "x" * (i % 10), log_time_ns=i)
    writer.close()
    return buf.getvalue()


def test_mcap_reader_on_damaged_files() -> None:
    rng = random.Random(3)
    good = _small_log()
    for _ in range(MCAP_INPUTS):
        data = bytearray(good)
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(8, len(data))] = rng.randrange(256)
        if rng.random() < 0.5:
            del data[rng.randrange(8, len(data)):]
        messages, report = read_log(bytes(data))
        recovered = sum(len(ms) for ms in messages.values())
        assert recovered == report.messages_recovered <= 120
        assert 0 <= report.bytes_unread <= report.bytes_total == len(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_mcap_reader_hypothesis(data: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        read_log(data)
    _, report = read_log(MCAP_MAGIC + data)  # after the magic, damage is reported, never raised
    assert report.bytes_total == len(data) + len(MCAP_MAGIC)

"""EMA CAN frames: CRC, round trips, encoder refusals, validator rejections, bus load, logs."""

from __future__ import annotations

import dataclasses
import itertools
import math
import subprocess
import sys
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols import ProtocolError, can_codec
from protocols.can_codec import (
    COMMAND_VALIDITIES_S,
    CRC8H2F_POLY,
    DATABASE,
    CanBusError,
    CanControllerStatus,
    CanErrorClass,
    EmaCommand,
    EmaFault,
    EmaHeartbeat,
    EmaMode,
    EmaState,
    EmaStatus,
    FrameKind,
    FrameValidator,
    RawFrame,
    RejectCause,
    bus_load,
    crc8_h2f,
    decode_error_frame,
    decode_frame,
    encode_command,
    encode_error_frame,
    encode_heartbeat,
    encode_status,
    frame_bits_worst_case,
    frame_id,
    write_candump_log,
)

DBC_PATH = Path(__file__).resolve().parents[2] / "protocols" / "ema.dbc"
nodes = st.integers(0, 3)
counters = st.integers(0, 15)
statuses = st.builds(
    EmaStatus,
    motor_current_a=st.floats(-50, 50),
    clamp_force_n=st.floats(-1000, 60000),
    motor_speed_radps=st.floats(-1000, 1000),
    temperature_degc=st.integers(-40, 200).map(float),
    faults=st.integers(0, 15).map(EmaFault),
)
commands = st.builds(EmaCommand, current_setpoint_a=st.floats(-40, 40),
                     mode=st.sampled_from(EmaMode),
                     validity_s=st.sampled_from(COMMAND_VALIDITIES_S))
heartbeats = st.builds(EmaHeartbeat, state=st.sampled_from(EmaState),
                       faults=st.integers(0, 0xFFFF).map(EmaFault),
                       sequence=st.integers(0, 255))


def test_crc8h2f_check_value() -> None:
    # AUTOSAR SWS_CRCLibrary: CRC8H2F("123456789") = 0xDF
    assert crc8_h2f(b"123456789") == 0xDF
    assert crc8_h2f(bytes([0x00, 0x00, 0x00, 0x00])) == 0x12


def _hamming_distance(poly: int, codeword_bits: int) -> int:
    """Minimum weight of an undetected error pattern of an 8-bit CRC over codeword_bits."""
    syndromes = []
    for pos in range(codeword_bits):
        rem = 1
        for _ in range(pos):
            rem <<= 1
            if rem & 0x100:
                rem ^= 0x100 | poly
        syndromes.append(rem)
    if len(set(syndromes)) < codeword_bits:
        return 2
    single = set(syndromes)
    if any(a ^ b in single for a, b in itertools.combinations(syndromes, 2)):
        return 3
    pairs: dict[int, list[tuple[int, int]]] = {}
    for i, j in itertools.combinations(range(codeword_bits), 2):
        key = syndromes[i] ^ syndromes[j]
        if any(len({i, j, a, b}) == 4 for a, b in pairs.get(key, [])):
            return 4
        pairs.setdefault(key, []).append((i, j))
    return 5


def test_crc_choice_keeps_hamming_distance_4_on_the_status_frame() -> None:
    # 16-bit data id + 7 payload bytes + 8-bit CRC = 80-bit code word
    assert _hamming_distance(CRC8H2F_POLY, 80) == 4
    assert _hamming_distance(0x1D, 80) == 3  # SAE J1850, the alternative we did not take


@given(nodes, statuses, counters)
def test_status_round_trip(node: int, status: EmaStatus, counter: int) -> None:
    arbitration_id, data = encode_status(node, status, counter)
    assert arbitration_id == 0x110 + node and len(data) == 8
    frame = decode_frame(arbitration_id, data)
    assert (frame.kind, frame.node, frame.counter) == (FrameKind.STATUS, node, counter)
    got = frame.value
    assert isinstance(got, EmaStatus)
    assert got.motor_current_a == pytest.approx(status.motor_current_a, abs=0.0125 / 2 + 1e-9)
    assert got.clamp_force_n == pytest.approx(status.clamp_force_n, abs=2 + 1e-9)
    assert got.motor_speed_radps == pytest.approx(status.motor_speed_radps, abs=0.25 + 1e-9)
    assert got.temperature_degc == status.temperature_degc
    assert got.faults == status.faults
    # the frame is the same after a second trip: quantisation is idempotent
    assert encode_status(node, got, counter) == (arbitration_id, data)
    # cantools' own decoder (what `python3 -m cantools decode` uses) agrees
    assert DATABASE.decode_message(arbitration_id, data)["ClampForce"] == got.clamp_force_n


@given(nodes, commands, counters)
def test_command_round_trip(node: int, command: EmaCommand, counter: int) -> None:
    arbitration_id, data = encode_command(node, command, counter)
    assert arbitration_id == 0x100 + node and len(data) == 4
    frame = decode_frame(arbitration_id, data)
    assert (frame.kind, frame.node, frame.counter) == (FrameKind.COMMAND, node, counter)
    assert isinstance(frame.value, EmaCommand)
    assert frame.value.mode == command.mode
    assert frame.value.current_setpoint_a == pytest.approx(command.current_setpoint_a,
                                                           abs=0.001 + 1e-9)
    assert frame.value.validity_s == command.validity_s


@given(st.sampled_from(sorted(m.frame_id for m in DATABASE.messages)),
       st.binary(min_size=8, max_size=8))
def test_the_codec_packs_and_unpacks_every_frame_as_cantools_does(arbitration_id: int,
                                                                  payload: bytes) -> None:
    # The codec packs the DBC's bits itself (cantools is 2-3x slower on the control loop's
    # path); cantools, reading the same DBC independently, is the oracle, bit for bit.
    message = DATABASE.get_message_by_frame_id(arbitration_id)
    spec = can_codec._BY_ID[arbitration_id]
    data = payload[:message.length]
    values = message.decode_simple(data, decode_choices=False, scaling=True)
    assert can_codec._unpack(spec, data) == values
    assert bytes(can_codec._pack(spec, values, check_range=False)) == \
        message.encode(values, scaling=True, strict=False) == data


def test_the_codec_agrees_with_cantools_at_every_signals_raw_boundaries() -> None:
    for message in DATABASE.messages:
        spec = can_codec._BY_ID[message.frame_id]
        for signal in message.signals:
            mask = (1 << signal.length) - 1
            for raw in (0, 1, mask >> 1, (mask >> 1) + 1, mask - 1, mask):
                data = (raw << signal.start).to_bytes(message.length, "little")
                values = message.decode_simple(data, decode_choices=False, scaling=True)
                assert can_codec._unpack(spec, data) == values, (message.name, signal.name, raw)
                assert bytes(can_codec._pack(spec, values, check_range=False)) == data


def test_command_validity_is_bits_14_15_of_byte_1() -> None:
    # EMA1, counter 5, CURRENT, 10 A (raw 5000 = 0x1388, little-endian in bytes 2-3), 8 ms
    # (code 2): byte 1 = counter 0x5 | mode 1 << 4 | code 2 << 6 = 0x95. The CRC is over the
    # frame id 0x0101 (little-endian) and bytes 1..3, by the reference checked above.
    payload = bytes([0x95, 0x88, 0x13])
    expected = bytes([crc8_h2f(bytes([0x01, 0x01]) + payload)]) + payload
    assert encode_command(1, EmaCommand(10.0, EmaMode.CURRENT, validity_s=0.008), 5) \
        == (0x101, expected)
    # Validity 0 is the frame an existing sender sends: bits 14-15 zero (byte 1 = 0x15).
    legacy = bytes([0x15, 0x88, 0x13])
    assert encode_command(1, EmaCommand(10.0, EmaMode.CURRENT), 5) \
        == (0x101, bytes([crc8_h2f(bytes([0x01, 0x01]) + legacy)]) + legacy)
    decoded = decode_frame(0x101, expected).value
    assert isinstance(decoded, EmaCommand) and decoded.validity_s == 0.008
    codes = [(encode_command(0, EmaCommand(0.0, EmaMode.RELEASE, validity_s=v), 0)[1][1] >> 6)
             for v in COMMAND_VALIDITIES_S]
    assert codes == [0, 1, 2, 3] and COMMAND_VALIDITIES_S == (0.0, 0.004, 0.008, 0.016)


@given(nodes, heartbeats)
def test_heartbeat_round_trip(node: int, heartbeat: EmaHeartbeat) -> None:
    arbitration_id, data = encode_heartbeat(node, heartbeat)
    assert arbitration_id == 0x700 + node and len(data) == 4
    frame = decode_frame(arbitration_id, data)
    assert frame.value == heartbeat and frame.counter is None


@pytest.mark.parametrize("bad", [
    EmaStatus(math.nan, 0, 0, 20), EmaStatus(0, math.inf, 0, 20),
    EmaStatus(51.0, 0, 0, 20), EmaStatus(0, 60001, 0, 20), EmaStatus(0, 0, -1001, 20),
    EmaStatus(0, 0, 0, 201), EmaStatus(0, 0, 0, 20, EmaFault.UNDERVOLTAGE),
])
def test_encode_status_refuses(bad: EmaStatus) -> None:
    with pytest.raises(ProtocolError):
        encode_status(0, bad, 0)


def test_encode_refuses_bad_counter_node_and_setpoint() -> None:
    with pytest.raises(ProtocolError):
        encode_command(0, EmaCommand(1.0, EmaMode.CURRENT), 16)
    with pytest.raises(ProtocolError):
        encode_command(4, EmaCommand(1.0, EmaMode.CURRENT), 0)
    with pytest.raises(ProtocolError):
        encode_command(0, EmaCommand(40.1, EmaMode.CURRENT), 0)
    for validity_s in (0.005, 0.02, -0.004, math.nan):
        with pytest.raises(ProtocolError):
            encode_command(0, EmaCommand(1.0, EmaMode.CURRENT, validity_s=validity_s), 0)


def test_unchecked_encoding_lets_the_emulator_send_implausible_values() -> None:
    arbitration_id, data = encode_status(1, EmaStatus(0, 65000, 0, 20), 0, check_range=False)
    with pytest.raises(ProtocolError) as info:
        decode_frame(arbitration_id, data)
    assert info.value.cause is RejectCause.OUT_OF_RANGE  # type: ignore[attr-defined]
    with pytest.raises(ProtocolError):  # beyond what 15 bits hold: refused even unchecked
        encode_status(1, EmaStatus(0, 70000, 0, 20), 0, check_range=False)


def test_crc_covers_the_frame_id() -> None:
    arbitration_id, data = encode_status(0, EmaStatus(1.0, 100.0, 0.0, 20.0), 3)
    decode_frame(arbitration_id, data)
    with pytest.raises(ProtocolError) as info:  # the same bytes under node 1's id
        decode_frame(frame_id(FrameKind.STATUS, 1), data)
    assert info.value.cause is RejectCause.BAD_CRC  # type: ignore[attr-defined]


STATUS = EmaStatus(5.0, 12000.0, 10.0, 40.0)


def _status(node: int, counter: int) -> tuple[int, bytes]:
    return encode_status(node, STATUS, counter)


def _validator() -> FrameValidator:
    return FrameValidator([0, 1], [FrameKind.STATUS, FrameKind.HEARTBEAT], max_age_s=0.01)


def test_validator_accepts_a_good_stream_and_tolerates_lost_frames() -> None:
    validator = _validator()
    for counter in [14, 15, 0, 1, 3, 6]:  # wraps, then steps of 2 and 3
        assert validator.accept(*_status(0, counter), rx_time_s=1.0, now_s=1.001) is not None
    assert validator.accepted == 6 and validator.lost_frames == 3
    assert sum(validator.rejected.values()) == 0
    assert validator.last_accept_s(FrameKind.STATUS, 0) == 1.0
    assert validator.last_accept_s(FrameKind.STATUS, 1) is None


def test_validator_rejects_and_counts_every_cause() -> None:
    validator = _validator()
    t = 1.0

    def feed(arbitration_id: int, data: bytes, rx: float = t, **kw: bool) -> bool:
        return validator.accept(arbitration_id, data, rx_time_s=rx, now_s=t, **kw) is not None

    assert feed(*_status(0, 0))
    arbitration_id, data = _status(0, 1)
    corrupt = bytes([data[0], data[1], data[2] ^ 0x10, *data[3:]])
    assert not feed(arbitration_id, corrupt)                       # bad CRC
    assert not feed(arbitration_id, data[:7])                      # wrong DLC
    assert not feed(arbitration_id, data, rx=t - 0.02)             # stale
    assert not feed(arbitration_id, data, rx=t + 0.5)              # from the future
    assert not feed(0x123, bytes(8))                               # unknown id
    assert not feed(arbitration_id, data, is_extended_id=True)     # extended id
    assert not feed(*encode_command(0, EmaCommand(1, EmaMode.CURRENT), 0))  # not taken here
    assert not feed(*_status(2, 0))                                # unexpected node
    assert not feed(*encode_status(0, EmaStatus(0, 64000, 0, 20), 1, check_range=False))
    # none of the above moved the counter reference (still 0): 1 is accepted
    assert feed(arbitration_id, data)
    assert not feed(arbitration_id, data)                          # repeated
    assert not feed(*_status(0, 0))                                # backwards: jump, resync to 0
    assert feed(*_status(0, 1))                                    # continues from the resync
    assert not feed(*_status(0, 6))                                # skipped 4: jump
    assert validator.counts() == {
        "accepted": 3, "lost_frames": 0, "unknown_id": 3, "unexpected_node": 1, "wrong_dlc": 1,
        "bad_crc": 1, "out_of_range": 1, "repeated_counter": 1, "counter_jump": 2, "stale": 2,
    }


def test_validator_counters_are_per_node_and_kind() -> None:
    validator = _validator()
    assert validator.accept(*_status(0, 5), rx_time_s=0.0, now_s=0.0)
    assert validator.accept(*_status(1, 5), rx_time_s=0.0, now_s=0.0)  # node 1's own stream
    heartbeat = encode_heartbeat(0, EmaHeartbeat(EmaState.OPERATIONAL, EmaFault(0), 7))
    assert validator.accept(*heartbeat, rx_time_s=0.0, now_s=0.0)
    assert validator.accept(*heartbeat, rx_time_s=0.0, now_s=0.0)  # no counter on a heartbeat


def test_validator_refuses_bad_settings() -> None:
    with pytest.raises(ProtocolError):
        FrameValidator([0], [FrameKind.STATUS], max_age_s=0.0)
    with pytest.raises(ProtocolError):
        FrameValidator([0], [FrameKind.STATUS], max_age_s=1.0, max_counter_jump=16)


def test_worst_case_frame_bits_and_bus_load() -> None:
    # textbook: an 8-byte standard frame is at most 135 bits with stuffing, 111 without
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    # 2 wheels at 500 Hz on 500 kbit/s: 2*500*(95+135) + 2*10*95 = 231,900 bit/s
    assert bus_load(500, 2, 500e3) == pytest.approx(231_900 / 500e3)
    assert bus_load(1000, 4, 1e6) > 0.9  # the configuration docs/protocols.md warns about


def test_candump_log_reads_back_with_python_can(tmp_path) -> None:
    frames = [RawFrame(1700000000.0 + i * 0.002, *_status(i % 2, i % 16), is_rx=bool(i % 3))
              for i in range(20)]
    path = tmp_path / "ema.log"
    assert write_candump_log(path, frames, channel="vcan0") == 20
    first_line = path.read_text().splitlines()[0]
    assert first_line.startswith("(1700000000.000000) vcan0 110#")
    back = list(can.LogReader(str(path)))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (f.arbitration_id, f.data) for f in frames]
    assert [m.timestamp for m in back] == pytest.approx([f.timestamp_s for f in frames])
    with pytest.raises(ProtocolError):
        write_candump_log(tmp_path / "ema.asc", frames)


def test_cantools_command_line_decodes_the_candump_log(tmp_path) -> None:
    path = tmp_path / "ema.log"
    write_candump_log(path, [RawFrame(1.0, *_status(1, 4))])
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
        input=path.read_text(), capture_output=True, text=True, timeout=60, check=True)
    assert "EMA1_STATUS(" in result.stdout and "ClampForce: 12000 N" in result.stdout


# --- SocketCAN error frames ---------------------------------------------------------------------
error_classes = st.builds(CanErrorClass, st.integers(0, 0x1FF))  # 0x200: the counters' flag
controller_states = st.builds(CanControllerStatus, st.integers(0, 0x7F))
bus_errors = (st.builds(CanBusError, error_classes, controller_states, st.none(), st.none())
              | st.builds(CanBusError, error_classes, controller_states, st.integers(0, 255),
                          st.integers(0, 255)))


@given(bus_errors)
def test_error_frame_round_trip(error: CanBusError) -> None:
    assert decode_error_frame(*encode_error_frame(error)) == error


@given(st.integers(0, 0x1FFFFFFF), st.binary(max_size=8))
def test_any_error_frame_decodes_and_describes(arbitration_id: int, data: bytes) -> None:
    error = decode_error_frame(arbitration_id, data)
    assert error.describe()
    assert error.bus_off == bool(arbitration_id & 0x40)


def test_error_frame_as_the_linux_kernel_sends_it() -> None:
    """A controller going bus-off after TX errors (can/error.h: CAN_ERR_BUSOFF | CAN_ERR_CRTL,
    data[1] = CAN_ERR_CRTL_TX_PASSIVE, counters in data[6..7] with CAN_ERR_CNT)."""
    error = decode_error_frame(0x244, bytes([0, 0x20, 0, 0, 0, 0, 0xFF, 0x03]))
    assert error.bus_off and not error.restarted
    assert error.controller == CanControllerStatus.TX_PASSIVE
    assert (error.tx_error_count, error.rx_error_count) == (255, 3)
    assert error.describe() == "CONTROLLER(TX_PASSIVE)|BUS_OFF|tec=255 rec=3"
    assert decode_error_frame(0x100, b"").restarted
    assert decode_error_frame(0x4000, b"").describe() == "0x4000"


wheel_statuses = st.builds(
    EmaStatus,
    motor_current_a=st.floats(-50, 50),
    clamp_force_n=st.floats(-1000, 60000),
    motor_speed_radps=st.floats(-1000, 1000),
    temperature_degc=st.none(),
    faults=st.integers(0, 15).map(EmaFault),
    wheel_speed_radps=st.floats(0, 500),
)


@given(nodes, wheel_statuses, counters)
def test_status_with_the_wheel_speed_round_trip(node: int, status: EmaStatus,
                                                counter: int) -> None:
    arbitration_id, data = encode_status(node, status, counter)
    assert arbitration_id == 0x120 + node and len(data) == 8
    frame = decode_frame(arbitration_id, data)
    assert (frame.kind, frame.node, frame.counter) == (FrameKind.STATUS_WHEEL, node, counter)
    got = frame.value
    assert isinstance(got, EmaStatus) and got.temperature_degc is None
    assert got.wheel_speed_radps == pytest.approx(status.wheel_speed_radps, abs=0.125 + 1e-9)
    assert got.motor_current_a == pytest.approx(status.motor_current_a, abs=0.025 / 2 + 1e-9)
    assert got.clamp_force_n == pytest.approx(status.clamp_force_n, abs=4 + 1e-9)
    assert got.motor_speed_radps == pytest.approx(status.motor_speed_radps, abs=0.25 + 1e-9)
    assert got.faults == status.faults
    assert encode_status(node, got, counter) == (arbitration_id, data)
    assert DATABASE.decode_message(arbitration_id, data)["WheelSpeed"] == got.wheel_speed_radps


def test_a_status_carries_a_temperature_or_a_wheel_speed() -> None:
    base = EmaStatus(1.0, 100.0, 0.0, 40.0)
    with pytest.raises(ProtocolError, match="either a temperature"):
        encode_status(0, EmaStatus(1.0, 100.0, 0.0, 40.0, wheel_speed_radps=10.0), 0)
    with pytest.raises(ProtocolError, match="either a temperature"):
        encode_status(0, EmaStatus(1.0, 100.0, 0.0, None), 0)
    with pytest.raises(ProtocolError, match="WheelSpeed"):
        encode_status(0, EmaStatus(1.0, 100.0, 0.0, None, wheel_speed_radps=501.0), 0)
    arb, data = encode_status(0, EmaStatus(1.0, 100.0, 0.0, None, wheel_speed_radps=505.0), 0,
                              check_range=False)
    with pytest.raises(can_codec.FrameError) as info:
        decode_frame(arb, data)
    assert info.value.cause is RejectCause.OUT_OF_RANGE
    # Its CRC covers its own id: the same payload under the STATUS id fails.
    arb, data = encode_status(1, dataclasses.replace(base, temperature_degc=None,
                                                     wheel_speed_radps=100.0), 3)
    with pytest.raises(can_codec.FrameError) as info:
        decode_frame(frame_id(FrameKind.STATUS, 1), data)
    assert info.value.cause is RejectCause.BAD_CRC


def test_the_wheel_speed_costs_no_bus_time_and_1_khz_fits_1_mbit() -> None:
    # STATUS_WHEEL is 8 bytes like STATUS: 2 wheels at 1 kHz with wheel speed on CAN,
    # 2*1000*(95+135) + 2*10*95 = 461,900 bit/s: 46 % of 1 Mbit/s, 92 % of 500 kbit/s.
    assert DATABASE.get_message_by_frame_id(0x120).length == 8
    assert bus_load(1000, 2, 1e6) == pytest.approx(0.4619)
    assert bus_load(1000, 2, 1e6) < 0.5 < bus_load(1000, 2, 500e3)

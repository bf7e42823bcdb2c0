"""The sensor paths in the daemon: SET_MESSAGE_INTERVAL asked, retried, refused and slow; the
wheel-speed source per wheel; the arming floor; and the staleness bounds the lockstep
simulator shares with the daemon."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from plant_emulator.scenario import load_scenario
from plant_emulator.sim import simulate
from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from protocols.errors import ConfigError
from service.config import SensorsConfig, load_service_config, override, staleness_limits
from service.core.controllers.base import SlipReference
from service.core.freshness import STALE_PERIODS, choose_wheel_speed, stale_after_s
from service.daemon.inputs import Inputs, Stamped
from service.daemon.streams import MESSAGE_IDS, REFUSAL_HOLD_S, StreamMonitor
from service.daemon.validation import InputCheck
from service.harness.in_process import run_landing
from tests.service.support import FakeLink
from tests.service.test_daemon_validation import NOW_S, STATUS, fresh_inputs, refresh

CFG = load_service_config()
AUTOPILOT = mc.MavlinkEndpoint(1, 1)       # what the service hears: system 1, the autopilot
SERVICE = mc.MavlinkEndpoint(1, 191)


def heard(msg: Any) -> Any:
    """``msg`` as the service's parser hands it over: sent by the autopilot."""
    (out,) = SERVICE.feed(AUTOPILOT.pack(msg))
    return out


def monitor(**sensors: Any) -> tuple[StreamMonitor, FakeLink, list[tuple[int, str]]]:
    said: list[tuple[int, str]] = []
    link = FakeLink()
    cfg = dataclasses.replace(CFG.sensors, **sensors)
    m = StreamMonitor(cfg, link, lambda sev, text, _source: said.append((sev, text)))  # type: ignore[arg-type]
    return m, link, said


CHECKED = InputCheck(CFG, 1.0 / CFG.loop.rate_hz).check(fresh_inputs(), NOW_S)


def test_requests_go_out_one_at_a_time_once_the_autopilot_is_heard_and_are_retried() -> None:
    m, link, said = monitor(request_retry_s=0.5)
    m.service(0.0, CHECKED)
    assert link.sent == []                     # nobody heard yet: nothing asked
    m.heard(heard(mc.build_heartbeat()), 0.0)
    m.service(0.0, CHECKED)
    m.service(0.4, CHECKED)                    # not yet due again
    m.service(0.5, CHECKED)                    # no answer: the same request again
    requests = [mc.parse_message(heard(s)) for s in link.sent]
    assert [(r.message_id, r.interval_us, r.confirmation) for r in requests] == [
        (9000, 2000, 0), (9000, 2000, 1)]
    assert (requests[0].target_system, requests[0].target_component) == (1, 1)
    m.heard(heard(mc.build_command_ack(mc.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1, 191)), 0.6)
    m.service(0.6, CHECKED)                    # acknowledged: the next message is asked for
    assert mc.parse_message(heard(link.sent[-1])).message_id == 33
    asked = [s.name for s in m.streams]
    assert asked == ["WHEEL_DISTANCE", "GLOBAL_POSITION_INT", "HIGHRES_IMU",
                     "EXTENDED_SYS_STATE"]
    assert said == []


def test_a_refusal_and_a_slow_stream_are_said_once() -> None:
    m, _, said = monitor()
    m.heard(heard(mc.build_heartbeat()), 0.0)
    m.service(0.0, CHECKED)
    m.heard(heard(mc.build_command_ack(mc.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       mc.CommandResult.DENIED, 1, 191)), 0.01)
    m.service(0.01, CHECKED)
    assert len(said) == 1 and said[0][1].startswith("stream WHEEL_DISTANCE refused (DENIED)")
    m.heard(heard(mc.build_command_ack(mc.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1, 191)), 0.02)
    # GLOBAL_POSITION_INT granted at 10 Hz asked, but it comes at 5 Hz.
    for k in range(20):
        t = 0.02 + 0.2 * k
        m.heard(heard(mc.build_global_position_int(round(t * 1000), 50.0, 0.0)), t)
        m.service(t, CHECKED)
    assert m.streams[1].measured_hz == pytest.approx(5.0, abs=1.0)
    slow = [text for _, text in said if "GLOBAL_POSITION_INT at" in text]
    assert len(slow) == 1 and "asked 10 Hz" in slow[0]
    assert "result=DENIED" in m.summary() and "GLOBAL_POSITION_INT asked=10Hz" in m.summary()


def test_no_wheel_distance_is_asked_for_when_the_wheel_speed_is_on_can_only() -> None:
    m, _, _ = monitor(wheel_speed_sources=("can",))
    assert m.streams[0].name == "GLOBAL_POSITION_INT"


def wheel_distance_at(inp: Inputs, rate_hz: float, now_s: float) -> None:
    inp.wheel_distance_rx_s.extend(now_s - k / rate_hz for k in reversed(range(40)))


@pytest.mark.parametrize(("rate_hz", "refused"), [(50.0, True), (100.0, False)])
def test_a_mavlink_wheel_speed_below_the_floor_refuses_to_arm(rate_hz: float,
                                                              refused: bool) -> None:
    cfg = override(CFG, sensors={"min_wheel_speed_rate_hz": 75.0})
    inp = fresh_inputs(cfg)
    wheel_distance_at(inp, rate_hz, NOW_S)
    checked = InputCheck(cfg, 1.0 / cfg.loop.rate_hz).check(inp, NOW_S)
    assert checked.mavlink_wheel_rate_hz == pytest.approx(rate_hz)
    assert checked.rate_refused is refused and checked.braking_allowed is not refused
    assert all(checked.usable)                  # STANDBY, not a FAULT of the inputs
    m, _, said = monitor(min_wheel_speed_rate_hz=75.0)
    m.service(NOW_S, checked)
    m.service(NOW_S + 2 * REFUSAL_HOLD_S, checked)
    assert [text.startswith("arming refused: wheel speed 50 Hz < 75 Hz floor")
            for _, text in said] == ([True] if refused else [])


def test_a_can_wheel_speed_is_preferred_and_the_floor_does_not_apply_to_it() -> None:
    cfg = override(CFG, sensors={"wheel_speed_sources": ("can", "mavlink"),
                                 "min_wheel_speed_rate_hz": 75.0})
    inp = fresh_inputs(cfg, omega_radps=190.0)
    wheel_distance_at(inp, 25.0, NOW_S)
    with_wheel = dataclasses.replace(STATUS, temperature_degc=None, wheel_speed_radps=180.0)
    inp.ema = [inp.stamp(with_wheel, NOW_S), inp.stamp(STATUS, NOW_S)]  # wheel 1: no CAN speed
    checked = InputCheck(cfg, 1.0 / cfg.loop.rate_hz).check(inp, NOW_S)
    assert checked.wheel_speed_sources == ("can", "mavlink")
    assert [s.wheel_speed_radps for s in checked.sensors] == [180.0, 190.0]
    assert checked.rate_refused                 # wheel 1 brakes on the 25 Hz MAVLink speed
    inp.ema[1] = inp.stamp(with_wheel, NOW_S)
    checked = InputCheck(cfg, 1.0 / cfg.loop.rate_hz).check(inp, NOW_S)
    assert checked.wheel_speed_sources == ("can", "can") and not checked.rate_refused


def test_an_implausible_can_wheel_speed_falls_back_to_mavlink_and_with_neither_it_faults(
        ) -> None:
    cfg = override(CFG, sensors={"wheel_speed_sources": ("can", "mavlink")})
    check = InputCheck(cfg, 1.0 / cfg.loop.rate_hz)
    inp = fresh_inputs(cfg)
    with_wheel = dataclasses.replace(STATUS, temperature_degc=None, wheel_speed_radps=180.0)
    inp.ema = [inp.stamp(dataclasses.replace(with_wheel, wheel_speed_radps=600.0), NOW_S),
               inp.stamp(with_wheel, NOW_S)]
    checked = check.check(inp, NOW_S)           # wheel 0's CAN speed is implausible
    assert checked.wheel_speed_sources == ("mavlink", "can")
    inp.wheel_speed = inp.stamp((190.0, 190.0), NOW_S - 2 * check.limits.wheel_speed_s)
    checked = check.check(inp, NOW_S)
    assert checked.wheel_speed_sources == (None, "can") and checked.usable == (False, True)
    assert checked.faults == mc.BrakeFault.IMPLAUSIBLE_INPUT  # fresh, but implausible


def test_staleness_follows_the_configured_rate() -> None:
    assert stale_after_s(0.05, 500.0) == 0.05 and stale_after_s(0.05, None) == 0.05
    assert stale_after_s(0.05, 25.0) == pytest.approx(STALE_PERIODS / 25.0)
    limits = staleness_limits(override(CFG, sensors={"wheel_speed_rate_hz": 25.0}))
    assert limits.wheel_speed_s == pytest.approx(0.1)
    fresh_25 = choose_wheel_speed(limits, float("nan"), float("inf"), 100.0, 0.09)
    stale_500 = choose_wheel_speed(staleness_limits(CFG), float("nan"), float("inf"),
                                   100.0, 0.09)
    assert fresh_25.source == "mavlink" and stale_500.source is None


def write_config(tmp_path: Path, **sensors: float) -> Path:
    """The shipped service.toml with ``[sensors]`` values replaced."""
    text = Path(CFG.path).read_text()
    for key, value in sensors.items():
        lines = [f"{key} = {value!r}" if line.startswith(f"{key} =") else line
                 for line in text.splitlines()]
        text = "\n".join(lines) + "\n"
    path = tmp_path / "service.toml"
    path.write_text(text)
    return path


def with_sensors(name: str, **sensors: Any) -> Any:
    sc = load_scenario(name)
    return dataclasses.replace(sc, plant=dataclasses.replace(
        sc.plant, sensors=dataclasses.replace(sc.plant.sensors, **sensors)))


def test_the_simulator_calls_a_15_hz_stream_stale_exactly_when_the_daemon_would(
        tmp_path: Path) -> None:
    """15 Hz (67 ms apart) against a service that asks for 500 Hz: stale after 50 ms, so
    the wheels fault between samples; asking for 15 Hz widens the bound to 2.5 periods, in
    the simulator as in the daemon, and they never fault."""
    sc = with_sensors("light", wheel_speed_rate_hz=15.0)
    ref = SlipReference.parse("fixed:0.1")
    asked_500 = simulate(sc, "pid", ref, service_config=write_config(
        tmp_path, min_wheel_speed_rate_hz=0.0, max_wheel_speed_arrival_age_s=0.0)).trace["mode"]
    asked_15 = simulate(sc, "pid", ref, service_config=write_config(
        tmp_path, min_wheel_speed_rate_hz=0.0, max_wheel_speed_arrival_age_s=0.0,
        wheel_speed_rate_hz=15.0)).trace["mode"]
    # 50 ms fresh of every 67: about a quarter of the loops fault.
    assert 0.15 < (asked_500 == "FAULT").mean() < 0.35
    assert "FAULT" not in set(asked_15.ravel()) and "BRAKING" in set(asked_15.ravel())
    limits = staleness_limits(load_service_config(tmp_path / "service.toml"))
    assert InputCheck(load_service_config(tmp_path / "service.toml"),
                      1 / 500).limits.wheel_speed_s == limits.wheel_speed_s


def test_the_simulator_refuses_to_arm_below_the_floor(tmp_path: Path) -> None:
    sc = with_sensors("dry", wheel_speed_rate_hz=50.0)
    m = simulate(sc, service_config=write_config(tmp_path, min_wheel_speed_rate_hz=75.0,
                                                 wheel_speed_rate_hz=50.0))
    assert m.metrics["sensor_path"]["arming_refused"]
    assert set(m.trace["mode"].ravel()) == {"STANDBY"}
    can = simulate(with_sensors("dry", wheel_speed_source="can"),
                   service_config=write_config(tmp_path, min_wheel_speed_rate_hz=75.0))
    assert not can.metrics["sensor_path"]["arming_refused"]
    assert can.metrics["wheel_lock_time_s"] == 0.0 and can.metrics["braking_efficiency"] > 0.9


def test_a_stream_at_the_floor_rate_is_not_refused_for_its_measuring_error() -> None:
    """100 Hz arrivals over 0.4 s with the last one 2 ms late measure 99.5 Hz: not below a
    100 Hz floor; 98 Hz is."""
    cfg = override(CFG, sensors={"min_wheel_speed_rate_hz": 100.0})
    for rate_hz, late_s, refused in ((100.0, 0.002, False), (98.0, 0.0, True)):
        inp = fresh_inputs(cfg)
        inp.wheel_distance_rx_s.extend(NOW_S - late_s - k / rate_hz
                                       for k in reversed(range(1, 41)))
        inp.wheel_distance_rx_s.append(NOW_S)
        checked = InputCheck(cfg, 1.0 / cfg.loop.rate_hz).check(inp, NOW_S)
        assert checked.mavlink_wheel_rate_hz < 100.0
        assert checked.rate_refused is refused


@pytest.mark.parametrize(("age_s", "refused"), [(0.025, True), (0.005, False)])
def test_a_mavlink_wheel_speed_older_than_the_bound_on_arrival_refuses_to_arm(
        age_s: float, refused: bool) -> None:
    """125 Hz (above the rate floor), placed by TIMESYNC: 25 ms old on arrival refuses, 5 ms
    does not; the STATUSTEXT gives the age and the bound."""
    cfg = override(CFG, sensors={"max_wheel_speed_arrival_age_s": 0.007})
    inp = fresh_inputs(cfg)
    wheel_distance_at(inp, 125.0, NOW_S)
    assert inp.wheel_speed is not None
    inp.wheel_speed = Stamped(inp.wheel_speed.value, NOW_S, 10_000, NOW_S - age_s)
    checked = InputCheck(cfg, 1.0 / cfg.loop.rate_hz).check(inp, NOW_S)
    assert not checked.rate_refused
    assert checked.mavlink_wheel_arrival_age_s == pytest.approx(age_s)
    assert checked.age_refused is refused and checked.braking_allowed is not refused
    m, _, said = monitor(max_wheel_speed_arrival_age_s=0.007)
    m.service(NOW_S, checked)
    m.service(NOW_S + 2 * REFUSAL_HOLD_S, checked)
    assert [text for _, text in said] == ([
        "arming refused: wheel speed 25.0 ms old on arrival > 7 ms (MAVLink WHEEL_DISTANCE at "
        "125 Hz; [sensors] max_wheel_speed_arrival_age_s); brakes released, STANDBY"]
        if refused else [])


def test_no_age_refuses_before_timesync_answers_and_the_worst_case_does_once_it_is_silent(
        ) -> None:
    cfg = override(CFG, sensors={"max_wheel_speed_arrival_age_s": 0.007})
    inp = fresh_inputs(cfg)
    wheel_distance_at(inp, 125.0, NOW_S)
    check = InputCheck(cfg, 1.0 / cfg.loop.rate_hz)
    assert not check.check(inp, NOW_S).age_refused        # not placed, an answer may come
    inp.clock_silent = True
    refresh(inp, NOW_S + 0.01)
    checked = check.check(inp, NOW_S + 0.01)
    assert checked.age_refused
    assert checked.mavlink_wheel_arrival_age_s == cfg.timesync.unsynced_age_s


def test_the_simulator_refuses_a_late_path_at_the_shipped_bound() -> None:
    """100 Hz with 20 ms of latency passes the rate floor, not the age bound (25 ms on
    arrival); on time it arms (5 ms)."""
    late = simulate(with_sensors("dry", wheel_speed_rate_hz=100.0, wheel_speed_latency_s=0.02))
    assert late.metrics["sensor_path"]["arming_refused"]
    on_time = simulate(with_sensors("dry", wheel_speed_rate_hz=100.0))
    assert not on_time.metrics["sensor_path"]["arming_refused"]
    assert on_time.metrics["wheel_lock_time_s"] == 0.0


def test_config_errors_name_the_table_and_key(tmp_path: Path) -> None:
    path = write_config(tmp_path)
    with pytest.raises(ConfigError, match=r"\[sensors\] wheel_speed_sources"):
        load_service_config(path, ["sensors.wheel_speed_sources=[\"can\", \"can\"]"])
    with pytest.raises(ConfigError, match=r"\[sensors\] accel_message"):
        load_service_config(path, ["sensors.accel_message=RAW_IMU"])
    text = path.read_text()
    start = text.index("[sensors]")
    end = text.index("[log]")
    (tmp_path / "old.toml").write_text(text[:start] + text[end:])
    assert load_service_config(tmp_path / "old.toml").sensors == SensorsConfig()


def test_the_emulator_refuses_one_stream_and_the_service_reports_it(tmp_path: Path) -> None:
    """The done-when of the issue: an autopilot that refuses WHEEL_DISTANCE's interval."""
    sc = load_scenario(str(Path(__file__).parents[1] / "data" / "golden-short.toml"))
    cfg = override(load_service_config(), loop={"rate_hz": 125.0})
    run = run_landing(sc, cfg, tmp_path, virtual_time=True,
                      refuse_streams=(MESSAGE_IDS["WHEEL_DISTANCE"],))
    refused = [line for _, line in run.events if "stream WHEEL_DISTANCE refused" in line]
    assert len(refused) == 1 and "(DENIED)" in refused[0] and "asked 500 Hz" in refused[0]
    results = {s.name: s.result for s in run.service.streams.streams}
    assert results == {"WHEEL_DISTANCE": mc.CommandResult.DENIED,
                       "GLOBAL_POSITION_INT": mc.CommandResult.ACCEPTED,
                       "HIGHRES_IMU": mc.CommandResult.ACCEPTED,
                       "EXTENDED_SYS_STATE": mc.CommandResult.ACCEPTED}
    assert run.emulator.stopped          # it streams the refused message all the same
    assert cc.FrameKind.STATUS_WHEEL in run.service.validator.kinds


@pytest.mark.parametrize(("asked_hz", "measured_hz"), [(100.0, 40.0), (25.0, 25.0)])
def test_the_emulator_grants_the_lower_of_its_rate_and_the_one_asked(
        tmp_path: Path, asked_hz: float, measured_hz: float) -> None:
    """The autopilot can deliver 40 Hz (a Plane's cap at its default 50 Hz loop): asked 100 it
    grants 40 and the service says the stream is slower than asked; asked 25, it sends 25."""
    sc = load_scenario(str(Path(__file__).parents[1] / "data" / "golden-short.toml"))
    sc = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, sensors=dataclasses.replace(
        sc.plant.sensors, wheel_speed_rate_hz=40.0)))
    cfg = override(load_service_config(), loop={"rate_hz": 125.0},
                   sensors={"wheel_speed_rate_hz": asked_hz, "min_wheel_speed_rate_hz": 0.0,
                            "max_wheel_speed_arrival_age_s": 0.0})
    run = run_landing(sc, cfg, tmp_path, virtual_time=True)
    wheel = run.service.streams.streams[0]
    assert (wheel.name, wheel.result) == ("WHEEL_DISTANCE", mc.CommandResult.ACCEPTED)
    assert wheel.measured_hz == pytest.approx(measured_hz, abs=1.5)
    slow = [line for _, line in run.events if "stream WHEEL_DISTANCE at" in line]
    assert len(slow) == (1 if measured_hz < 0.8 * asked_hz else 0)
    assert run.emulator.stopped

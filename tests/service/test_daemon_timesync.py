"""TIMESYNC in the daemon: the protocol as ArduPilot and PX4 speak it, what is said when no
answer comes or the autopilot reboots, the sample ages it gives, and a landing against the
emulator, whose autopilot clock has a known offset and drift behind a link of known latency:
the recovered offset and the measured ages against that truth."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from plant_emulator.scenario import load_scenario
from protocols import mavlink_codec as mc
from protocols.errors import ConfigError, ProtocolError
from protocols.generated import uavbrake as dialect
from protocols.mcap_log import TOPIC_CLOCK, TOPIC_LOOP, load_schema, read_log
from service.bench import timesync as timesync_bench
from service.config import load_service_config
from service.core.resources import config_file
from service.daemon.inputs import Inputs, MavlinkInputs
from service.daemon.timesync import STARTUP_PERIOD_S, STARTUP_REQUESTS, TimeSyncClient
from service.daemon.validation import InputAges
from tests.service.support import FakeLink
from tests.service.test_daemon_streams import heard

CFG = load_service_config()
NS = 1_000_000_000


def client(**timesync: Any) -> tuple[TimeSyncClient, FakeLink, Inputs, list[tuple[int, str]]]:
    said: list[tuple[int, str]] = []
    link, inputs = FakeLink(), Inputs(2)
    c = TimeSyncClient(dataclasses.replace(CFG.timesync, **timesync), link,  # type: ignore[arg-type]
                       inputs, lambda sev, text, _source: said.append((sev, text)))
    return c, link, inputs, said


def sent_timesyncs(link: FakeLink) -> list[mc.TimeSync]:
    return [p for p in (mc.parse_message(heard(m)) for m in link.sent)
            if isinstance(p, mc.TimeSync)]


def test_requests_go_out_at_the_rate_once_the_autopilot_is_heard() -> None:
    """The first ``STARTUP_REQUESTS`` every ``STARTUP_PERIOD_S`` (a start, a takeover: an
    offset from a short round trip soon), then at the rate."""
    c, link, _, _ = client(rate_hz=5.0)
    c.service(100.0)
    assert link.sent == []                            # nobody heard: nothing asked
    c.heard(heard(mc.build_heartbeat()), 100.0)
    loop_s = 0.01
    for k in range(round(1.2 / loop_s)):              # 1.2 s of 100 Hz loops
        c.service(100.0 + loop_s * k)
    stamps_s = [r.ts1_ns / NS for r in sent_timesyncs(link)]
    fast = STARTUP_REQUESTS
    assert stamps_s[:fast] == pytest.approx([100.0 + STARTUP_PERIOD_S * k for k in range(fast)],
                                            abs=1e-6)
    assert np.diff(stamps_s[fast - 1:]) == pytest.approx(0.2, abs=loop_s)


def test_answers_become_the_clock_estimate_and_the_sample_ages() -> None:
    """The autopilot's clock is ours plus 1234.5 s, behind 4 ms each way: the estimate is the
    offset, and a WHEEL_DISTANCE stamped 25 ms before it arrived is 25 ms old."""
    c, link, inputs, _ = client(rate_hz=10.0)
    c.heard(heard(mc.build_heartbeat()), 50.0)
    for k in range(20):
        now = 50.0 + 0.1 * k
        c.service(now)
        (request,) = sent_timesyncs(link)[-1:]
        stamp_ns = round((now + 0.004 + 1234.5) * NS)
        c.heard(heard(mc.build_timesync(stamp_ns, request.ts1_ns)), now + 0.008)
    c.service(52.0)
    est = inputs.clock
    assert est is not None and c.answers == 20
    assert est.offset_at(52.0) == pytest.approx(1234.5, abs=1e-6)
    assert est.rtt_s == pytest.approx(0.008, abs=1e-6)
    mav = MavlinkInputs(inputs, 2, CFG.model.wheel_radius_m, 1, 191)
    for k, t in enumerate((52.0, 52.02)):
        stamp_us = round((t - 0.025 + 1234.5) * 1e6)
        mav.take(heard(mc.build_wheel_distance(stamp_us, [0.1 * k, 0.1 * k])), t)
    assert inputs.wheel_speed is not None   # the mean speed stands for midway between the two
    assert 52.02 - inputs.wheel_speed.measured_s == pytest.approx(0.025 + 0.01, abs=1e-6)
    ages = InputAges(math.inf, math.inf, 0.01, (0.0, 0.0), (0.01, 0.01),
                     (0.035, math.nan, math.nan))
    wheel_distance_s, ground_speed_s, accel_s = c.sample_ages(ages)
    assert wheel_distance_s == pytest.approx(0.035)
    assert math.isnan(ground_speed_s) and math.isnan(accel_s)         # none received
    offset_us, rtt_us, age_max_s = c.status_fields(52.0, c.sample_ages(ages))
    assert (offset_us, rtt_us) == (round(1234.5e6), 8000)
    assert age_max_s == pytest.approx(0.035)


def test_an_answer_to_someone_else_is_not_taken_and_a_request_is_answered() -> None:
    c, link, inputs, _ = client()
    c.heard(heard(mc.build_heartbeat()), 10.0)
    c.heard(heard(mc.build_timesync(5 * NS, 123)), 10.01)   # ts1 we never sent
    c.service(10.02)
    assert inputs.clock is None and c.answers == 0
    c.heard(heard(mc.build_timesync(0, 777)), 10.5)           # the autopilot asks us
    (answer,) = [t for t in sent_timesyncs(link) if not t.is_request]
    assert answer == mc.TimeSync(round(10.5 * NS), 777)


def test_silence_is_said_once_and_the_worst_case_age_taken() -> None:
    c, _, _, said = client(answer_timeout_s=2.0, unsynced_age_s=0.06)
    c.heard(heard(mc.build_heartbeat()), 0.0)
    for k in range(40):
        c.service(0.1 * k)
    assert [text for _, text in said] == [
        "no TIMESYNC answer in 2 s: sample ages taken as 60 ms ([timesync] unsynced_age_s)"]
    ages = InputAges(0.05, math.inf, 0.01, (0.0, 0.0), (0.01, 0.01))
    assert c.sample_ages(ages)[:2] == (0.06, 0.06)           # received, not placed
    assert math.isnan(c.sample_ages(ages)[2])                 # never received
    assert c.status_fields(4.0, c.sample_ages(ages))[:2] == (0, 0)


def test_a_reboot_of_the_autopilot_is_said_and_the_filter_starts_again() -> None:
    c, link, inputs, said = client(rate_hz=10.0)
    c.heard(heard(mc.build_heartbeat()), 0.0)
    for k in range(30):
        now = 0.1 * k
        c.service(now)
        boot_s = 500.0 if k < 20 else -2.0 + 0.0                # rebooted at k = 20
        (request,) = sent_timesyncs(link)[-1:]
        c.heard(heard(mc.build_timesync(round((now + 0.002 + boot_s + 3.0) * NS),
                                        request.ts1_ns)), now + 0.004)
    c.service(3.0)
    assert c.sync.restarts == 1
    assert "autopilot clock jumped (a reboot?): TIMESYNC starts again" in [t for _, t in said]
    assert inputs.clock is not None
    assert inputs.clock.offset_at(3.0) == pytest.approx(1.0, abs=1e-6)


def test_a_negative_timesync_stamp_is_implausible() -> None:
    c, _, _, _ = client()
    with pytest.raises(ProtocolError, match="negative"):
        c.heard(heard(dialect.MAVLink_timesync_message(-1, 5)), 0.0)


def test_the_link_latency_is_part_of_each_mavlink_streams_latency(tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(f'extends = "{config_file("sensor_paths")}/dry-mavlink-50hz.toml"\n'
                        'name = "short"\n[sensors]\nlink_latency_s = 0.03\n')
    with pytest.raises(ConfigError, match=re.escape("accel_latency_s, wheel_speed_latency_s "
                                                    "below link_latency_s = 0.03")):
        load_scenario(str(scenario))
    scenario.write_text(f'extends = "{config_file("scenarios")}/dry.toml"\nname = "drift"\n'
                        '[sensors]\nautopilot_clock_drift_ppm = nan\n')
    with pytest.raises(ConfigError, match="autopilot_clock_drift_ppm"):
        load_scenario(str(scenario))


def test_a_landing_recovers_the_emulated_autopilots_clock(tmp_path: Path) -> None:
    """Lockstep, against the emulator (``dry-mavlink-50hz-link``: the autopilot's clock
    1234.567 s ahead and 80 ppm fast, a 5 ms link with 1 ms of jitter a leg): the offset within
    1 ms of the truth and within its bound, each wheel-speed sample's measured age on arrival
    the configured 20 ms plus half the period (10 ms: the speed stands for the instant midway
    between its two WHEEL_DISTANCE) within 1 ms plus the jitter (the link's 1 ms a leg; the
    stream has none of its own), and a clock record a second that the schema accepts."""
    got = timesync_bench.measure(tmp_path / "logs", virtual_time=True)
    assert abs(got["offset_error_s"]) < 1e-3
    assert abs(got["offset_error_s"]) <= got["bound_s"]
    assert got["rtt_s"] >= 2 * 0.005 and got["answers"] >= 40
    ages = got["age_error_s"]
    assert ages["samples"] > 300
    assert ages["min"] > -2e-3 and ages["max"] < 2e-3, ages
    (log,) = (tmp_path / "logs").glob("*.mcap")
    msgs, loss = read_log(log)
    assert loss.complete
    clock = [m.data for m in msgs[TOPIC_CLOCK]]
    assert len(clock) >= 10 and clock[-1]["synced"]
    schema = load_schema(TOPIC_CLOCK)
    for record in clock:
        jsonschema.validate(record, schema)
    assert any(m.data["aircraft"]["clock_synced"] for m in msgs[TOPIC_LOOP])

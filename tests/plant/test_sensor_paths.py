"""The sensor paths of the scenario's ``[sensors]``: each stream's rate, latency and jitter, the
wheel speed from CAN, the rates the service asks for, and the keys' errors."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from plant_emulator.params import SensorParams
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import Sensors, effective_rate_hz
from plant_emulator.sim import simulate
from protocols.errors import ConfigError
from protocols.mcap_log import TOPIC_LOOP, encode_record, load_schema

TICK_HZ = 500.0


def sensors_of(name: str = "dry", **keys: Any) -> tuple[SensorParams, Any]:
    sc = load_scenario(name)
    params = dataclasses.replace(sc.plant.sensors, **keys)
    return params, dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, sensors=params))


def run_ticks(params: SensorParams, scenario: Any, ticks: int, **kwargs: Any) -> list[Any]:
    plant = Plant(scenario.plant)
    sensors = Sensors(params, plant, seed=3, tick_rate_hz=TICK_HZ, **kwargs)
    dt = 1.0 / scenario.plant.plant_rate_hz
    frames = []
    for _ in range(ticks):
        frames.append(sensors.sample(plant))
        for _ in range(4):
            plant.step([5.0, 5.0], dt)
    return frames


def test_wheel_distance_at_its_rate_latency_and_jitter_in_order() -> None:
    params, sc = sensors_of(wheel_speed_rate_hz=50.0, wheel_speed_latency_s=0.02,
                            wheel_speed_jitter_s=0.006)
    frames = run_ticks(params, sc, 1000)
    arrivals = [(f.t_s, s) for f in frames for s in f.wheel_samples]
    measured = [s.measured_at_s for _, s in arrivals]
    assert measured == sorted(measured)
    assert len(arrivals) == pytest.approx(2.0 * 50.0, abs=2)
    delays = [t - s.measured_at_s for t, s in arrivals]
    assert min(delays) >= 0.02 - 1e-9 and max(delays) <= 0.02 + 0.006 + 0.002 + 1e-9
    assert max(delays) - min(delays) > 0.003        # the jitter is there
    for (_, a), (t1, b) in itertools.pairwise(arrivals):
        i = next(k for k, f in enumerate(frames) if f.t_s == t1)
        expected = (b.counts[0] - a.counts[0]) * 2 * math.pi / params.encoder_counts_per_rev \
            / (b.measured_at_s - a.measured_at_s)
        assert frames[i].wheel_speed_radps[0] == pytest.approx(expected)
        assert 0.0 <= frames[i].wheel_speed_age_s < 1 / TICK_HZ   # arrived since the last tick


def test_acceleration_and_ema_status_latency() -> None:
    params, sc = sensors_of(accel_rate_hz=100.0, accel_latency_s=0.01, ema_status_latency_s=0.004,
                            current_noise_a=0.0, accel_noise_mps2=0.0)
    frames = run_ticks(params, sc, 200)
    new = [f for f in frames if f.accel_measured_at_s is not None]
    assert len(new) == pytest.approx(200 / 5, abs=2)
    assert all(f.t_s - f.accel_measured_at_s == pytest.approx(0.01) for f in new)
    assert [math.isnan(f.motor_current_a[0]) for f in frames[:3]] == [True, True, False]
    assert all(f.ema_new for f in frames[2:]) and frames[2].ema_age_s == 0.0


def test_the_wheel_speed_from_can_is_the_boards_tick_to_tick_and_lands_as_the_default() -> None:
    params, sc = sensors_of(wheel_speed_source="can")
    frames = run_ticks(params, sc, 50)
    assert all(f.wheel_samples == () for f in frames)
    assert all(f.ema_wheel_speed_radps == f.wheel_speed_radps for f in frames)
    default = simulate(load_scenario("light")).metrics
    can = simulate(sensors_of("light", wheel_speed_source="can")[1]).metrics
    assert can["stopping_distance_m"] == default["stopping_distance_m"]
    assert can["sensor_path"]["wheel_speed_source"] == "can"


def test_the_rate_is_the_lower_of_the_scenarios_and_the_one_asked() -> None:
    assert effective_rate_hz(50.0, 500.0) == 50.0 and effective_rate_hz(None, 25.0) == 25.0
    assert effective_rate_hz(40.0, None) == 40.0 and effective_rate_hz(None, None) is None
    params, sc = sensors_of(wheel_speed_rate_hz=100.0)
    plant = Plant(sc.plant)
    sensors = Sensors(params, plant, 0, {"wheel_speed": 40.0}, TICK_HZ)
    assert sensors.rate_hz("wheel_speed") == 40.0
    assert sensors.set_requested_rate("wheel_speed", 1000.0) == 100.0
    assert sensors.set_requested_rate("accel", 500.0) is None      # every tick
    assert sensors.set_requested_rate("ground_speed", 5.0) == 5.0
    with pytest.raises(ValueError, match="ema_status"):
        sensors.set_requested_rate("ema_status", 5.0)


@pytest.mark.parametrize(("keys", "fragment"), [
    ('wheel_speed_source = "serial"', "wheel_speed_source = 'serial' must be one of"),
    ('wheel_speed_source = "can"\nwheel_speed_rate_hz = 50.0',
     'wheel_speed_rate_hz with wheel_speed_source = "can"'),
    ("wheel_speed_rate_hz = 0.0", "wheel_speed_rate_hz = 0.0 must be finite and > 0"),
    ("accel_latency_s = -0.01", "accel_latency_s = -0.01 must be finite and >= 0"),
    ("ema_status_rate_hz = 100.0", "unknown key(s) ['ema_status_rate_hz']"),
])
def test_bad_sensor_keys_give_clear_errors(tmp_path: Path, keys: str, fragment: str) -> None:
    common = (Path(__file__).resolve().parents[2] / "configs/scenarios/_common.toml").read_text()
    (tmp_path / "_common.toml").write_text(common.replace("[sensors]\n", f"[sensors]\n{keys}\n"))
    (tmp_path / "s.toml").write_text('extends = "_common.toml"\n')
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path / "s.toml")
    assert fragment in str(info.value) and "[sensors]" in str(info.value)


def test_a_sensor_path_landing_logs_each_wheels_source_to_the_schema() -> None:
    records: list[dict[str, Any]] = []
    _, sc = sensors_of("light", wheel_speed_rate_hz=100.0, wheel_speed_latency_s=0.01)
    m = simulate(sc, loop_sink=records.append).metrics
    validator = jsonschema.Draft202012Validator(load_schema(TOPIC_LOOP))
    for r in records[::200]:
        validator.validate(json.loads(encode_record(r)))
    sources = {w["wheel_speed_source"] for r in records if r["t_s"] >= 0.01 - 1e-9
               for w in r["wheels"]}
    assert sources == {"mavlink"}
    assert records[0]["wheels"][0]["wheel_speed_source"] is None  # the first is 10 ms away
    ages = [r["wheels"][0]["wheel_speed_age_s"] for r in records if r["t_s"] >= 0.01 - 1e-9]
    assert max(ages) == pytest.approx(0.01 - 0.002, abs=1e-6)  # held one period less a tick
    assert m["sensor_path"]["wheel_speed_rate_hz"] == 100.0
    assert m["sensor_path"]["wheel_speed_latency_s"] == 0.01

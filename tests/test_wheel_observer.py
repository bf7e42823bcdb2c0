"""The wheel-speed observer (``service.core.wheel_observer``) against the plant's truth: a wheel
braked open loop into a near-lock and out, its speed sampled at 50 Hz and 20 ms late, the
observer's estimate now against the plant's wheel now; and in the pipeline, what it changes
and what it does not."""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import pytest

from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sim import nominal_model, simulate
from service.config import load_service_config, override
from service.core.controllers.estimator import log_spaced
from service.core.wheel_observer import ObserverBank, ObserverGains, WheelObserver, shape_laws

GAINS = ObserverGains(wheel_speed_noise_radps=0.3, scale_walk_per_sqrt_s=1.0, history_s=0.2)
DT_S = 0.002
RATE_HZ = 50.0
LATENCY_S = 0.02


def _open_loop(surface: str, observe: object) -> tuple[list[float], list[float]]:
    """``surface``'s plant, braked by a current ramp for 0.6 s then released, at 500 Hz; every
    20 ms a sample of wheel 0 that arrives 20 ms later. ``observe(dt, force, speed, sample,
    age)`` returns the estimate now. Returns its errors and those of the last sample held, each
    against the plant's wheel now [rad/s], over the loops while the wheel turns."""
    params = load_scenario(surface).plant
    plant = Plant(params)
    sub = round(params.plant_rate_hz * DT_S)
    queue: deque[tuple[float, float, float]] = deque()   # (arrival, measured, value)
    held = math.nan
    errors, held_errors = [], []
    t = 0.0
    next_sample = 0.0
    for k in range(600):
        t = k * DT_S
        if t >= next_sample - 1e-9:
            queue.append((t + LATENCY_S, t, plant.wheel_speed_radps[0]))
            next_sample += 1.0 / RATE_HZ
        sample, age = math.nan, 0.0
        while queue and queue[0][0] <= t + 1e-9:
            _, measured, sample = queue.popleft()
            age = t - measured
            held = sample
        estimate = observe(DT_S, plant.clamp_force_n[0], plant.speed_mps,  # type: ignore[operator]
                           sample, age)
        if plant.wheel_speed_radps[0] > 0.0 and not math.isnan(held) and t > 0.1:
            errors.append(estimate - plant.wheel_speed_radps[0])
            held_errors.append(held - plant.wheel_speed_radps[0])
        current = 30.0 * min(1.0, t / 0.5) if t < 0.6 else -1.0
        cmd = [plant.release_current_a(w) if current < 0 else current
               for w in range(plant.n_wheels)]
        for _ in range(sub):
            plant.step(cmd, 1.0 / params.plant_rate_hz)
    return errors, held_errors


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


@pytest.mark.parametrize("surface", ["dry", "wet", "snow"])
def test_with_the_true_law_the_observer_sees_the_wheel_now(surface: str) -> None:
    """The true friction law: the estimate now is a tenth as far off as the last sample."""
    params = load_scenario(surface).plant
    plant_for_law = Plant(params)
    law = plant_for_law.friction_law(0)
    load_n = plant_for_law.load_per_wheel_n
    observer = WheelObserver(nominal_model(params), GAINS)

    def observe(dt: float, force: float, speed: float, sample: float, age: float) -> float:
        return observer.step(dt, force, speed, lambda s, v: law.mu_and_slope(s, v)[0] * load_n,
                             sample, age)

    errors, held = _open_loop(surface, observe)
    assert _rms(errors) < 0.1 * _rms(held), (_rms(errors), _rms(held))
    assert observer.sigma_radps >= 0.0


@pytest.mark.parametrize("surface", ["dry", "wet", "snow"])
def test_the_bank_of_shapes_sees_the_wheel_far_better_than_the_last_sample(
        surface: str) -> None:
    """No law known: the bank of shapes, each scaled by the samples, is a third as far off as
    the last sample, or better."""
    params = load_scenario(surface).plant
    model = nominal_model(params)
    bank = ObserverBank(model, GAINS, shape_laws(model, log_spaced(2.5, 330.0, 10), 0.4,
                                                 (0.0, 0.03)))
    errors, held = _open_loop(surface, bank.step)
    assert _rms(errors) < 0.35 * _rms(held), (_rms(errors), _rms(held))


def test_a_sample_corrects_the_estimate_at_its_instant() -> None:
    """A free-rolling wheel (no brake, no slip) at 100 rad/s, then a sample 20 ms old saying
    it was at 90 rad/s: the estimate moves towards 90, not by the full step (the sample is one
    of many), and the history is re-run from the sample's instant."""
    model = nominal_model(load_scenario("dry").plant)
    observer = WheelObserver(model, GAINS)
    flat = [lambda s, v: 0.0]
    for _ in range(20):
        observer.step(DT_S, 0.0, 30.0, flat[0], 100.0, 0.0)
    before = observer.omega_radps
    after = observer.step(DT_S, 0.0, 30.0, flat[0], 90.0, 0.02)
    assert before == pytest.approx(100.0, abs=0.1)   # the axle friction only
    assert 90.0 < after < before
    assert observer.innovation_radps == pytest.approx(-10.0, abs=0.1)


def _landing(name: str, source: str, observer: bool, rate_hz: float | None = None,
             latency_s: float = 0.0, jitter_s: float = 0.0) -> dict:
    scenario = load_scenario(name)
    keys: dict = {"wheel_speed_source": source}
    if source == "mavlink":
        keys.update(wheel_speed_rate_hz=rate_hz, wheel_speed_latency_s=latency_s,
                    wheel_speed_jitter_s=jitter_s)
    sensors = dataclasses.replace(scenario.plant.sensors, **keys)
    scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant,
                                                                       sensors=sensors))
    settings = ["sensors.min_wheel_speed_rate_hz=0", "sensors.max_wheel_speed_arrival_age_s=0"]
    if rate_hz is not None:
        settings.append(f"sensors.wheel_speed_rate_hz={rate_hz}")
    cfg = load_service_config(settings=settings)
    cfg = override(cfg, pipeline={"wheel_speed_observer": observer})
    return simulate(scenario, cfg.controller.name, scenario.slip_reference,
                    service_config=cfg, record_state=False).metrics


def test_on_time_can_the_observer_changes_nothing() -> None:
    """The CAN wheel speed at the control rate, on time: the observer stands aside, and the
    landing is the same to the last digit."""
    off, on = _landing("dry", "can", False), _landing("dry", "can", True)
    assert on["braking_efficiency"] == off["braking_efficiency"]
    assert on["stopping_distance_m"] == off["stopping_distance_m"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["dry", "wet"])
def test_at_50_hz_and_20_ms_the_observer_brakes_without_a_lock(name: str) -> None:
    """MAVLink at 50 Hz, 20 ms late and 0..5 ms of jitter: without the observer the wheel
    locks; with it, no lock and within 0.03 of the CAN path (lockstep)."""
    can = _landing(name, "can", False)["braking_efficiency"]
    late = dict(rate_hz=50.0, latency_s=0.02, jitter_s=0.005)
    without = _landing(name, "mavlink", False, **late)
    with_observer = _landing(name, "mavlink", True, **late)
    assert without["wheel_lock_time_s"] > 0.1
    assert with_observer["wheel_lock_time_s"] == 0.0
    assert with_observer["braking_efficiency"] >= can - 0.03


def test_the_log_holds_the_estimate_beside_the_sample_and_it_is_nearer_the_truth() -> None:
    """A lockstep landing on `dry` at 50 Hz, 20 ms: every record while the observer is in
    use has its estimate beside the sample, the records validate against the schema, and
    against the plant's wheel the estimate is nearer than the sample, by a factor of 2 (2.3
    when this was written: 0.45 m/s RMS at the tyre against 1.04)."""
    import jsonschema

    from protocols.mcap_log import TOPIC_LOOP, load_schema

    scenario = load_scenario("dry")
    sensors = dataclasses.replace(scenario.plant.sensors, wheel_speed_source="mavlink",
                                  wheel_speed_rate_hz=50.0, wheel_speed_latency_s=0.02)
    scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant,
                                                                       sensors=sensors))
    cfg = override(load_service_config(settings=["sensors.min_wheel_speed_rate_hz=0",
                                                 "sensors.max_wheel_speed_arrival_age_s=0",
                                                 "sensors.wheel_speed_rate_hz=50"]),
                   pipeline={"wheel_speed_observer": True})
    records: list[dict] = []
    simulate(scenario, cfg.controller.name, scenario.slip_reference, service_config=cfg,
             record_state=False, loop_sink=records.append)
    schema = load_schema(TOPIC_LOOP)
    radius = scenario.plant.wheel.radius_m
    sample_err, observer_err = [], []
    for r in records[::25]:
        jsonschema.validate(r, schema)
    for r in records:
        wheel, truth = r["wheels"][0], r["truth"]
        if "observer_wheel_speed_radps" not in wheel or truth["speed_mps"] < 6.0:
            continue
        true_mps = truth["speed_mps"] * (1.0 - truth["wheels"][0]["slip"])
        sample_err.append(radius * wheel["wheel_speed_radps"] - true_mps)
        observer_err.append(radius * wheel["observer_wheel_speed_radps"] - true_mps)
    assert len(observer_err) > 1000
    assert _rms(observer_err) < _rms(sample_err) / 2.0, (_rms(observer_err), _rms(sample_err))


def test_bad_observer_settings_are_clear_config_errors() -> None:
    from protocols.errors import ConfigError

    for setting, match in (("pipeline.observer_c2_count=1", "observer_c2_count >= 2"),
                           ("pipeline.observer_c2_max=1.0", "observer_c2_max > observer_c2_min"),
                           ("pipeline.observer_noise_radps=0", "observer_noise_radps")):
        with pytest.raises(ConfigError, match=match):
            load_service_config(settings=[setting])

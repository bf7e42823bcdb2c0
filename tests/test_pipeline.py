from __future__ import annotations

import random
import tomllib

import pytest

from plant_emulator.scenario import available, load_scenario
from plant_emulator.sim import nominal_model, simulate
from service.config import DEFAULT_CONFIG
from service.core import controllers
from service.core.controllers.base import SlipReference, WheelCommand, WheelInput
from service.core.modes import Mode
from service.core.pipeline import (
    BrakePipeline,
    PipelineConfig,
    ReferenceSpeedEstimator,
    WheelSensors,
)


def test_reference_speed_survives_slow_late_ground_speed() -> None:
    """Constant 8 m/s^2 deceleration; ground speed at 5 Hz, 300 ms late, noisy."""
    rng = random.Random(2)
    est = ReferenceSpeedEstimator(gain=0.3, history_s=1.0)
    dt, decel, v0 = 0.002, 8.0, 60.0
    pending = []
    worst = 0.0
    for k in range(1, 3000):  # 6 s
        t = k * dt
        truth = v0 - decel * t
        if k % 100 == 0:
            pending.append((t, truth + rng.gauss(0, 0.1)))
        sample = None
        if pending and t - pending[0][0] >= 0.3 - 1e-9:
            measured_at, value = pending.pop(0)
            sample = (value, t - measured_at)
        v = est.step(-decel + rng.gauss(0, 0.05), dt, *(sample or (None, 0.0)))
        if t > 1.0:
            worst = max(worst, abs(v - truth))
    assert worst < 0.5


def test_touchdown_protection_waits_for_spin_up() -> None:
    r = simulate(load_scenario("touchdown"), "pid", SlipReference("fixed", 0.1))
    modes = [m[0] for m in r.trace["mode"]]
    first_brake = modes.index(Mode.BRAKING)
    assert Mode.SPIN_UP in modes[:first_brake]
    assert max(r.trace["clamp_force_n"][:first_brake, 0]) == 0.0
    assert r.metrics["wheel_lock_time_s"] == 0.0


def test_modes_run_standby_to_low_speed() -> None:
    r = simulate(load_scenario("dry"), "pid", SlipReference("fixed", 0.1))
    seen = []
    for m in r.trace["mode"][:, 0]:
        if not seen or seen[-1] != m:
            seen.append(m)
    assert seen in ([Mode.STANDBY, Mode.SPIN_UP, Mode.BRAKING, Mode.LOW_SPEED],
                    [Mode.STANDBY, Mode.BRAKING, Mode.LOW_SPEED])
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    low = r.trace["mode"][:, 0] == Mode.LOW_SPEED
    assert r.trace["v_ref_mps"][low].max() < cfg.cutoff_speed_mps


ESTIMATING = {"adaptive-optimal", "gradient-adaptive", "critic-actor"}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", available())
@pytest.mark.parametrize("controller", controllers.names())
def test_efficiency_never_exceeds_one(scenario: str, controller: str) -> None:
    """Every registered controller on every scenario: the oracle is never beaten."""
    sc = load_scenario(scenario)
    ref = sc.slip_reference if controller in ESTIMATING else SlipReference("fixed", 0.1)
    m = simulate(sc, controller, ref).metrics
    assert m["stopped"]
    assert 0.0 < m["braking_efficiency"] <= 1.0


class _CountingController:
    """A stand-in controller: counts steps and restarts, commands 10 A."""

    def __init__(self) -> None:
        self.gains = None
        self.steps = 0
        self.restarts = 0
        self.resumes: list[tuple[float, float]] = []

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        self.steps += 1
        return WheelCommand(10.0, 0.1)

    def state(self) -> dict[str, float]:
        return {}

    def restart(self) -> None:
        self.restarts += 1

    def resume(self, slip: float, gap_s: float) -> None:
        self.resumes.append((slip, gap_s))


def test_a_release_longer_than_the_threshold_restarts_the_controller() -> None:
    """Out of BRAKING for 0.05 s (a dropout: the pads are still closed): the loop state is
    kept. For 0.2 s, above ``restart_after_release_s`` (0.1 s): the controller restarts."""
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    counting = _CountingController()
    pipe = BrakePipeline(model, cfg, lambda: counting, 1)
    dt = 0.002
    rolling = [WheelSensors(50.0 / model.wheel_radius_m * 0.95, 0.0, 0.0, 0.0)]

    def run(seconds: float, ok: bool) -> str:
        mode = ""
        for _ in range(round(seconds / dt)):
            (out,) = pipe.step(rolling, 0.0, dt, True, 50.0, 0.0, [ok])
            mode = out.mode
        return mode

    assert run(0.5, True) == Mode.BRAKING and counting.restarts == 0
    assert run(0.05, False) == Mode.FAULT
    assert run(0.1, True) == Mode.BRAKING and counting.restarts == 0
    assert run(0.2, False) == Mode.FAULT
    assert run(0.1, True) == Mode.BRAKING and counting.restarts == 1
    assert counting.steps > 0


def test_a_gap_in_the_loop_advances_the_reference_and_resumes_a_braking_controller() -> None:
    """After a loop ``gap_s`` late the reference speed has integrated the deceleration over
    the gap too (over one period it was 0.4 m/s fast after a 50 ms stall at 6 m/s), and the
    braking wheel's controller is told, once, with the slip measured then."""
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    counting = _CountingController()
    pipe = BrakePipeline(model, cfg, lambda: counting, 1)
    dt, decel = 0.002, 8.0
    rolling = [WheelSensors(40.0 / model.wheel_radius_m * 0.9, 0.0, 0.0, 0.0)]
    (out,) = pipe.step(rolling, -decel, dt, True, 40.0, 0.0)
    for _ in range(200):
        (out,) = pipe.step(rolling, -decel, dt, True)
    assert out.mode == Mode.BRAKING and counting.resumes == []
    before = pipe.reference.speed_mps
    assert before is not None
    (out,) = pipe.step(rolling, -decel, dt, True, gap_s=0.05)
    assert pipe.reference.speed_mps == pytest.approx(before - decel * (dt + 0.05))
    assert counting.resumes == [(pytest.approx(out.slip), 0.05)]
    pipe.step(rolling, -decel, dt, True)
    assert len(counting.resumes) == 1


def test_rearm_starts_a_new_landing_as_built() -> None:
    """After a landing, ``rearm`` gives fresh controllers and no reference speed: the next
    landing's first ground-speed sample is taken as it is, not blended into the last stop."""
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    made: list[_CountingController] = []

    def make() -> _CountingController:
        made.append(_CountingController())
        return made[-1]

    pipe = BrakePipeline(model, cfg, make, 2)
    rolling = [WheelSensors(50.0 / model.wheel_radius_m * 0.95, 0.0, 0.0, 0.0)] * 2
    for _ in range(100):
        pipe.step(rolling, 0.0, 0.002, True, 50.0, 0.0)
    first = list(pipe.controllers)
    assert all(c.steps > 0 for c in first) and pipe.reference.speed_mps == pytest.approx(50.0)
    pipe.rearm()
    assert pipe.reference.speed_mps is None
    assert pipe.modes == [Mode.STANDBY, Mode.STANDBY]
    assert not set(map(id, pipe.controllers)) & set(map(id, first)) and len(made) == 4
    (out, _) = pipe.step(rolling, 0.0, 0.002, False, 70.0, 0.0)
    assert out.mode == Mode.STANDBY and pipe.reference.speed_mps == pytest.approx(70.0)

class _TrackingController:
    """Returns a fixed current and slip reference; counts its steps."""

    gains: object = None

    def __init__(self, slip_reference: float) -> None:
        self.slip_reference = slip_reference
        self.steps = 0

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        self.steps += 1
        return WheelCommand(5.0, self.slip_reference)

    def state(self) -> dict[str, float]:
        return {}

    def restart(self) -> None:
        pass


@pytest.mark.parametrize(("tracked", "threshold"), [(0.1, 0.35), (0.25, 0.5), (0.44, 0.7)])
def test_locked_wheel_protection_follows_the_tracked_slip(tracked: float,
                                                          threshold: float) -> None:
    """Release above 2 x the slip the controller tracks, within [0.35, 0.7]; 0.35 before it
    has tracked any. A wheel braked at a 0.44 peak is not released at 0.45 (a constant 0.35
    would), one past the threshold is, and the controller is not stepped then."""
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    ctrl = _TrackingController(tracked)
    pipe = BrakePipeline(model, cfg, lambda: ctrl, 1)  # type: ignore[arg-type, return-value]
    assert pipe.lock_threshold(0) == cfg.lock_protection_slip

    def step(slip_now: float) -> str:
        omega = 50.0 * (1.0 - slip_now) / model.wheel_radius_m
        out = pipe.step([WheelSensors(omega, 0.0, 1000.0, 0.0)], 0.0, 0.002, True, 50.0)
        return "release" if out[0].command.current_a < 0.0 else "brake"

    assert step(0.0) == "brake"                         # spun up: BRAKING, tracked once
    assert pipe.lock_threshold(0) == pytest.approx(threshold)
    assert step(threshold - 0.01) == "brake"
    steps = ctrl.steps
    assert step(threshold + 0.01) == "release"
    assert ctrl.steps == steps


def _free_roll(pipe: BrakePipeline, radius_true_m: float, seconds: float,
               brake_allowed: bool = False, v_mps: float = 50.0) -> None:
    """Wheel 0 rolling free on a radius of ``radius_true_m``, its encoder quantised as the
    plant's (4096 counts a revolution, read every 2 ms), ground speed at 10 Hz."""
    rng = random.Random(4)
    counts = 0.0
    for k in range(round(seconds / 0.002)):
        revs = v_mps * 0.002 / (2.0 * 3.141592653589793 * radius_true_m) * 4096.0
        counts_before = int(counts)
        counts += revs
        omega = (int(counts) - counts_before) / 4096.0 * 2.0 * 3.141592653589793 / 0.002
        gs = v_mps + rng.gauss(0.0, 0.05) if k % 50 == 0 else None
        pipe.step([WheelSensors(omega, 0.0, 0.0, 0.0)], 0.0, 0.002, brake_allowed, gs)


@pytest.mark.parametrize("factor", [0.97, 1.0, 1.03])
def test_the_rolling_radius_is_calibrated_against_the_true_one(factor: float) -> None:
    """The plant's tyre is ``factor`` x the nominal radius: 0.2 s of free rolling before the
    brake onset gives that factor to 0.1 % (the encoder's quantisation averaged), and the
    slip the pipeline measures is then the true rolling radius's."""
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    pipe = BrakePipeline(model, cfg, lambda: _TrackingController(0.1), 1)  # type: ignore[arg-type, return-value]
    _free_roll(pipe, factor * model.wheel_radius_m, cfg.radius_calibration_s / 2)
    assert pipe.radius_ratio == [1.0]                  # not yet: too little free rolling
    _free_roll(pipe, factor * model.wheel_radius_m, cfg.radius_calibration_s)
    assert pipe.radius_ratio[0] == pytest.approx(factor, abs=1e-3)
    omega = 50.0 * (1.0 - 0.1) / (factor * model.wheel_radius_m)
    out = pipe.step([WheelSensors(omega, 0.0, 0.0, 0.0)], 0.0, 0.002, True)
    assert out[0].slip == pytest.approx(0.1, abs=2e-3)


def test_no_radius_calibration_while_braking_or_beyond_the_bound_or_without_the_key() -> None:
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)

    def ratio(config: PipelineConfig, factor: float, brake_allowed: bool) -> float:
        pipe = BrakePipeline(model, config, lambda: _TrackingController(0.1), 1)  # type: ignore[arg-type, return-value]
        _free_roll(pipe, factor * model.wheel_radius_m, 1.0, brake_allowed)
        return pipe.radius_ratio[0]

    assert ratio(cfg, 1.03, brake_allowed=True) == 1.0            # only in STANDBY
    assert ratio(cfg, 1.0 + 1.2 * cfg.radius_error_max, False) == 1.0  # a fault, not a tyre
    without = {k: v for k, v in tomllib.loads(DEFAULT_CONFIG.read_text())["pipeline"].items()
               if not k.startswith("radius_")}
    assert ratio(PipelineConfig.from_table(without, DEFAULT_CONFIG), 1.03, False) == 1.0


def test_a_pipeline_table_without_the_later_keys_keeps_the_fixed_lock_protection() -> None:
    table = {k: v for k, v in tomllib.loads(DEFAULT_CONFIG.read_text())["pipeline"].items()
             if k not in ("lock_protection_ratio", "lock_protection_slip_max",
                          "radius_calibration_s", "radius_error_max")}
    cfg = PipelineConfig.from_table(table, DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    pipe = BrakePipeline(model, cfg, lambda: _TrackingController(0.3), 1)  # type: ignore[arg-type, return-value]
    omega = 50.0 / model.wheel_radius_m
    pipe.step([WheelSensors(omega, 0.0, 1000.0, 0.0)], 0.0, 0.002, True, 50.0)
    assert pipe.lock_threshold(0) == cfg.lock_protection_slip == 0.35


def test_a_nan_wheel_speed_does_not_spoil_the_radius_calibration() -> None:
    """A NaN sample while rolling free (a reading the lockstep pipeline gets without
    ``wheel_ok``) is not a free-rolling sample: the calibration still comes out."""
    cfg = PipelineConfig.load(DEFAULT_CONFIG)
    model = nominal_model(load_scenario("dry").plant)
    pipe = BrakePipeline(model, cfg, lambda: _TrackingController(0.1), 1)  # type: ignore[arg-type, return-value]
    pipe.step([WheelSensors(50.0 / model.wheel_radius_m, 0.0, 0.0, 0.0)], 0.0, 0.002, False, 50.0)
    pipe.step([WheelSensors(float("nan"), 0.0, 0.0, 0.0)], 0.0, 0.002, False)
    _free_roll(pipe, 1.03 * model.wheel_radius_m, cfg.radius_calibration_s * 1.5)
    assert pipe.radius_ratio[0] == pytest.approx(1.03, abs=2e-3)

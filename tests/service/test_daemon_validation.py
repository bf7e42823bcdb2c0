"""InputCheck alone: the checks that put a wheel in FAULT, on hand-made inputs and times."""

from __future__ import annotations

import math

import pytest

from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from service.config import ServiceConfig, load_service_config
from service.core.controllers.base import WheelCommand
from service.core.modes import Mode
from service.core.pipeline import WheelOutput, WheelSensors
from service.daemon.inputs import Inputs, age_s
from service.daemon.validation import (
    FROZEN_GROUND_SPEED_SAMPLES,
    MAX_CLAMP_FORCE_MARGIN,
    MAX_WHEEL_SPEED_RADPS,
    STUCK_WHEEL_S,
    InputCheck,
)

F = mc.BrakeFault
CFG = load_service_config()
PERIOD_S = 1.0 / CFG.loop.rate_hz
NOW_S = 100.0
STATUS = cc.EmaStatus(motor_current_a=5.0, clamp_force_n=20_000.0, motor_speed_radps=-3.0,
                      temperature_degc=40.0)


def fresh_inputs(cfg: ServiceConfig = CFG, now_s: float = NOW_S, omega_radps: float = 190.0,
                 status: cc.EmaStatus = STATUS) -> Inputs:
    """Every input received just now: on the ground, armed, braking demanded."""
    inp = Inputs(cfg.model.braked_wheels)
    inp.wheel_speed = inp.stamp((omega_radps,) * cfg.model.braked_wheels, now_s)
    inp.ema = [inp.stamp(status, now_s) for _ in range(cfg.model.braked_wheels)]
    inp.sender_clock = (50.0, now_s)  # the autopilot's clock reads 50 s now
    inp.ground_speed = inp.stamp((57.0, 50.0 - 0.1), now_s)  # measured 0.1 s ago
    inp.accel = inp.stamp(-3.0, now_s)
    inp.landed = inp.stamp(True, now_s)
    inp.brake = inp.stamp((0.8, True), now_s)
    return inp


def refresh(inp: Inputs, now_s: float) -> None:
    """Wheel speed, EMA statuses, accel, landed state and brake demand received again now."""
    for name in ("wheel_speed", "accel", "landed", "brake"):
        setattr(inp, name, inp.stamp(getattr(inp, name).value, now_s))
    inp.ema = [inp.stamp(e.value, now_s) for e in inp.ema]


def test_fresh_plausible_inputs_are_usable_and_report_no_fault() -> None:
    checked = InputCheck(CFG, PERIOD_S).check(fresh_inputs(), NOW_S)
    assert checked.faults == 0
    assert checked.usable == (True, True)
    assert checked.braking_allowed
    # The MAVLink wheel speed, never placed by TIMESYNC here: [timesync] unsynced_age_s old.
    assert checked.sensors == (WheelSensors(190.0, 5.0, 20_000.0, -3.0,
                                            CFG.timesync.unsynced_age_s, True),) * 2
    assert checked.accel_mps2 == -3.0
    assert checked.ground_speed_mps == 57.0
    assert checked.ground_speed_age_s == pytest.approx(0.1)  # measured, not received
    assert checked.ema == (STATUS, STATUS)
    assert checked.ages.wheel_speed_s == 0.0 and checked.ages.ema_s == (0.0, 0.0)


def test_an_arm_refused_by_a_signing_mismatch_keeps_every_wheel_in_standby() -> None:
    inp = fresh_inputs()
    inp.arm_refused = True
    checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
    assert not checked.braking_allowed and checked.usable == (True, True)
    stale = Inputs(CFG.model.braked_wheels)  # nothing accepted on the link: STANDBY, not FAULT
    stale.arm_refused = True
    checked = InputCheck(CFG, PERIOD_S).check(stale, NOW_S)
    assert not checked.braking_allowed and checked.usable == (True, True)
    assert checked.faults & F.WHEEL_SPEED_STALE  # the bits still say what is missing


def test_a_ground_speed_sample_is_used_once() -> None:
    check, inp = InputCheck(CFG, PERIOD_S), fresh_inputs()
    assert check.check(inp, NOW_S).ground_speed_mps == 57.0
    again = check.check(inp, NOW_S + PERIOD_S)
    assert again.ground_speed_mps is None and again.faults == 0


@pytest.mark.parametrize(("status", "omega_radps"), [
    (STATUS, math.nan),
    (STATUS, -1.0),
    (STATUS, MAX_WHEEL_SPEED_RADPS * 1.01),
    (cc.EmaStatus(math.inf, 20_000.0, -3.0, 40.0), 190.0),
    (cc.EmaStatus(5.0, CFG.model.stall_clamp_force_n * MAX_CLAMP_FORCE_MARGIN * 1.01, -3.0,
                  40.0), 190.0),
])
def test_nan_or_out_of_range_values_fault_the_wheel_and_never_reach_the_pipeline(
        status: cc.EmaStatus, omega_radps: float) -> None:
    checked = InputCheck(CFG, PERIOD_S).check(
        fresh_inputs(omega_radps=omega_radps, status=status), NOW_S)
    assert checked.faults & F.IMPLAUSIBLE_INPUT
    assert checked.usable == (False, False)
    assert all(math.isfinite(v) for s in checked.sensors for v in (
        s.wheel_speed_radps, s.motor_current_a, s.clamp_force_n, s.motor_speed_radps))


def test_stale_wheel_speed_and_ema_status_fault_the_wheels() -> None:
    check = InputCheck(CFG, PERIOD_S)
    inp = fresh_inputs()
    late_s = NOW_S + CFG.mavlink.max_wheel_speed_age_s * 1.01
    inp.ema = [inp.stamp(STATUS, late_s)] * 2
    checked = check.check(inp, late_s)
    assert checked.faults & F.WHEEL_SPEED_STALE and not checked.faults & F.EMA_STATUS_STALE
    assert checked.usable == (False, False)
    inp = fresh_inputs()
    inp.ema[1] = inp.stamp(STATUS, NOW_S - CFG.can.max_status_age_loops * PERIOD_S * 1.01)
    checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
    assert checked.faults == int(F.EMA_STATUS_STALE) and checked.usable == (True, False)
    assert checked.ages.ema_s[1] > CFG.can.max_status_age_loops * PERIOD_S


def test_an_ema_that_reports_a_fault_is_not_used() -> None:
    status = cc.EmaStatus(5.0, 20_000.0, -3.0, 40.0, cc.EmaFault(1))
    inp = fresh_inputs()
    inp.ema[0] = inp.stamp(status, NOW_S)
    checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
    assert checked.faults == int(F.EMA_FAULT) and checked.usable == (False, True)


def _braking(slip: float) -> WheelOutput:
    return WheelOutput(Mode.BRAKING, slip, WheelCommand(0.0, 0.1))


def test_a_wheel_that_reads_lock_slip_too_long_has_a_stuck_sensor() -> None:
    check = InputCheck(CFG, PERIOD_S)
    high = CFG.pipeline.lock_protection_slip + 0.1
    loops = math.floor(STUCK_WHEEL_S / PERIOD_S)
    for _ in range(loops):
        check.track_stuck_wheels([_braking(high), _braking(0.05)], 40.0)
    assert check.check(fresh_inputs(), NOW_S).faults == 0  # exactly STUCK_WHEEL_S: not yet
    check.track_stuck_wheels([_braking(high), _braking(0.05)], 40.0)
    checked = check.check(fresh_inputs(), NOW_S)
    assert checked.faults == int(F.WHEEL_SPEED_STALE) and checked.usable == (False, True)
    check.track_stuck_wheels([_braking(0.05), _braking(0.05)], 40.0)  # it spun up again
    assert check.check(fresh_inputs(), NOW_S).usable == (True, True)


def test_the_stuck_sensor_threshold_is_the_lock_protections_for_the_surface() -> None:
    """On a surface whose peak lies at 0.4 the protection releases at 0.7, not 0.35: a wheel
    braked at 0.45 is not a stuck sensor there."""
    check = InputCheck(CFG, PERIOD_S)
    for _ in range(round(2 * STUCK_WHEEL_S / PERIOD_S)):
        check.track_stuck_wheels([_braking(0.45), _braking(0.45)], 40.0, [0.7, 0.35])
    assert check.check(fresh_inputs(), NOW_S).usable == (True, False)


def test_below_the_cutoff_a_stopped_wheel_is_not_stuck() -> None:
    check = InputCheck(CFG, PERIOD_S)
    for _ in range(round(2 * STUCK_WHEEL_S / PERIOD_S)):
        check.track_stuck_wheels([_braking(1.0)] * 2, CFG.pipeline.cutoff_speed_mps)
    assert check.check(fresh_inputs(), NOW_S).faults == 0


def test_a_frozen_ground_speed_is_implausible_and_ages_like_a_lost_one() -> None:
    check = InputCheck(CFG, PERIOD_S)
    inp = fresh_inputs()
    t_s = NOW_S
    used = []
    for k in range(FROZEN_GROUND_SPEED_SAMPLES):
        t_s = NOW_S + 0.1 * k
        inp.sender_clock = (50.0 + 0.1 * k, t_s)
        inp.ground_speed = inp.stamp((57.0, 50.0 + 0.1 * k), t_s)  # the same speed again
        refresh(inp, t_s)
        checked = check.check(inp, t_s)
        used.append(checked.ground_speed_mps)
    assert used == [57.0] * (FROZEN_GROUND_SPEED_SAMPLES - 1) + [None]
    assert checked.faults == int(F.IMPLAUSIBLE_INPUT)
    # Fresh samples, but frozen: the reference coasts from the last good one, then releases.
    later_s = t_s + CFG.mavlink.ground_speed_coast_s
    inp.sender_clock = (50.0 + later_s - NOW_S, later_s)
    inp.ground_speed = inp.stamp((57.0, 50.0 + later_s - NOW_S), later_s)
    refresh(inp, later_s)
    checked = check.check(inp, later_s)
    assert checked.faults == int(F.IMPLAUSIBLE_INPUT | F.GROUND_SPEED_STALE)
    assert checked.usable == (False, False) and not checked.braking_allowed


def test_in_the_air_a_steady_ground_speed_is_not_frozen() -> None:
    check = InputCheck(CFG, PERIOD_S)
    inp = fresh_inputs()
    inp.landed = inp.stamp(False, NOW_S)
    for k in range(2 * FROZEN_GROUND_SPEED_SAMPLES):
        inp.ground_speed = inp.stamp((57.0, 49.9), NOW_S)
        assert check.check(inp, NOW_S + 1e-3 * k).faults == 0


def test_without_ground_speed_the_reference_coasts_then_every_wheel_releases() -> None:
    inp = fresh_inputs()
    inp.ground_speed = None
    checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
    assert checked.faults == int(F.GROUND_SPEED_STALE)
    assert checked.usable == (False, False) and not checked.braking_allowed
    assert checked.ages.ground_speed_s == math.inf
    inp = fresh_inputs()
    old_s = NOW_S - CFG.mavlink.max_ground_speed_age_s - 0.05  # stale, still coasting
    inp.ground_speed = inp.stamp((57.0, 50.0 - (NOW_S - old_s)), old_s)
    checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
    assert checked.faults == int(F.GROUND_SPEED_STALE)
    assert checked.ground_speed_mps is None and checked.usable == (True, True)
    assert checked.braking_allowed


def test_brake_demand_stale_low_or_unarmed_does_not_allow_braking() -> None:
    inp = fresh_inputs()
    inp.brake = inp.stamp((0.8, True), NOW_S - CFG.mavlink.max_brake_command_age_s - 0.01)
    checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
    assert checked.faults == int(F.BRAKE_COMMAND_STALE) and not checked.braking_allowed
    for demand in ((0.05, True), (0.8, False)):
        inp.brake = inp.stamp(demand, NOW_S)
        checked = InputCheck(CFG, PERIOD_S).check(inp, NOW_S)
        assert checked.faults == 0 and not checked.braking_allowed
    inp.accel = inp.stamp(-3.0, NOW_S - CFG.mavlink.max_accel_age_s - 0.01)
    assert InputCheck(CFG, PERIOD_S).check(inp, NOW_S).accel_mps2 == 0.0


def test_age_of_a_sample() -> None:
    inp = Inputs(2)
    assert age_s(None, 3.0) == math.inf
    assert age_s(inp.stamp(1.0, 2.5), 3.0) == 0.5
    assert inp.stamp(1.0, 0.0).seq != inp.stamp(1.0, 0.0).seq

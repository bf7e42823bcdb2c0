"""Brake modes (service/core/brake_modes.py): parsing, the governor alone, and landings in the
lockstep simulator judged on the plant's truth (docs/service.md#brake-modes)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plant_emulator.scenario import load_scenario, rejected_take_off
from plant_emulator.sim import SimResult, nominal_model, simulate
from protocols.errors import ConfigError
from service.bench.modes import land, manual_force_error, worst_mode_rate_n_per_s
from service.config import load_service_config
from service.core.brake_modes import (
    MAX_MODE,
    BrakeMode,
    BrakeModeKind,
    ModeConfig,
    ModeGovernor,
    parse_timeline,
    timeline_text,
)

RATE_N_PER_S = ModeConfig().force_rate_n_per_s


# ------------------------------------------------------------------ parsing


@pytest.mark.parametrize("text", ["max", "manual:0", "manual:0.35", "manual:1", "decel:2.5",
                                  "decel:low", "decel:medium", "decel:high", "rto", "rto:0.4"])
def test_a_mode_reads_back_as_it_was_written(text: str) -> None:
    assert str(BrakeMode.parse(text)) == text


@pytest.mark.parametrize(("text", "fragment"), [
    ("maximum", "expected max"), ("manual", "expected max"), ("manual:1.5", "0..1"),
    ("rto:2", "0..1"), ("rto:x", "expected max"),
    ("manual:nan", "finite"), ("decel:0", "(0, 20]"), ("decel:-2", "(0, 20]"),
    ("decel:fast", "expected max"), ("max:1", "expected max")])
def test_a_bad_mode_is_refused_with_what_is_expected(text: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace("]", r"\]")):
        BrakeMode.parse(text)


def test_a_timeline_needs_times_in_order() -> None:
    timeline = parse_timeline("decel:low,max@3,manual:0.2@4.5")
    assert [t for t, _ in timeline] == [0.0, 3.0, 4.5]
    assert timeline_text(timeline) == "decel:low,max@3,manual:0.2@4.5"
    for bad, fragment in (("max,decel:3", "needs its @T"), ("max@2,decel:3@1", "not decrease"),
                          ("max@-1", ">= 0"), ("max@soon", "seconds")):
        with pytest.raises(ConfigError, match=fragment):
            parse_timeline(bad)


def test_modes_config_is_optional_and_checked(tmp_path: Path) -> None:
    shipped = load_service_config()
    assert shipped.modes.decel_low_mps2 == 1.7
    assert shipped.modes.force_rate_n_per_s == 100_000.0
    # The shipped file without its [modes] table: every line from the header to the next one.
    lines, kept, inside = shipped.path.read_text().splitlines(), [], False
    for line in lines:
        if line.startswith("["):
            inside = line.startswith("[modes]")
        if not inside:
            kept.append(line)
    bare = tmp_path / "bare.toml"
    bare.write_text("\n".join(kept) + "\n")
    assert "[modes]" not in bare.read_text()
    assert load_service_config(bare).modes == ModeConfig()
    for body, fragment in (("decel_low_mps2 = 0.0", "decel_low_mps2"),
                           ("force_rate_n_per_s = -1.0", "force_rate_n_per_s"),
                           ("deceleration = 3.0", "deceleration")):
        bad = tmp_path / "bad.toml"
        bad.write_text(bare.read_text() + f"\n[modes]\n{body}\n")
        with pytest.raises(ConfigError, match=fragment):
            load_service_config(bad)


def test_a_scenario_may_name_its_brake_mode(tmp_path: Path) -> None:
    assert load_scenario("dry").brake_mode == MAX_MODE
    dry = Path(__file__).parents[1] / "configs" / "scenarios" / "dry.toml"
    path = tmp_path / "autobrake.toml"
    path.write_text(f'extends = "{dry}"\nbrake_mode = "decel:medium"\n')
    assert str(load_scenario(path).brake_mode) == "decel:medium"
    path.write_text(path.read_text().replace("decel:medium", "decel:9000"))
    with pytest.raises(ConfigError, match=r"autobrake.toml: brake_mode"):
        load_scenario(path)


# ------------------------------------------------------------------ the governor alone


def governor() -> ModeGovernor:
    model = nominal_model(load_scenario("dry").plant)
    return ModeGovernor(model, ModeConfig(), model.braked_wheels)


def test_manual_asks_its_share_of_the_stall_force_from_the_onset() -> None:
    g = governor()
    stall = g.model.stall_clamp_force_n
    ceilings = g.step(BrakeMode.parse("manual:0.4"), 50.0, 0.002, [0.0, 0.0], engaged=True)
    assert ceilings == pytest.approx([0.4 * stall] * 2)
    assert g.step(MAX_MODE, 50.0, 0.002, [0.0, 0.0], engaged=False) == [math.inf] * 2


def test_the_decel_feed_forward_is_the_force_the_target_needs() -> None:
    """Before any deceleration is measured the ceiling is the target's force: m r a / (n K_b)
    per wheel, from the nominal model."""
    g = governor()
    m = g.model
    ceilings = g.step(BrakeMode.parse("decel:3"), 50.0, 0.002, [0.0, 0.0], engaged=True)
    expected = m.mass_kg * m.wheel_radius_m * 3.0 / (m.braked_wheels * m.torque_per_force_m)
    assert ceilings == pytest.approx([expected] * 2)


def test_a_change_of_mode_ramps_the_ceiling_at_the_rate_and_max_ends_it() -> None:
    g = governor()
    stall, dt = g.model.stall_clamp_force_n, 0.002
    g.step(BrakeMode.parse("manual:0.2"), 50.0, dt, [0.0, 0.0], engaged=True)
    g.note_antiskid([True, True], [False, False])
    previous = 0.2 * stall
    reached_inf = False
    for k in range(400):
        # The force follows the ceiling exactly: its lead never limits the ramp here.
        c = g.step(MAX_MODE, 50.0 - k * dt, dt, [previous] * 2, engaged=True)[0]
        g.note_antiskid([True, True], [False, False])
        if math.isinf(c):
            reached_inf = True
            break
        assert c - previous <= RATE_N_PER_S * dt * (1 + 1e-9)
        previous = c
    assert reached_inf
    assert previous == pytest.approx(stall, abs=RATE_N_PER_S * dt)


# ------------------------------------------------------------------ landings (lockstep)


def decel_rms(r: SimResult) -> float:
    value = r.metrics["deceleration_rms_error_mps2"]
    assert value is not None
    return float(value)


@pytest.mark.parametrize("scenario", ["dry", "wet"])
@pytest.mark.parametrize("target", ["1.7", "3"])
def test_decel_holds_its_target_on_the_plants_truth(scenario: str, target: str) -> None:
    r = land(scenario, f"decel:{target}")
    assert r.metrics["stopped"]
    assert r.metrics["wheel_lock_time_s"] == 0.0
    assert decel_rms(r) <= 0.3
    assert r.metrics["mean_deceleration_mps2"] == pytest.approx(float(target), abs=0.1)


@pytest.mark.parametrize(("scenario", "mode"), [("dry", "decel:12"), ("wet", "decel:high"),
                                                ("snow", "decel:medium"), ("ice", "decel:low")])
def test_a_target_the_surface_cannot_give_brakes_as_max(scenario: str, mode: str) -> None:
    maximum = land(scenario, "max").metrics
    r = land(scenario, mode).metrics
    if scenario == "wet":
        # 4.5 m/s^2 lies below wet's limit (7.1): held, not the limit's figure.
        assert r["mean_deceleration_mps2"] == pytest.approx(4.5, abs=0.1)
        return
    assert r["wheel_lock_time_s"] == 0.0
    assert r["braking_efficiency"] >= maximum["braking_efficiency"] - 0.02


def test_max_is_todays_behaviour_to_the_last_digit() -> None:
    default = simulate(load_scenario("wet"), record_state=False)
    explicit = land("wet", "max")
    for key in ("stopping_distance_m", "braking_efficiency", "control_energy_a2s",
                "slip_rms_error"):
        assert explicit.metrics[key] == default.metrics[key]
    assert np.all(np.isinf(explicit.trace["force_ceiling_n"]))


@pytest.mark.parametrize("scenario", ["dry", "wet"])
def test_manual_holds_the_demanded_force(scenario: str) -> None:
    r = land(scenario, "manual:0.3")
    assert manual_force_error(r, scenario, 0.3) <= 0.05
    assert r.metrics["wheel_lock_time_s"] == 0.0


@pytest.mark.parametrize("scenario", ["dry", "ice", "wet-to-dry"])
def test_manual_at_full_demand_still_never_locks(scenario: str) -> None:
    r = land(scenario, "manual:1")
    assert r.metrics["wheel_lock_time_s"] == 0.0
    assert r.metrics["stopped"]


@pytest.mark.parametrize("modes", ["max,decel:3@3", "decel:3,max@3", "decel:medium,manual:0.2@3",
                                   "manual:0.2,decel:high@3", "manual:1,decel:low@3"])
@pytest.mark.parametrize("scenario", ["dry", "wet"])
def test_a_change_of_mode_never_moves_the_force_faster_than_the_rate(scenario: str,
                                                                     modes: str) -> None:
    r = land(scenario, modes)
    assert r.metrics["wheel_lock_time_s"] == 0.0
    assert worst_mode_rate_n_per_s(r, after_s=3.0) <= RATE_N_PER_S
    kinds = {BrakeModeKind(m.split(":")[0]) for m in r.metrics["brake_mode"].split(",")
             for m in [m.split("@")[0]]}
    assert len(kinds) == 2


# ------------------------------------------------------------------ rejected take-off


@pytest.mark.parametrize("scenario", ["dry", "wet"])
@pytest.mark.parametrize("demand", [1.0, 0.3])
def test_a_reject_at_speed_brakes_as_max_from_that_instant(scenario: str, demand: float) -> None:
    """From 40 m/s with the lift dumpers stowed: any demand while armed, above the minimum
    speed (30 m/s), stops within 2 % of max started at the same instant."""
    rto = rejected_take_off(load_scenario(scenario), 40.0, demand)
    r = simulate(rto, record_state=False).metrics
    maximum = simulate(rto, brake_modes=parse_timeline("max"), record_state=False).metrics
    assert r["wheel_lock_time_s"] == 0.0 and r["stopped"]
    assert r["stopping_distance_m"] == pytest.approx(maximum["stopping_distance_m"], rel=0.02)


@pytest.mark.parametrize("scenario", ["dry", "wet"])
def test_a_reject_below_the_minimum_speed_follows_the_demand(scenario: str) -> None:
    demand = 0.3
    rto = rejected_take_off(load_scenario(scenario), 20.0, demand)
    r = simulate(rto, record_state=False)
    maximum = simulate(rto, brake_modes=parse_timeline("max"), record_state=False).metrics
    assert manual_force_error(r, scenario, demand) <= 0.05
    assert r.metrics["stopping_distance_m"] > 1.3 * maximum["stopping_distance_m"]


def test_rto_arms_slow_on_the_ground_triggers_once_and_disarms_in_the_air() -> None:
    g = governor()
    rto, dt, forces = BrakeMode.parse("rto:0.4"), 0.002, [0.0, 0.0]
    g.step(rto, 45.0, dt, forces, engaged=False)
    assert not g.rto_armed  # selected at speed: not armed
    g.step(rto, 5.0, dt, forces, engaged=False)
    assert g.rto_armed and not g.rto_triggered  # before the roll
    g.step(rto, 25.0, dt, forces, engaged=True)  # a demand below 30 m/s: follows it
    assert not g.rto_triggered and g.ceilings_n[0] == pytest.approx(
        0.4 * g.model.stall_clamp_force_n)
    g.step(rto, 31.0, dt, forces, engaged=False)
    g.step(rto, 31.0, dt, forces, engaged=True)  # the reject
    assert g.rto_triggered and g.ceilings_n == [math.inf] * 2
    g.step(rto, 20.0, dt, forces, engaged=True)
    assert g.rto_triggered  # max to the stop
    g.step(rto, 20.0, dt, forces, engaged=False, on_ground=False)
    assert not g.rto_armed and not g.rto_triggered


def test_the_throttle_idle_flag_is_a_reject_in_rto() -> None:
    from protocols import mavlink_codec as mc
    from service.daemon.inputs import Inputs, MavlinkInputs

    inputs = Inputs(2)
    mav = MavlinkInputs(inputs, 2, 0.3, 1, 191)
    for throttle_idle, demand in ((True, 1.0), (False, 0.0)):
        mav.take(mc.build_brake_command(mc.BrakeCommand(
            1, 191, 0, 0.0, True, mc.BrakeModeId.RTO, throttle_idle=throttle_idle)), 1.0)
        assert inputs.brake is not None and inputs.brake.value[0] == demand
        assert inputs.brake_mode.kind == BrakeModeKind.RTO


# ------------------------------------------------------------------ stop at a point


@pytest.mark.parametrize("scenario", ["dry", "wet", "wet-to-dry"])
@pytest.mark.parametrize("beyond", [1.1, 2.0])
def test_stop_at_stops_within_5_m_of_a_point_beyond_the_oracles_stop(scenario: str,
                                                                    beyond: float) -> None:
    """GNSS position noise at its default (1 m); the point ``beyond`` times the oracle's stop
    from the onset."""
    s = load_scenario(scenario)
    reference = simulate(s, record_state=False).metrics  # max: the onset's position
    onset_m = reference["stop_position_m"] - reference["stopping_distance_m"]
    target_m = onset_m + beyond * reference["ideal_stopping_distance_m"]
    r = simulate(s, brake_modes=parse_timeline(f"stop-at:{target_m:.1f}"),
                 record_state=False).metrics
    assert r["wheel_lock_time_s"] == 0.0
    assert r["stop_position_m"] == pytest.approx(target_m, abs=5.0)


def test_a_point_short_of_the_friction_brakes_at_max_and_reports_the_overrun() -> None:
    s = load_scenario("dry")
    maximum = simulate(s, record_state=False).metrics
    records: list[dict] = []
    r = simulate(s, brake_modes=parse_timeline("stop-at:100"), loop_sink=records.append,
                 record_state=False).metrics
    assert r["stop_position_m"] == pytest.approx(maximum["stop_position_m"], rel=0.01)
    braking = [d["aircraft"]["brake"] for d in records
               if d["wheels"][0]["mode"] == "BRAKING"]
    assert braking[0]["overrun_m"] > 0.0  # said from the first braking loop
    late = braking[len(braking) // 2]
    assert late["predicted_stop_m"] == pytest.approx(maximum["stop_position_m"], abs=10.0)


def test_the_runway_axis_projects_a_position_and_back() -> None:
    axis = ModeConfig(threshold_lat_deg=-33.9461, threshold_lon_deg=151.1772,
                      runway_heading_deg=341.0)
    for along_m in (0.0, 250.0, 2500.0):
        lat, lon = axis.runway_position(along_m)
        assert axis.along_runway_m(lat, lon) == pytest.approx(along_m, abs=1e-3)
    lat, lon = axis.runway_position(1000.0)
    assert lat > axis.threshold_lat_deg and lon < axis.threshold_lon_deg  # 341: north-west
    assert not ModeConfig().runway and axis.runway


def test_stop_at_without_a_position_falls_back_to_decel_at_its_last_target() -> None:
    g = governor()
    stop, dt, forces = BrakeMode.parse("stop-at:800"), 0.002, [0.0, 0.0]
    g.step(stop, 50.0, dt, forces, engaged=True, position_fix=(100.0, 0.1))
    target = g.target_mps2
    assert target == pytest.approx(50.0 ** 2 / (2 * (800.0 - (100.0 + 50.0 * 0.1))), rel=0.01)
    assert not g.position_lost
    while not g.position_lost:  # the position integrated from the last fix, the target with it
        before = g.target_mps2
        g.step(stop, 50.0, dt, forces, engaged=True)
    assert before > target  # the point came nearer at 50 m/s
    for _ in range(100):
        assert g.target_mps2 == pytest.approx(before)  # held: decel at the last target
        g.step(stop, 50.0, dt, forces, engaged=True)
    g.step(stop, 50.0, dt, forces, engaged=True, position_fix=(200.0, 0.1))
    assert not g.position_lost


def test_a_new_demand_is_not_a_new_mode() -> None:
    manual = BrakeMode.parse("manual:0.3")
    assert manual.same_as(BrakeMode.parse("manual:0.8"))
    assert BrakeMode.parse("rto").same_as(BrakeMode.parse("rto:0"))
    assert not manual.same_as(BrakeMode.parse("decel:3"))
    assert not BrakeMode.parse("decel:3").same_as(BrakeMode.parse("decel:4"))
    from service.analysis.trace import mode_keys

    keys = mode_keys(np.array(["max", "manual:0.3", "manual:0.5", "decel:3", "decel:4"]))
    assert list(keys) == ["max", "manual", "manual", "decel:3", "decel:4"]

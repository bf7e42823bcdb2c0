"""Brake modes through the daemon: the emulator's BRAKE_COMMAND chooses the mode, the service
brakes in it, says it, logs it and reports it (virtual time: the same code and bytes as on the
aircraft, on a virtual clock; docs/service.md#brake-modes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.scenario import load_scenario, rejected_take_off
from plant_emulator.sim import simulate
from protocols import mavlink_codec as mc
from protocols.mcap_log import TOPIC_LOOP, read_log
from service.config import load_service_config, override
from service.core.brake_modes import BrakeMode, ModeGovernor, parse_timeline
from service.core.controllers.base import WheelCommand
from service.core.modes import Mode
from service.core.pipeline import WheelOutput
from service.daemon.control import ControlStep
from service.daemon.telemetry import brake_status
from service.daemon.validation import InputCheck
from service.harness.in_process import run_landing
from tests.service.test_daemon_validation import NOW_S, fresh_inputs

PRODUCT = load_service_config()


def test_a_target_beyond_the_runway_is_braked_at_its_limit_and_said(tmp_path: Path) -> None:
    """Wet gives 7.1 m/s^2 at its limit: an autobrake of 9 is braked there, no lock, as the
    lockstep twin stops, with the mode change and the limit said once each, and the log's
    records carrying the mode."""
    modes = parse_timeline("decel:9")
    scenario = load_scenario("wet")
    run = run_landing(scenario, PRODUCT, tmp_path, virtual_time=True, brake_modes=modes)
    texts = [text for _, text in run.events]
    assert any(t.endswith("brake mode max -> decel:9") for t in texts)
    limited = [t for t in texts if "limited by the anti-skid" in t]
    assert len(limited) == 1
    e = run.emulator
    assert e.stopped and e.wheel_lock_time_s == 0.0
    twin = simulate(scenario, PRODUCT.controller.name, PRODUCT.slip_reference(),
                    service_config=PRODUCT, brake_modes=modes).metrics
    assert e.stopping_distance_m == pytest.approx(twin["stopping_distance_m"], rel=0.02)
    loops = read_log(run.log_paths[0])[0][TOPIC_LOOP]
    braking = [m.data for m in loops if m.data["wheels"][0]["mode"] == "BRAKING"]
    assert braking and all(d["aircraft"]["brake"]["mode"] == "decel:9" for d in braking)
    assert braking[-1]["aircraft"]["brake"]["limited"]
    assert braking[-1]["aircraft"]["brake"]["decel_mps2"] == pytest.approx(7.1, abs=0.6)


def test_brake_status_carries_the_mode_its_target_and_the_limit() -> None:
    """The BRAKE_STATUS extension fields of a loop: the commanded mode (a preset by its own
    id), the preset's configured target and the limit flag."""
    inp = fresh_inputs()
    inp.brake_mode = BrakeMode.parse("decel:medium")
    checked = InputCheck(PRODUCT, 0.002).check(inp, NOW_S)
    model = PRODUCT.model
    n = model.braked_wheels
    governor = ModeGovernor(model, PRODUCT.modes, n)
    governor.limited = True
    outputs = tuple(WheelOutput(Mode.BRAKING, 0.1, WheelCommand(5.0, 0.1)) for _ in range(n))
    step = ControlStep(checked, outputs, 40.0)
    msg = mc.parse_message(mc.MavlinkEndpoint(1, 1).feed(mc.MavlinkEndpoint(1, 191).pack(
        brake_status(step, [{}] * n, 0, 1.0, governor=governor)))[0])
    assert isinstance(msg, mc.BrakeStatus)
    assert msg.brake_mode == mc.BrakeModeId.DECEL_MEDIUM
    assert msg.brake_target == pytest.approx(PRODUCT.modes.decel_medium_mps2)
    assert msg.brake_flags == mc.BrakeFlags.LIMITED


def runway_scenario(tmp_path: Path, touchdown_m: float = 300.0) -> Path:
    """``dry`` on a runway placed on the globe, touching down ``touchdown_m`` past its
    threshold."""
    dry = Path(__file__).parents[2] / "configs" / "scenarios" / "dry.toml"
    path = tmp_path / "runway.toml"
    path.write_text(f'extends = "{dry}"\nthreshold_lat_deg = 47.4582\n'
                    f"threshold_lon_deg = 8.5481\nrunway_heading_deg = 137.0\n"
                    f"[initial]\ntouchdown_position_m = {touchdown_m}\n")
    return path


def test_stop_at_through_the_daemon_stops_at_its_point(tmp_path: Path) -> None:
    """The emulator's GLOBAL_POSITION_INT carries lat/lon on a runway at 137 degrees; the
    service, configured with the same threshold, projects it, tracks the stop point and stops
    within 5 m of it, as its lockstep twin does."""
    scenario = load_scenario(runway_scenario(tmp_path))
    target_m = 600.0
    modes = parse_timeline(f"stop-at:{target_m:g}")
    run = run_landing(scenario, PRODUCT, tmp_path / "log", virtual_time=True,
                      brake_modes=modes)
    texts = [text for _, text in run.events]
    assert any(t.endswith("brake mode max -> stop-at:600") for t in texts)
    twin = simulate(scenario, brake_modes=modes, record_state=False).metrics
    assert twin["stop_position_m"] == pytest.approx(target_m, abs=5.0)
    onset_m = twin["stop_position_m"] - twin["stopping_distance_m"]
    e = run.emulator
    assert e.stopped and e.wheel_lock_time_s == 0.0
    assert onset_m + e.stopping_distance_m == pytest.approx(target_m, abs=5.0)


def test_stop_at_without_a_runway_is_refused_and_the_mode_stays(tmp_path: Path) -> None:
    modes = parse_timeline("decel:3,stop-at:600@1")
    run = run_landing(load_scenario("dry"), PRODUCT, tmp_path, virtual_time=True,
                      brake_modes=modes)
    texts = [text for _, text in run.events]
    refused = [t for t in texts if "stop-at refused: no runway threshold" in t]
    assert len(refused) == 1 and refused[0].endswith("brake mode stays decel:3")
    loops = read_log(run.log_paths[0])[0][TOPIC_LOOP]
    assert {m.data["aircraft"]["brake"]["mode"] for m in loops
            if "brake" in m.data["aircraft"]} == {"decel:3"}


def test_a_rejected_take_off_through_the_daemon_arms_and_brakes_at_max(tmp_path: Path) -> None:
    """The plant cannot fly the take-off roll, so the service arms ``rto`` below an arming
    speed raised above the reject's (50 m/s against 40): on the ground before the onset, with
    no demand. The emulator's demand at the onset is the reject: max, within 2 % of the
    lockstep twin's max from the same instant."""
    scenario = rejected_take_off(load_scenario("dry"), 40.0, demand=0.3)
    cfg = override(PRODUCT, modes={"rto_arm_speed_mps": 50.0})
    run = run_landing(scenario, cfg, tmp_path, virtual_time=True)
    texts = [text for _, text in run.events]
    armed = [k for k, t in enumerate(texts) if t.endswith("RTO armed")]
    reject = [k for k, t in enumerate(texts) if t.endswith("RTO: reject, maximum braking")]
    assert armed and reject and armed[0] < reject[0]
    twin = simulate(scenario, brake_modes=parse_timeline("max"), record_state=False).metrics
    e = run.emulator
    assert e.stopped and e.wheel_lock_time_s == 0.0
    assert e.stopping_distance_m == pytest.approx(twin["stopping_distance_m"], rel=0.02)

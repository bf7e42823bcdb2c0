"""Every injectable fault against the running service, emulator in the loop (one process,
virtual CAN bus, UDP loopback MAVLink): detected within its bound (the fault bit in the loop log
and an event with STATUSTEXT, counted), no wheel lock, the aircraft stops, the extra distance is
reported. Each case is one dry landing with faults in separate windows of the braking phase.

The landings run in lockstep on a virtual clock (``run_landing(virtual_time=True)``): the
real service and emulator code, bytes and buses, but a slow or shared machine cannot turn a
stalled thread into a locked wheel or a late detection. What scheduling does to a landing is
measured in real time by the soak (test_soak.py, ``uavbrake bench soak``) and across processes.

Print the measured table: ``pytest -s tests/reliability/test_faults.py`` (docs/reliability.md).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import pytest

from plant_emulator.faults import Fault
from plant_emulator.node import EmulatorNode, EmulatorSettings
from plant_emulator.scenario import load_scenario
from plant_emulator.sim import simulate
from protocols import mavlink_codec as mc
from protocols.mcap_log import TOPIC_LOOP, read_log
from service.config import load_service_config, override
from service.daemon.faults import MAVLINK_REJECTS
from service.daemon.service import Service
from service.harness.in_process import LandingRun, run_landing
from tests.reliability.support import check_controllers

F = mc.BrakeFault
SLACK_S = 1e-6
"""Slack on top of each stated bound [s]: on a virtual clock, only the rounding of its sums
(the service adds up its deadlines, so a detection on the bound can read 20.0000001 ms)."""


@dataclass(frozen=True)
class Expect:
    fault: Fault
    detected_by: str | None
    """The fault's name: a BrakeFault bit (found in the loop log) or MAVLINK_REJECTS (an
    event only); None: tolerated, nothing to detect."""
    bound_s: float = 0.0
    """Stated detection bound [s], before SLACK_S."""


GS_PERIOD_S, GS_AGE_S, WHEEL_AGE_S = 0.1, 0.5, 0.05
PRODUCT = load_service_config()
"""The product's service config (500 Hz): on a virtual clock the product's rate costs nothing."""
EMA_AGE_S = PRODUCT.can.max_status_age_loops / PRODUCT.loop.rate_hz
CASES: dict[str, list[Expect]] = {
    "ground_speed_lost_and_late": [
        # Stale once the last sample is older than max_ground_speed_age_s; it was measured one
        # latency (0.1 s) before the onset, so the bound is the age limit.
        Expect(Fault("ground_speed_lost", 1.0, 1.0), "GROUND_SPEED_STALE", GS_AGE_S),
        Expect(Fault("ground_speed_late", 2.5, 1.0, magnitude=0.3), None),
        Expect(Fault("ground_speed_late", 4.0, 1.0, magnitude=0.5), "GROUND_SPEED_STALE",
               GS_AGE_S + GS_PERIOD_S),
    ],
    "ground_speed_frozen_and_noisy": [
        Expect(Fault("ground_speed_frozen", 1.0, 1.0), "IMPLAUSIBLE_INPUT", 5 * GS_PERIOD_S),
        Expect(Fault("ground_speed_noise", 3.0, 1.5, magnitude=1.0), None),
    ],
    "wheel_speed_lost_frozen_nan": [
        Expect(Fault("wheel_speed_lost", 1.0, 0.3), "WHEEL_SPEED_STALE", WHEEL_AGE_S),
        # A stuck encoder reads 0: lock protection releases at once, the stuck-sensor check
        # faults the wheel after STUCK_WHEEL_S of slip above the lock limit.
        Expect(Fault("wheel_speed_frozen", 2.5, 1.0, wheel=0), "WHEEL_SPEED_STALE", 0.5 + 0.1),
        # WHEEL_DISTANCE carries both wheels: one NaN drops the message (both wheels stale).
        Expect(Fault("wheel_speed_nan", 4.5, 0.3, wheel=1), "WHEEL_SPEED_STALE", WHEEL_AGE_S),
    ],
    "implausible_values": [
        Expect(Fault("wheel_speed_negative", 1.0, 0.3, wheel=1), "IMPLAUSIBLE_INPUT", 0.01),
        Expect(Fault("accel_nan", 2.5, 0.5), MAVLINK_REJECTS, 0.01),
        # Beyond the stall force (56.5 kN at 40 A) is beyond the DBC's valid 60 kN as well.
        Expect(Fault("can_out_of_range", 4.0, 0.3, wheel=0, magnitude=65000.0),
               "CAN_REJECTS", 0.01),
    ],
    "can_lost_crc_dlc_counter": [
        Expect(Fault("ema_status_lost", 1.0, 0.3, wheel=0), "EMA_STATUS_STALE", EMA_AGE_S),
        Expect(Fault("can_bad_crc", 2.0, 0.3, wheel=1), "CAN_REJECTS", 0.01),
        Expect(Fault("can_wrong_dlc", 3.0, 0.3, wheel=0), "CAN_REJECTS", 0.01),
        Expect(Fault("can_repeated_counter", 4.0, 0.3, wheel=1), "CAN_REJECTS", 0.01),
    ],
    "can_order_replay_foreign_range": [
        Expect(Fault("can_counter_jump", 1.0, 0.3, wheel=0), "CAN_REJECTS", 0.01),
        Expect(Fault("can_replay", 2.0, 0.5, wheel=1), "CAN_REJECTS", 0.01),
        Expect(Fault("can_foreign_node", 3.0, 0.5, wheel=0), "CAN_REJECTS", 0.01),
        Expect(Fault("can_out_of_range", 4.5, 0.3, wheel=1, magnitude=62000.0),
               "CAN_REJECTS", 0.01),
    ],
    "can_error_frames_and_bus_off": [
        # Error frames on a bus that still carries the data: reported, control goes on.
        Expect(Fault("can_error_frames", 1.0, 0.5), "CAN_BUS_ERROR", 0.01),
        # Bus-off: the bus-off frame is reported at once; no frame crosses for 0.3 s, so the
        # EMA statuses go stale (the wheels release) and the EMAs time out their commands.
        Expect(Fault("can_bus_off", 3.0, 0.3), "CAN_BUS_ERROR", 0.01),
    ],
    "mavlink_garbage_crc_flood": [
        Expect(Fault("mavlink_garbage", 1.0, 1.0, magnitude=200.0), MAVLINK_REJECTS, 0.01),
        Expect(Fault("mavlink_bad_crc", 2.5, 0.3), "WHEEL_SPEED_STALE", WHEEL_AGE_S),
        Expect(Fault("mavlink_flood", 3.5, 1.0, magnitude=20.0), None),
    ],
    "mavlink_unsigned_and_forged_commands": [
        # With signing required, a brake release that is unsigned or signed with another key
        # is dropped and counted: the brakes stay on.
        Expect(Fault("mavlink_unsigned_command", 1.0, 1.0), MAVLINK_REJECTS, 0.01),
        Expect(Fault("mavlink_forged_command", 3.5, 1.0), MAVLINK_REJECTS, 0.01),
    ],
    "actuator_stall_bias": [
        Expect(Fault("motor_stall", 1.0, 0.5, wheel=0), "EMA_FAULT", EMA_AGE_S),
        Expect(Fault("force_bias", 3.0, math.inf, wheel=0, magnitude=2000.0), None),
    ],
    "ema_stops_answering": [
        Expect(Fault("ema_dead", 2.5, 0.5, wheel=1), "EMA_STATUS_STALE", EMA_AGE_S),
    ],
    "current_limit_falls": [
        Expect(Fault("current_limit", 2.0, math.inf, magnitude=15.0), None),
    ],
}


SIGNED_CASES = frozenset({"mavlink_unsigned_and_forged_commands"})
"""Cases run with MAVLink signing required (a fresh key; the emulator signs with it too)."""
EMA_TIMEOUT_S = EmulatorSettings(1.0, (0,)).command_timeout_s
MAX_LOCK_S = {"ema_stops_answering": EMA_TIMEOUT_S, "can_error_frames_and_bus_off": EMA_TIMEOUT_S}
"""Cases that may lock a wheel, and for how long [s]. An EMA that stops listening (or a bus
that is off) holds its last current until its own command timeout (20 ms): the service sees
it in 10 loops but cannot command it (docs/reliability.md)."""


def _first_loop_with(run: LandingRun, loops: list, name: str, onset_s: float) -> float | None:
    """Monotonic time [s] of the first loop at or after ``onset_s`` with fault ``name``."""
    bit = int(F[name])
    for m in loops:
        t = run.service.started_s + m.data["t_s"]
        if t >= onset_s and m.data["aircraft"]["faults"] & bit:
            return t
    return None


@pytest.fixture(scope="module")
def nominal_distance_m() -> float:
    return simulate(load_scenario("dry"), PRODUCT.controller.name, PRODUCT.slip_reference(), 0
                    ).metrics["stopping_distance_m"]


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_fault_is_detected_in_bound_and_the_aircraft_stops_without_lock(
        case: str, tmp_path: Path, nominal_distance_m: float) -> None:
    expects = CASES[case]
    checked = []
    cfg = PRODUCT
    if case in SIGNED_CASES:
        key = tmp_path / "signing.key"
        key.write_bytes(os.urandom(32))
        key.chmod(0o600)
        cfg = override(cfg, mavlink={"signing_key_file": str(key)})
    run = run_landing(load_scenario("dry"), cfg, tmp_path,
                      [e.fault for e in expects], seed=len(case),
                      wrap_service=lambda s: checked.extend(check_controllers(s)),
                      virtual_time=True)
    e = run.emulator
    extra_m = e.stopping_distance_m - nominal_distance_m
    msgs, loss = read_log(run.log_paths[0])
    assert loss.complete
    loops = msgs[TOPIC_LOOP]
    lines = []
    for i, ex in enumerate(expects):
        onset = run.onsets_s.get(i)
        assert onset is not None, f"{ex.fault.kind} never took effect"
        if ex.detected_by is None:
            lines.append(f"{ex.fault.kind}: tolerated")
            continue
        if ex.detected_by == MAVLINK_REJECTS:
            detection = run.detection_s(i, f"fault {MAVLINK_REJECTS}")
        else:
            t = _first_loop_with(run, loops, ex.detected_by, onset)
            detection = None if t is None else t - onset
        assert detection is not None, f"{ex.fault.kind}: {ex.detected_by} never raised"
        assert detection <= ex.bound_s + SLACK_S, f"{ex.fault.kind}: {detection:.3f} s"
        assert run.counters.fault_onsets.get(ex.detected_by, 0) >= 1
        assert any(f"fault {ex.detected_by}" in line for _, line in run.events)
        lines.append(f"{ex.fault.kind}: {ex.detected_by} after {detection * 1e3:.0f} ms "
                     f"(bound {ex.bound_s * 1e3:.0f} ms)")
    compute_us = sorted(m.data["loop"]["compute_us"] for m in loops)
    print(f"\n{case}: stop {e.stopping_distance_m:.1f} m ({extra_m:+.1f} m vs lockstep "
          f"{nominal_distance_m:.1f} m), lock {e.wheel_lock_time_s:.3f} s, {len(loops)} "
          f"loops, compute p99 {compute_us[len(compute_us) * 99 // 100]:.0f} us; "
          + "; ".join(lines))
    assert e.stopped
    assert e.wheel_lock_time_s <= MAX_LOCK_S.get(case, 0.0)
    if case in SIGNED_CASES:
        (link,) = run.mavlink
        assert link.unsigned_rejected > 0 and link.bad_signature > 0, link
        released = [line for _, line in run.events if "BRAKING -> STANDBY" in line]
        assert released == [], "a forged release reached the brakes"
    assert all(c.steps > 0 for c in checked)
    assert [v for c in checked for v in c.violations] == []


def test_a_fault_added_at_run_time_is_detected(tmp_path: Path) -> None:
    """``FaultInjector.add`` while the node runs: an EMA's status is lost 1 s into braking."""
    added: list[int] = []

    def on_tick(node: EmulatorNode, _service: Service) -> None:
        if not added and node.plant.t_s >= 1.5:
            added.append(node.faults.add(Fault("ema_status_lost", node.plant.t_s, 0.5, wheel=0)))

    run = run_landing(load_scenario("dry"), PRODUCT, tmp_path, [], seed=3,
                      on_tick=on_tick, virtual_time=True)
    (index,) = added
    detection = run.detection_s(index, "wheel 0: BRAKING -> FAULT")
    assert detection is not None and detection <= EMA_AGE_S + SLACK_S
    assert run.emulator.stopped and run.emulator.wheel_lock_time_s == 0.0

"""MAVLink signing against the running service, emulator in the loop, in lockstep on a virtual
clock (``run_landing(virtual_time=True)``): a signed landing is the unsigned one, and an
emulator (playing the autopilot) with no key or another key is named as a signing mismatch
within 2 s while the brakes stay released; once it signs with the right key, the fault clears
and the aircraft brakes and stops.

On a virtual clock the real service and emulator code, bytes and buses run, but a slow or
shared machine changes nothing: the landings are exact. The two whole landings (about 3 s of
wall time each) are in the slow tier; the two cut short, in the quick one.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path
from typing import Any

import pytest

from plant_emulator.node import EmulatorNode
from plant_emulator.scenario import load_scenario
from protocols import mavlink_codec as mc
from protocols.mcap_log import TOPIC_LOOP, read_log
from service.config import ServiceConfig, load_service_config, override
from service.core.modes import Mode
from service.daemon.faults import SIGNING_MISMATCH_S
from service.daemon.service import Service
from service.harness.in_process import emulator_endpoint, run_landing

MISMATCH = mc.BrakeFault.MAVLINK_SIGNING_MISMATCH
RAISED = f"fault {MISMATCH.name} (autopilot link"
CLEARED = f"fault {MISMATCH.name} cleared (autopilot link"
DETECTION_BOUND_S = 2.0
"""The issue's bound: the mismatch is named within 2 s of the first message."""
DRY = load_scenario("dry")
SHORT = dataclasses.replace(DRY, max_time_s=3.0)
"""The dry landing cut at 3 s after touchdown (plus the emulator's 1 s in the air): a landing
that never brakes would otherwise roll for 120 s."""
PRODUCT = load_service_config()


@pytest.fixture
def signed_config(tmp_path: Path) -> ServiceConfig:
    key = tmp_path / "signing.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    return override(PRODUCT, mavlink={"signing_key_file": str(key)})


def _loops(run: Any) -> list[dict[str, Any]]:
    msgs, loss = read_log(run.log_paths[0])
    assert loss.complete
    return [m.data for m in msgs[TOPIC_LOOP]]


@pytest.mark.slow
def test_a_signed_landing_in_lockstep_is_the_unsigned_one(signed_config: ServiceConfig,
                                                          tmp_path: Path) -> None:
    signed = run_landing(DRY, signed_config, tmp_path / "signed", virtual_time=True)
    unsigned = run_landing(DRY, PRODUCT, tmp_path / "unsigned", virtual_time=True)
    (link,) = signed.mavlink
    assert link.accepted == link.signed_accepted > 1000
    assert link.unsigned_rejected == link.bad_signature == 0
    assert signed.emulator.stopped
    assert signed.emulator.stopping_distance_m == unsigned.emulator.stopping_distance_m
    assert signed.emulator.wheel_lock_time_s == unsigned.emulator.wheel_lock_time_s == 0.0
    assert not any(MISMATCH.name in line for _, line in signed.events)


@pytest.mark.parametrize("emulator_key", ["none", "another"])
def test_an_emulator_without_the_key_is_named_within_2_s_and_the_brakes_stay_released(
        emulator_key: str, signed_config: ServiceConfig, tmp_path: Path) -> None:
    key = None if emulator_key == "none" else os.urandom(32)
    run = run_landing(SHORT, signed_config, tmp_path, virtual_time=True, emulator_key=key)
    start_s = run.service.started_s
    raised = [(t - start_s, line) for t, line in run.events if RAISED in line]
    assert len(raised) == 1, run.events
    ((detected_s, text),) = raised
    print(f"\n{emulator_key} key: named after {detected_s * 1e3:.0f} ms: {text}")
    assert SIGNING_MISMATCH_S <= detected_s <= DETECTION_BOUND_S
    assert run.counters.fault_onsets[MISMATCH.name] == 1
    (link,) = run.mavlink
    assert link.signed_accepted == link.accepted == 0
    counted = re.search(r"failed signing: (\d+) unsigned, (\d+) bad signature", text)
    assert counted is not None, text
    unsigned, bad = int(counted[1]), int(counted[2])
    if key is None:  # the emulator streams about 1000 messages a second
        assert link.unsigned_rejected >= unsigned > 500 and bad == link.bad_signature == 0
        assert "the autopilot does not sign" in text
    else:
        assert link.bad_signature >= bad > 500 and unsigned == link.unsigned_rejected == 0
        assert link.stale_timestamp == 0 and "the autopilot signs with another key" in text
    assert "arming refused, brakes released" in text
    assert not any(CLEARED in line for _, line in run.events)
    loops = _loops(run)
    assert loops[-1]["t_s"] > 3.5
    for rec in loops:
        # Released throughout: no wheel ever armed, every command the EMA's RELEASE.
        assert all(w["mode"] in (Mode.STANDBY, Mode.FAULT) for w in rec["wheels"]), rec
        assert all(w["current_cmd_a"] < 0.0 for w in rec["wheels"]), rec
        has_bit = bool(rec["aircraft"]["faults"] & MISMATCH)
        assert has_bit == (rec["t_s"] >= detected_s), rec["t_s"]
        if rec["t_s"] > detected_s:  # refused to arm: STANDBY, not a wheel FAULT
            assert all(w["mode"] == Mode.STANDBY for w in rec["wheels"]), rec
    e = run.emulator
    assert not e.stopped and e.wheel_lock_time_s == 0.0


@pytest.mark.slow
def test_the_mismatch_clears_when_the_autopilot_signs_with_the_key_and_the_aircraft_stops(
        signed_config: ServiceConfig, tmp_path: Path) -> None:
    """The emulator signs with another key for its first 2 s (1 s in the air, 1 s rolling),
    then with the service's: the fault clears at its first correctly signed message and the
    service arms and brakes."""
    right = Path(signed_config.mavlink.signing_key_file).read_bytes()
    switched: list[float] = []

    def on_tick(node: EmulatorNode, service: Service) -> None:
        if not switched and service.run_time_s() >= 2.0:
            node.mav.endpoint = emulator_endpoint(right)
            switched.append(service.run_time_s())

    run = run_landing(DRY, signed_config, tmp_path, virtual_time=True,
                      emulator_key=os.urandom(32), on_tick=on_tick)
    start_s = run.service.started_s
    raised = [t - start_s for t, line in run.events if RAISED in line]
    cleared = [(t - start_s, line) for t, line in run.events if CLEARED in line]
    assert len(raised) == 1 and raised[0] <= DETECTION_BOUND_S
    ((cleared_s, text),) = cleared
    (switched_s,) = switched
    assert switched_s <= cleared_s <= switched_s + 0.01  # its first message, one tick later
    assert "a correctly signed message arrived" in text
    loops = _loops(run)
    after = [rec for rec in loops if rec["t_s"] > cleared_s]
    assert not any(rec["aircraft"]["faults"] & MISMATCH for rec in after)
    assert any(w["mode"] == Mode.BRAKING for rec in after for w in rec["wheels"])
    e = run.emulator
    assert e.stopped and e.wheel_lock_time_s == 0.0
    print(f"\nkey corrected at {switched_s:.3f} s, cleared at {cleared_s:.3f} s; stop "
          f"{e.stopping_distance_m:.1f} m")

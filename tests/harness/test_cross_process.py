"""The product as deployed: emulator and service as separate processes on real buses.

- udp_multicast CAN inside a private network namespace that has only loopback (needs root:
  ``unshare -n``, ``service.harness.namespaces``); nothing leaves the namespace.
- socketcan on vcan0 where the kernel has it (the ``vcan`` marker; CI runs these inside a
  vcan VM, ``$UAVBRAKE_VCAN_VM`` in ``run``, the emulator at 100 Hz and the service at 50 Hz,
  as the VM is 10-30x slower).
"""

from __future__ import annotations

import collections
import json
import subprocess
import sys
from pathlib import Path

import pytest

from plant_emulator.scenario import load_scenario
from plant_emulator.sim import simulate
from protocols.mcap_log import TOPIC_EVENT, TOPIC_LOOP, read_log
from service.config import load_service_config
from service.harness import namespaces
from tests.service.support import REAL_TIME_LOCK_BOUND_S, land_in_real_time

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SCENARIOS = ROOT / "configs" / "scenarios"


def _has_vcan() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def _landing(out: Path, interface: str, channel: str, rate_hz: int, timeout_s: float,
             scenario: str = "dry", options: tuple[str, ...] = (),
             private_network: bool = False) -> dict:
    """``landing_processes`` (in a private network namespace if ``private_network``)."""
    argv = [sys.executable, "-m", "tests.harness.landing_processes", str(out), scenario,
            interface, channel, str(rate_hz), str(timeout_s - 60), *options]
    r = subprocess.run(namespaces.in_private_network(argv) if private_network else argv,
                       capture_output=True, text=True, timeout=timeout_s, check=False, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["emulator_rc"] == 0, result["emulator_stderr"] + result["service_stderr"]
    assert result["service_rc"] == 0, result["service_stderr"]
    assert "Traceback" not in result["service_stderr"], result["service_stderr"]
    return result


@pytest.mark.slow
@pytest.mark.root
def test_dry_landing_across_processes_on_udp_multicast(tmp_path: Path) -> None:
    why_not = namespaces.unavailable("-n")
    if why_not is not None:
        pytest.skip(f"a private network namespace: {why_not}")
    result = land_in_real_time(
        lambda attempt: _landing(tmp_path / f"attempt-{attempt}", "udp_multicast",
                                 "239.74.163.2", 500, 300, private_network=True),
        lambda r: (r["emulator"]["late_ticks"], r["emulator"]["ticks"]))
    e = result["emulator"]
    cfg = load_service_config()
    lockstep = simulate(load_scenario("dry"), cfg.controller.name, cfg.slip_reference()).metrics
    print(f"\nudp_multicast: stop {e['stopping_distance_m']:.1f} m (lockstep "
          f"{lockstep['stopping_distance_m']:.1f} m), lock {e['wheel_lock_time_s']:.3f} s, "
          f"{e['late_ticks']} late emulator ticks")
    assert e["stopped"]
    assert abs(e["stopping_distance_m"] / lockstep["stopping_distance_m"] - 1.0) < 0.05
    assert e["wheel_lock_time_s"] <= REAL_TIME_LOCK_BOUND_S
    assert e["commands_accepted"] > 1000
    (log,) = result["logs"]
    msgs, loss = read_log(log)
    assert loss.complete and len(msgs[TOPIC_LOOP]) > 1000


VM_OPTIONS = ("--set", "loop.rate_hz=50.0", "--set", "loop.sched_fifo_priority=0",
              "--set", "mavlink.max_wheel_speed_age_s=0.5",
              "--set", "mavlink.max_ground_speed_age_s=3.0",
              "--set", "mavlink.ground_speed_coast_s=10.0",
              "--set", "can.max_status_age_loops=25.0",
              "--set", "sensors.max_wheel_speed_arrival_age_s=0.0", "--command-timeout-s", "0.1")
"""The service in the VM: a 50 Hz loop (the slowest it accepts) on SCHED_OTHER, and
wall-clock staleness bounds 5-10x the product's (0.5 s for wheel speed and the EMA status),
and no arming floor on the wheel speed's age (its 7 ms: every sample arrives older in the VM,
which then never armed: 707 loops in FAULT, 380 in STANDBY);
the emulated EMAs hold a command for 100 ms, five of the service's periods. At 100 Hz on
SCHED_FIFO the loop's compute took 12.6 ms (median) against its 10 ms period, so the control
thread (98.5 s of CPU) and the log writer (66 s) took the vCPUs from the receive threads (3 s
each): the service accepted 278 of about 3000 status frames, and both wheels sat in FAULT
(faults 0x7) from the first second to the end, never commanded to brake (3 of 5 runs in one
hour, and CI). The emulator keeps its SCHED_FIFO: the plant must not be starved."""


@pytest.mark.vcan
@pytest.mark.skipif(not _has_vcan(), reason="no vcan0 (no SocketCAN in this kernel)")
def test_landing_traffic_on_socketcan_vcan0(tmp_path: Path) -> None:
    """Function, not timing: over real SocketCAN (the emulator at 100 Hz, the service at 50 Hz:
    ``VM_OPTIONS``), EMA status frames reach the service and none fails a content check (CRC,
    DLC, range, id, node), each wheel's status reaches the control loop, the service commands
    every wheel, every command passes the emulator's content checks, and the service exits
    cleanly with a complete log. How many loops see a fresh status (under 50 ms old)
    is timing, and the VM's varies: 3 loops for one wheel in one CI run on a slow host (loop
    compute median 10.4 ms against the 20 ms period), 84 in another, hundreds in others, so at
    least one a wheel is asserted: the status reaches the loop. So is how many commands the
    emulator accepts (82 and 170 in two CI runs, hundreds in others): more than 10 a wheel is
    asserted. So are the emulator's stale
    and counter-jump rejects: a command the late emulator reads after its age bound, or one
    the stalled service never sent (79 and 2 in one CI run, 0 in others); they are printed,
    not asserted.

    Braking quality and the stop are asserted on the host (udp_multicast and in-process), not
    here. The VM is software-emulated: Python runs 10-30x slower (a plant step takes 250 us
    instead of 8), the emulator falls behind real time and makes up late ticks in bursts, and
    the service's staleness checks fire. Outcomes there measure the VM: runs on two machines
    gave efficiency 0.21 with 0.64 s of lock, and no stop in 120 s with 92 % of ticks late. The
    landing is therefore cut at 15 s of simulated time to bound the run."""
    scenario = tmp_path / "dry-15s.toml"
    scenario.write_text(f'extends = "{SCENARIOS / "dry.toml"}"\nname = "dry-15s"\n'
                        "max_time_s = 15.0\n")
    result = _landing(tmp_path, "socketcan", "vcan0", 100, 420, scenario=str(scenario),
                      options=VM_OPTIONS)
    e = result["emulator"]
    rejects = e["command_rejects"]
    print(f"\nvcan0: {e['commands_accepted']} commands accepted, {rejects['stale']} stale, "
          f"{rejects['counter_jump']} counter jumps, {e['late_ticks']} late emulator ticks")
    for cause in ("bad_crc", "wrong_dlc", "out_of_range", "unknown_id", "unexpected_node",
                  "repeated_counter"):
        assert rejects[cause] == 0, rejects
    (log,) = result["logs"]
    msgs, loss = read_log(log)
    assert loss.complete and len(msgs[TOPIC_LOOP]) > 100
    (counters,) = [m.data["text"] for m in msgs[TOPIC_EVENT] if m.data["source"] == "counters"]
    cpu = [m.data["text"] for m in msgs[TOPIC_EVENT] if m.data["source"] == "cpu"]
    compute_us = sorted(m.data["loop"]["compute_us"] for m in msgs[TOPIC_LOOP])
    print(f"service: {counters}; {cpu}; loop compute median "
          f"{compute_us[len(compute_us) // 2]:.0f} us, max {compute_us[-1]:.0f} us")
    can = dict(item.split("=") for item in counters.split() if item.startswith("can_"))
    assert int(can["can_accepted"]) > 200, counters
    for cause in ("bad_crc", "wrong_dlc", "out_of_range", "unknown_id", "unexpected_node"):
        assert can[f"can_{cause}"] == "0", counters
    records = [m.data for m in msgs[TOPIC_LOOP]]
    n_wheels = len(records[0]["wheels"])
    assert e["commands_accepted"] > 10 * n_wheels, e
    for w in range(n_wheels):
        wheel = [r["wheels"][w] for r in records]
        fresh = [x for x in wheel if x["ema_age_s"] is not None and x["ema_age_s"] < 0.05]
        assert fresh, f"wheel {w}: no loop with a fresh EMA status"
        assert any(x["clamp_force_n"] is not None for x in fresh)
        assert any(x["current_cmd_a"] is not None and x["current_cmd_a"] > 0.0 for x in wheel), \
            f"wheel {w} was never commanded to brake; modes " \
            f"{collections.Counter(x['mode'] for x in wheel)}; aircraft modes " \
            f"{collections.Counter(r['aircraft'].get('mode') for r in records)}; events " \
            f"{[m.data['text'] for m in msgs[TOPIC_EVENT]][:8]}"

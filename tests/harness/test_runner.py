"""``uavbrake demo``, the main job (``./run landing``): the runner lands the service, a process
of its own, against the emulator in this one, and compares the landing with lockstep."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.scenario import load_scenario
from protocols.mcap_log import TOPIC_LOOP, read_log
from service.harness.runner import run_demo
from tests.service.support import REAL_TIME_LOCK_BOUND_S, demo_late_and_ticks, land_in_real_time


@pytest.mark.slow
def test_the_main_job_lands_as_lockstep_does_with_the_service_in_a_process_of_its_own(
        tmp_path: Path) -> None:
    """``uavbrake demo`` as ``./run landing`` runs it: the service a ``uavbrake service``
    process at the product's 500 Hz, the emulator in this one, CAN on unix_dgram: the two
    loops share no interpreter. The margins are for a slow, shared 2-core machine, whose host
    stalls both processes now and then (up to 24 ms measured): 5 % and
    ``REAL_TIME_LOCK_BOUND_S``. A landing is judged once its emulator, the test's physics, ran
    in real time (``land_in_real_time``: landed again only if the host stalled the emulator
    itself). The product's figures (3 %, no lock, misses) are ``uavbrake bench --only
    demo``'s (docs/benchmarks.md)."""
    demo = land_in_real_time(
        lambda attempt: run_demo("dry", None, 0, tmp_path / f"attempt-{attempt}", None,
                                 progress=lambda _line: None),
        demo_late_and_ticks)
    e, ls = demo.emulator, demo.lockstep
    print(f"\ndemo: stop {e.stopping_distance_m:.1f} m (lockstep "
          f"{ls['stopping_distance_m']:.1f} m), lock {e.wheel_lock_time_s:.3f} s, "
          f"{demo.service['deadline_misses']} misses, {e.late_ticks} late emulator ticks")
    assert demo.mode == "processes" and demo.service["exit_status"] == 0
    assert e.stopped and ls["stopped"]
    assert abs(e.stopping_distance_m / ls["stopping_distance_m"] - 1.0) < 0.05
    assert e.wheel_lock_time_s <= REAL_TIME_LOCK_BOUND_S
    # No command fails a content check. A frame may be lost: each unix_dgram node's queue holds
    # net.unix.max_dgram_qlen datagrams (10 by default), 5 loops of commands, so an emulator the
    # host stalls for longer loses frames, as a CAN node that cannot keep up does. A stall that
    # loses max_counter_jump or more of one wheel's commands in a row (16 ms: 8 ticks, 7 of them
    # late) ends in one counter jump for that wheel, and the validator re-synchronises on it
    # (one command refused, protocols/can_codec.py). So a sequence reject needs late ticks.
    rejects = e.command_rejects
    content = {k: v for k, v in rejects.items()
               if k not in ("lost_frames", "counter_jump", "repeated_counter")}
    assert e.commands_accepted > 1000 and sum(content.values()) == 0, rejects
    n_wheels = load_scenario("dry").plant.aircraft.braked_wheels
    assert rejects["counter_jump"] + rejects["repeated_counter"] <= n_wheels * e.late_ticks, \
        (rejects, e.late_ticks)
    assert rejects["lost_frames"] <= 0.01 * e.commands_accepted
    msgs, loss = read_log(demo.log_paths[0])
    assert loss.complete
    loops = msgs[TOPIC_LOOP]
    assert len(loops) == demo.service["loops"]
    modes = {w["mode"] for m in loops for w in m.data["wheels"]}
    assert {"STANDBY", "BRAKING", "LOW_SPEED"} <= modes
    assert (demo.out_dir / "report.md").read_text().count("lockstep") >= 1
    assert (demo.out_dir / "analysis" / "report.html").stat().st_size > 10_000

"""A service stalled mid-braking (the host does not schedule it), in lockstep on a virtual clock:
what the emulated EMAs drive while it is silent, and whether a wheel locks, from the plant's
truth (its motor currents and slip), not the service's view.

Without a command validity the EMAs hold the last command for their own 20 ms timeout; with
``[can] command_validity_s`` = 8 ms they release 8 ms after the last command. A 30 ms stall
locks no wheel either way: a 20 ms hold at the friction peak does not lock (about 40 ms does).
Longer stalls (60 ms and more) lock a wheel after the resume, with and without a validity
(docs/reliability.md, "A stalled service").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.node import EmulatorNode
from plant_emulator.scenario import load_scenario
from service.config import load_service_config, override
from service.daemon.service import Service
from service.harness.in_process import run_landing
from tests.reliability.support import ServiceStall

STALL_S = 0.030
STALL_AT_S = 2.0
"""Plant time of the stall's start [s]: 1.5 s into braking, both wheels at the friction peak."""
PRODUCT = load_service_config()


@pytest.mark.parametrize("validity_s", [0.0, 0.008])
def test_a_stalled_service_leaves_the_emas_holding_for_the_validity_or_the_timeout(
        validity_s: float, tmp_path: Path) -> None:
    stall = ServiceStall(STALL_S)
    released_at_s: list[float | None] = [None, None]
    """Per wheel: time [s] from the stall's start to the first tick whose motor current
    reverses (the EMA drives its release)."""
    max_slip = [0.0, 0.0]

    def on_tick(node: EmulatorNode, service: Service) -> None:
        now_s = service.clock_s()
        if node.plant.t_s >= STALL_AT_S:
            stall.start(now_s)
        assert node.settings.command_timeout_s == 0.02
        if stall.window_s is None or now_s - stall.window_s[0] > STALL_S:
            return
        for w, current_a in enumerate(node.plant.motor_current_a):
            max_slip[w] = max(max_slip[w], node.plant.slip[w])
            if current_a < 0.0 and released_at_s[w] is None:
                released_at_s[w] = now_s - stall.window_s[0]

    cfg = override(PRODUCT, can={"command_validity_s": validity_s})
    run = run_landing(load_scenario("dry"), cfg, tmp_path, seed=1, on_tick=on_tick,
                      wrap_service=stall.install, virtual_time=True)
    hold_s = validity_s or 0.02
    print(f"\nvalidity {validity_s * 1e3:.0f} ms: released {released_at_s} s into the "
          f"{STALL_S * 1e3:.0f} ms stall, max slip in it {max_slip}, lock "
          f"{run.emulator.wheel_lock_time_s:.3f} s, stop {run.emulator.stopping_distance_m:.2f} m")
    assert run.counters.overruns >= round(STALL_S * cfg.loop.rate_hz) - 1  # it did stall
    for released in released_at_s:
        # Held until the validity (or the timeout) has passed, released within 4 ms after it.
        assert released is not None and hold_s < released <= hold_s + 0.004
    assert run.emulator.stopped
    assert run.emulator.wheel_lock_time_s == 0.0
    assert max(max_slip) < cfg.pipeline.lock_protection_slip

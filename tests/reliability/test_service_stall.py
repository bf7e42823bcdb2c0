"""A service stalled mid-braking (the host does not schedule it), in lockstep on a virtual clock:
what the emulated EMAs drive while it is silent, and whether a wheel locks, from the plant's
truth (its motor currents and slip), not the service's view.

Without a command validity the EMAs hold the last command for their own 20 ms timeout; with
``[can] command_validity_s`` = 8 ms they release 8 ms after the last command. A 30 ms stall
locks no wheel either way: a 20 ms hold at the friction peak does not lock (about 40 ms does).
After a stall the loop re-enters from what is measured (``WheelController.resume``): stalls
that locked a wheel when it went on from the state it held lock none (docs/reliability.md,
"A stalled service").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.node import EmulatorNode, EmulatorResult
from plant_emulator.scenario import load_scenario
from service.config import ServiceConfig, load_service_config, override
from service.daemon.service import Service
from service.harness.in_process import run_landing
from service.harness.stall import ServiceStall, without_reentry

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


LOCKED_WITHOUT_REENTRY = [("dry", 0.056, 5.78), ("wet", 0.055, 8.14)]
"""(scenario, stall [s], plant time [s]): stalls that locked a wheel when the loop went on
from the state it held (28 and 32 ms, seed 1), both near the end of braking where the hold's
force came back at full current, with the reference speed 0.4 m/s fast."""


@pytest.mark.parametrize(("scenario", "stall_s", "at_s"), LOCKED_WITHOUT_REENTRY)
def test_after_a_stall_the_loop_re_enters_from_what_is_measured_without_a_lock(
        scenario: str, stall_s: float, at_s: float, tmp_path: Path) -> None:
    """With the shipped re-entry (``reentry_ramp_s``) the same stall locks no wheel and the
    stop is within 1 % of the landing without one; with it off the wheel locks, so the
    stall is one that needs it."""

    def land(cfg: ServiceConfig, stall: ServiceStall | None, name: str) -> EmulatorResult:
        def on_tick(node: EmulatorNode, service: Service) -> None:
            if stall is not None and node.plant.t_s >= at_s:
                stall.start(service.clock_s())

        (tmp_path / name).mkdir()
        return run_landing(load_scenario(scenario), cfg, tmp_path / name, seed=1,
                           on_tick=on_tick, virtual_time=True,
                           wrap_service=stall.install if stall else None).emulator

    free = land(PRODUCT, None, "free")
    shipped = land(PRODUCT, ServiceStall(stall_s), "shipped")
    held = land(without_reentry(PRODUCT, tmp_path), ServiceStall(stall_s), "held")
    print(f"\n{scenario} {stall_s * 1e3:.0f} ms at {at_s} s: without a stall "
          f"{free.stopping_distance_m:.2f} m; re-entry {shipped.stopping_distance_m:.2f} m, "
          f"lock {shipped.wheel_lock_time_s:.3f} s; none {held.stopping_distance_m:.2f} m, "
          f"lock {held.wheel_lock_time_s:.3f} s")
    assert free.wheel_lock_time_s == 0.0 and shipped.stopped
    assert shipped.wheel_lock_time_s == 0.0
    assert shipped.stopping_distance_m < 1.01 * free.stopping_distance_m
    assert held.wheel_lock_time_s > 0.0

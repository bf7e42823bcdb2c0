"""Landings back to back on one service. The long soak (50 landings beside a CPU hog on every
core) is ``uavbrake bench --only soak``; here: its quick variant without the hog, across
processes in real time, with margins for a shared 2-core host; and, in lockstep, that a service
lands its next aircraft as a fresh service would."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from plant_emulator.scenario import load_scenario
from service.bench import soak
from service.config import ServiceConfig, load_service_config
from service.harness.in_process import run_landing
from tests.reliability.back_to_back import land_back_to_back
from tests.service.support import REAL_TIME_LOCK_BOUND_S, rig_on_time

STOP_MARGIN = 0.05
"""Stop within 5 % of lockstep in real time, the main-job test's margin for a shared host."""


@pytest.mark.slow
def test_short_soak_across_processes_lands_every_time_with_complete_logs() -> None:
    # A short directory: the unix_dgram bus's socket paths must fit in 107 bytes.
    with tempfile.TemporaryDirectory(prefix="uavbrake-soak-test-") as tmp:
        result = soak.soak(soak.QUICK_LANDINGS, hog=False, work=Path(tmp))
    print(f"\nsoak: { {k: v for k, v in result.items() if k != 'per_landing'} }")
    for d in result["per_landing"]:
        print(f"  {d['scenario']} seed {d['seed']}: x{d['stop_ratio_to_lockstep']:.3f}, lock "
              f"{d['wheel_lock_time_s']:.3f} s, misses {d['deadline_misses']} of {d['loops']}, "
              f"late ticks {d['emulator_late_ticks']}, RSS {d['service_rss_mb']:.1f} MB")
    assert result["service_exit"] == 0
    assert result["landings"] == soak.QUICK_LANDINGS and result["all_stopped"]
    assert result["logs_complete"], result["log"]
    assert all(d["log_complete"] and d["loops"] > 0 for d in result["per_landing"])
    # The stop and the lock are judged on the landings whose emulator ran the plant in real
    # time (tests/service/support.py, RIG_LATE_FRACTION_MAX); the rest measured the host.
    judged = [d for d in result["per_landing"]
              if rig_on_time(d["emulator_late_ticks"], d["emulator_ticks"])]
    for d in judged:
        assert abs(d["stop_ratio_to_lockstep"] - 1.0) < STOP_MARGIN, d
        assert d["wheel_lock_time_s"] <= REAL_TIME_LOCK_BOUND_S, d
    if not judged:
        pytest.skip("the host stalled the emulator in every landing (ticks made up late: "
                    + ", ".join(f"{d['emulator_late_ticks']} of {d['emulator_ticks']}"
                                for d in result["per_landing"]) + "): no stop to judge here")


@pytest.mark.parametrize("first, second", [("dry", "light")])
def test_a_service_lands_its_next_aircraft_as_a_fresh_service_would(
        first: str, second: str, tmp_path: Path) -> None:
    """One service, ``first`` then ``second``, in lockstep: the second stops where a fresh
    service's does (light after dry without the re-arm: 132.6 m and a 22 ms lock, against
    127.0 m and none)."""
    cfg: ServiceConfig = load_service_config()
    (_, again), counters = land_back_to_back([load_scenario(first), load_scenario(second)],
                                             cfg, tmp_path / "back-to-back")
    fresh = run_landing(load_scenario(second), cfg, tmp_path / "fresh", virtual_time=True)
    print(f"\n{second} after {first}: {again.stopping_distance_m:.3f} m, lock "
          f"{again.wheel_lock_time_s:.3f} s; fresh: {fresh.emulator.stopping_distance_m:.3f} m")
    assert counters.loops > 0
    assert again.stopped and again.wheel_lock_time_s == 0.0
    assert again.stopping_distance_m == pytest.approx(fresh.emulator.stopping_distance_m,
                                                      rel=1e-3)

"""``uavbrake bench --only stall``: one stall of the service's loop per landing, in lockstep.

The in-the-loop harness on a virtual clock (the service and the emulator, the same code and
bytes as in real time, ``run_landing(virtual_time=True)``), with ``ServiceStall``: at an instant
drawn uniformly over the braking of the same landing without a stall, the service runs no loop
for a time drawn uniformly from ``STALL_MS``; the EMAs hold its last command for their 20 ms
timeout, then release. Each landing in each of ``VARIANTS``: the shipped re-entry
(``reentry_ramp_s``); it off (``reentry_ramp_s = 0``, the loop going on from the state it
held); the re-entry with an EMA command validity (``[can] command_validity_s``), so that the
EMAs release ``VALIDITY_S`` into the stall instead of holding its last command for 20 ms. Each
against the same landing without a stall. The plant's truth judges: its lock time and stopping
distance.
"""

from __future__ import annotations

import os
import random
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

SCENARIOS = ("dry", "wet", "snow")
LANDINGS = 50
QUICK_LANDINGS = 3
STALL_MS = (10.0, 60.0)
DRAW_SEED = 2026
"""Seed of the stalls' lengths and instants (reported)."""
LANDING_SEED = 0
"""The landings' own seed (sensor noise)."""
VALIDITY_S = 0.008
VARIANTS = {"reentry": (True, 0.0), "no_reentry": (False, 0.0),
            "reentry_validity_8ms": (True, VALIDITY_S)}
"""Key: (re-entry on, EMA command validity [s])."""


def _land(job: tuple[str, float, float, str]) -> dict[str, Any]:
    """One landing: ``job`` = (scenario, stall [s] (0: none), its plant time [s], variant)."""
    from plant_emulator.scenario import load_scenario
    from service.config import load_service_config, override
    from service.core.modes import Mode
    from service.harness.in_process import run_landing
    from service.harness.stall import ServiceStall, without_reentry

    name, stall_s, at_s, variant = job
    reentry, validity_s = VARIANTS[variant]
    cfg = override(load_service_config(), can={"command_validity_s": validity_s})
    stall = ServiceStall(stall_s)
    braking_s: list[float] = []

    def on_tick(node: Any, service: Any) -> None:
        if stall_s > 0.0 and node.plant.t_s >= at_s:
            stall.start(service.clock_s())
        if service.pipeline.modes[0] == Mode.BRAKING:
            braking_s.append(node.plant.t_s)

    with tempfile.TemporaryDirectory(prefix="uavbrake-stall-") as tmp:
        if not reentry:
            cfg = without_reentry(cfg, Path(tmp))
        run = run_landing(load_scenario(name), cfg, Path(tmp), seed=LANDING_SEED,
                          on_tick=on_tick, wrap_service=stall.install, virtual_time=True)
    e = run.emulator
    return {"scenario": name, "stall_ms": stall_s * 1e3, "at_s": at_s, "variant": variant,
            "lock_s": float(e.wheel_lock_time_s), "stop_m": float(e.stopping_distance_m),
            "stopped": bool(e.stopped),
            "braking_s": [braking_s[0], braking_s[-1]] if braking_s else None}


def run(quick: bool, workers: int | None = None, scenarios: tuple[str, ...] = SCENARIOS,
        landings: int | None = None) -> dict[str, Any]:
    """The section's JSON: per scenario, with and without the re-entry, the locks and the mean
    stop against the landing without a stall, and every landing (``landings`` per scenario,
    default ``LANDINGS``, ``QUICK_LANDINGS`` with ``quick``)."""
    n = landings or (QUICK_LANDINGS if quick else LANDINGS)
    pool = ProcessPoolExecutor(max_workers=workers or min(2, os.cpu_count() or 1))
    out: dict[str, Any] = {"landings_per_scenario": n, "stall_ms": list(STALL_MS),
                           "draw_seed": DRAW_SEED, "landing_seed": LANDING_SEED,
                           "scenarios": {}}
    with pool:
        bases = dict(zip(scenarios, pool.map(_land, [(s, 0.0, 0.0, "reentry")
                                                      for s in scenarios]),
                         strict=True))
        rng = random.Random(DRAW_SEED)
        jobs: list[tuple[str, float, float, str]] = []
        for name in scenarios:
            start_s, end_s = bases[name]["braking_s"]
            for _ in range(n):
                stall_s = rng.uniform(*STALL_MS) * 1e-3
                at_s = rng.uniform(start_s, end_s)
                jobs += [(name, stall_s, at_s, v) for v in VARIANTS]
        rows: list[dict[str, Any]] = []
        for row in pool.map(_land, jobs, chunksize=1):
            rows.append(row)
            print(f"stall: {len(rows)}/{len(jobs)} {row['scenario']} "
                  f"{row['stall_ms']:.0f} ms at {row['at_s']:.2f} s "
                  f"{row['variant']}: {row['stop_m']:.1f} m"
                  + (f" lock {row['lock_s']:.3f} s" if row["lock_s"] > 0 else ""),
                  file=sys.stderr, flush=True)
    for name in scenarios:
        base = bases[name]
        entry: dict[str, Any] = {"stop_without_stall_m": base["stop_m"],
                                 "lock_without_stall_s": base["lock_s"],
                                 "braking_s": base["braking_s"]}
        for key in VARIANTS:
            mine = [r for r in rows if r["scenario"] == name and r["variant"] == key]
            mean_m = sum(r["stop_m"] for r in mine) / len(mine)
            entry[key] = {
                "locks": sum(1 for r in mine if r["lock_s"] > 0.0),
                "lock_max_s": max(r["lock_s"] for r in mine),
                "mean_stop_m": mean_m,
                "mean_stop_ratio": mean_m / base["stop_m"],
                "worst_stop_ratio": max(r["stop_m"] for r in mine) / base["stop_m"],
                "all_stopped": all(r["stopped"] for r in mine),
                "landings": [{k: r[k] for k in ("stall_ms", "at_s", "lock_s", "stop_m")}
                             for r in mine]}
        out["scenarios"][name] = entry
    return out

"""``uavbrake bench --only demo``: the main job (``uavbrake demo``, so ``./run landing``) back to
back on ``dry``, each run against the lockstep simulator on the same scenario and seed. Per run:
the stop's ratio to lockstep, the wheel lock, and the service's deadline misses (a loop whose
work ends after its next deadline, as the daemon counts it).

``stall_ms``: each run's service pauses its control thread once for that long (``[loop]
inject_stall_s``), at an instant drawn uniformly over the middle 80 % of the lockstep twin's
braking (``STALL_DRAW_SEED``), reported with the run; the lockstep twin has no stall."""

from __future__ import annotations

import random
import tempfile
from pathlib import Path
from typing import Any

from service.harness.runner import run_demo

RUNS = 10
"""Landings in a full run."""
QUICK_RUNS = 2
"""Landings with ``--quick``."""
SCENARIO = "dry"
STALL_DRAW_SEED = 28
"""Seed of the injected stalls' instants."""


def run(quick: bool, mode: str = "processes", stall_ms: float | None = None) -> dict[str, Any]:
    """The bench section: ``RUNS`` (``QUICK_RUNS``) demos in ``mode``, one after the other."""
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate
    from service.core.modes import Mode

    runs: list[dict[str, Any]] = []
    rng = random.Random(STALL_DRAW_SEED)
    braking_s = 0.0
    if stall_ms:
        twin = simulate(load_scenario(SCENARIO), record_state=False)
        braking = twin.trace["mode"][:, 0] == Mode.BRAKING
        braking_s = float(twin.metrics["stopping_time_s"]
                          - twin.trace["t_s"][braking.argmax()])
    with tempfile.TemporaryDirectory(prefix="uavbrake-demo-bench-") as tmp:
        for i in range(QUICK_RUNS if quick else RUNS):
            settings: list[str] = []
            after_s = None
            if stall_ms:
                after_s = rng.uniform(0.1, 0.9) * braking_s
                settings = [f"loop.inject_stall_s={stall_ms * 1e-3}",
                            f"loop.inject_stall_after_s={after_s}"]
            demo = run_demo(SCENARIO, None, 0, Path(tmp) / f"run{i}", None,
                            progress=lambda _line: None, settings=settings, mode=mode)
            e, ls, service = demo.emulator, demo.lockstep, demo.service
            loops = service["loops"] or 0
            misses = service["deadline_misses"] or 0
            runs.append({
                "stop_ratio_to_lockstep": e.stopping_distance_m / ls["stopping_distance_m"],
                "stopping_distance_m": e.stopping_distance_m,
                "lockstep_stopping_distance_m": ls["stopping_distance_m"],
                "wheel_lock_time_s": e.wheel_lock_time_s,
                "deadline_misses": misses, "loops": loops,
                "deadline_misses_pct": 100.0 * misses / loops if loops else None,
                "skipped_ticks": service["overruns"],
                "max_lateness_us": service["max_lateness_us"],
                "emulator_late_ticks": e.late_ticks,
                "stall_ms": stall_ms or 0.0, "stall_after_braking_began_s": after_s})
    ratios = [r["stop_ratio_to_lockstep"] for r in runs]
    misses_pct = [r["deadline_misses_pct"] for r in runs if r["deadline_misses_pct"] is not None]
    return {"scenario": SCENARIO, "mode": mode, "stall_ms": stall_ms or 0.0, "runs": runs,
            "all_within_3pct_of_lockstep": all(abs(r - 1.0) <= 0.03 for r in ratios),
            "no_lock_in_any": all(r["wheel_lock_time_s"] == 0.0 for r in runs),
            "worst_stop_ratio": max(ratios, key=lambda r: abs(r - 1.0)),
            "max_deadline_misses_pct": max(misses_pct) if misses_pct else None}

"""``uavbrake bench --only demo``: the main job (``uavbrake demo``, so ``./run landing``) back to
back on ``dry``, each run against the lockstep simulator on the same scenario and seed. Per run:
the stop's ratio to lockstep, the wheel lock, and the service's deadline misses (a loop whose
work ends after its next deadline, as the daemon counts it)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from service.harness.runner import run_demo

RUNS = 10
"""Landings in a full run."""
QUICK_RUNS = 2
"""Landings with ``--quick``."""
SCENARIO = "dry"


def run(quick: bool, mode: str = "processes") -> dict[str, Any]:
    """The bench section: ``RUNS`` (``QUICK_RUNS``) demos in ``mode``, one after the other."""
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="uavbrake-demo-bench-") as tmp:
        for i in range(QUICK_RUNS if quick else RUNS):
            demo = run_demo(SCENARIO, None, 0, Path(tmp) / f"run{i}", None,
                            progress=lambda _line: None, mode=mode)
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
                "emulator_late_ticks": e.late_ticks})
    ratios = [r["stop_ratio_to_lockstep"] for r in runs]
    misses_pct = [r["deadline_misses_pct"] for r in runs if r["deadline_misses_pct"] is not None]
    return {"scenario": SCENARIO, "mode": mode, "runs": runs,
            "all_within_3pct_of_lockstep": all(abs(r - 1.0) <= 0.03 for r in ratios),
            "no_lock_in_any": all(r["wheel_lock_time_s"] == 0.0 for r in runs),
            "worst_stop_ratio": max(ratios, key=lambda r: abs(r - 1.0)),
            "max_deadline_misses_pct": max(misses_pct) if misses_pct else None}

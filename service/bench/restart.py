"""Benchmark of the warm standby (docs/service.md#warm-standby): the primary SIGKILLed mid-braking
with a standby waiting, in a private network namespace (as root), ``LANDINGS`` times (``--quick``:
2), each a fresh dry landing. Per landing: from the kill to the standby's first BRAKING loop (the
loop whose EMA commands brake again), the stop, the lock, and whether the killed primary's log
is complete up to the kill; and the worst."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from protocols.mcap_log import read_log
from service.harness import namespaces
from service.harness.takeover import run_in_namespace, takeover_s

LANDINGS = 10
KILL_AFTER_S = 4.5
"""After the emulator starts [s]: mid-braking (braking runs from about 1 to 7 s)."""


def run(quick: bool) -> dict[str, Any]:
    why_not = namespaces.unavailable("-n")
    if why_not is not None:
        return {"skipped": f"unshare -n: {why_not}"}
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate

    lockstep_m = float(simulate(load_scenario("dry"), record_state=False)
                       .metrics["stopping_distance_m"])
    landings: list[dict[str, Any]] = []
    times: list[float] = []
    for k in range(2 if quick else LANDINGS):
        with tempfile.TemporaryDirectory() as tmp:
            result = run_in_namespace(Path(tmp) / f"landing-{k}", KILL_AFTER_S)
            e = result.get("emulator") or {}
            times.append(takeover_s(result))
            killed_complete = all(read_log(p)[1].complete for p in result["primary_logs"])
            landings.append({"takeover_s": times[-1], "killed_log_complete": killed_complete,
                             "stopped": e.get("stopped"),
                             "stopping_distance_m": e.get("stopping_distance_m"),
                             "stop_vs_lockstep": (e["stopping_distance_m"] / lockstep_m - 1.0
                                                  if e.get("stopping_distance_m") else None),
                             "wheel_lock_time_s": e.get("wheel_lock_time_s"),
                             "standby_logged_before_kill": bool(
                                 result["standby_logs_before_kill"])})
    return {"side": "real time, three processes", "landings": landings,
            "lockstep_stopping_distance_m": lockstep_m,
            "takeover_s_max": max(times), "takeover_s_min": min(times),
            "locks": sum(1 for x in landings if (x["wheel_lock_time_s"] or 0.0) > 0.0),
            "killed_logs_complete": all(x["killed_log_complete"] for x in landings)}


def summary(result: dict[str, Any]) -> list[str]:
    if "skipped" in result:
        return [f"  skipped: {result['skipped']}"]
    return [f"  warm standby: {len(result['landings'])} SIGKILLs of the primary mid-braking, "
            f"braking again {result['takeover_s_min'] * 1e3:.0f}-"
            f"{result['takeover_s_max'] * 1e3:.0f} ms after each, {result['locks']} with a lock, "
            f"killed logs {'complete' if result['killed_logs_complete'] else 'INCOMPLETE'}"]

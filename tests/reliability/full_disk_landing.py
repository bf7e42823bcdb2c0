"""One in-process landing whose log directory is a tiny filesystem (mounted by the caller, see
test_process_faults.py); prints one JSON object about logging and control.

    python -m tests.reliability.full_disk_landing LOG_DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from plant_emulator.scenario import load_scenario
from protocols.mcap_log import TOPIC_LOOP, read_log
from service.config import load_service_config, override
from service.harness.in_process import run_landing
from tests.reliability.conftest import RELIABILITY_RATE_HZ


def main() -> int:
    cfg = override(load_service_config(), loop={"rate_hz": RELIABILITY_RATE_HZ})
    run = run_landing(load_scenario("dry"), cfg, Path(sys.argv[1]), seed=5)
    assert run.service.log is not None
    health = run.service.log.health()
    msgs, loss = read_log(run.log_paths[0])
    recovered = len(msgs.get(TOPIC_LOOP, []))
    print(json.dumps({
        "degraded": health.degraded, "error": health.error,
        "records_lost": health.records_lost,
        "log_degraded_raised": run.counters.fault_onsets.get("LOG_DEGRADED", 0),
        "event_sent": any("fault LOG_DEGRADED" in line for _, line in run.events),
        "stopped": run.emulator.stopped, "wheel_lock_time_s": run.emulator.wheel_lock_time_s,
        "loops": run.counters.loops, "recovered_loops": recovered,
        "loops_after_degraded": run.counters.loops - recovered,
        "log_truncated": loss.truncated,
        "stopping_distance_m": run.emulator.stopping_distance_m,
        "deadline_misses": run.counters.deadline_misses, "late_ticks": run.emulator.late_ticks,
        "events": [line for _, line in run.events][:40]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

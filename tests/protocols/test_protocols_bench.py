"""The benchmark runs quickly and returns the figures the lead prints (not a performance test)."""

from __future__ import annotations

import json
import time

from protocols.bench import run


def test_quick_bench_is_fast_and_json_able() -> None:
    start_s = time.perf_counter()
    figures = run(quick=True)
    assert time.perf_counter() - start_s < 5.0
    json.dumps(figures)
    for group in ("can", "mavlink", "loop_record"):
        assert all(value > 0 for value in figures[group].values()), group
    assert figures["log_500hz_2wheels_zstd"]["loop_only_bytes_per_min"] > 100_000
    assert figures["can_bus_load_worst_case"]["500hz_2wheels_500kbps"] < 0.5

"""tlog and candump -L captures import into the same analysis, as far as their signals go."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.analysis.analyze import analyze
from service.analysis.log_import import load_trace
from tests.analysis.support import GOLDEN_LOG, golden_records, write_candump, write_tlog


def test_tlog_gives_the_landing_metrics_at_the_telemetry_rate(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    n = write_tlog(path, garbage=b"\xfd\x01\x02garbage")
    log = analyze([path], tmp_path / "out")["logs"][0]
    mcap = analyze([GOLDEN_LOG], None)["logs"][0]["metrics"]
    m, h = log["metrics"], log["health"]
    assert log["source"] == "tlog"
    # the garbage looks like a MAVLink 2 header and swallows the next frame, no more
    assert n - 1 <= h["loop_records"] <= n
    assert m["stopped"]
    # the reference speed follows the truth to within its estimation error
    assert m["stopping_time_s"] == pytest.approx(mcap["stopping_time_s"], rel=0.03)
    assert m["stopping_distance_m"] == pytest.approx(mcap["stopping_distance_m"], rel=0.05)
    assert "braking_efficiency" in m["metrics_unavailable"]
    assert "commanded current" in m["metrics_basis"]
    assert h["mavlink_parse"]["bad_data"] >= 1
    assert any("test warning" in f["faults"][0] for f in h["fault_timeline"])


def test_candump_gives_current_metrics_and_can_rejects(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    frames = write_candump(path, corrupt_index=10)
    trace = load_trace(path)
    _, records = golden_records()
    assert trace.kind == "candump" and len(trace.t_s) == len(records)
    measured = np.array([[w["motor_current_a"] for w in r["wheels"]] for r in records])
    # 12.5 mA resolution on the wire; the corrupted frame holds the previous value
    assert np.nanmax(np.abs(trace.wheels["motor_current_a"][1:] - measured[1:])) < 0.5
    log = analyze([path], None)["logs"][0]
    m, h = log["metrics"], log["health"]
    t = np.array([r["t_s"] for r in records])
    energy = float(np.sum(np.sum(measured[:-1] ** 2, axis=1) * np.diff(t)))
    assert m["control_energy_a2s"] == pytest.approx(energy, rel=0.01)
    assert "stopping_distance_m" in m["metrics_unavailable"]
    assert h["can_rejects"]["bad_crc"] == 1
    assert h["can_rejects"]["accepted"] == frames // 2 - 1
    assert h["can_rejects_ema_side"]["accepted"] == frames // 2
    assert h["command_interval_us"]["p50"] == pytest.approx(8000.0, rel=1e-3)

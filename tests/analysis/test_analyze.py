"""analyze: golden file, agreement with the simulator, damaged logs, comparison, health."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plant_emulator.scenario import available, load_scenario
from plant_emulator.sim import plant_summary
from protocols.mcap_log import read_log
from service.analysis.analyze import METRIC_KEYS, analyze, comparison_rows, json_safe
from service.analysis.log_import import load_trace
from service.analysis.trace import plant_from_summary, trace_from_messages
from tests.analysis.support import (
    GOLDEN_LOG,
    GOLDEN_SIM_JSON,
    GOLDEN_SUMMARY,
    golden_records,
    write_daemon_like_log,
    write_rechunked,
)

GOLDEN_TOLERANCE = 1e-9
"""Relative: the golden summary is recomputed from the same bytes; only numpy's summation
order (a version change) may move the last digits."""
SIM_AGREEMENT = 0.01
"""analyze vs ``sim --json``: 1 %. Slip, speed and position come from the same truth; the
current is the logged sensor reading (50 mA noise), not the plant's internal current."""


def _golden_view(summary: dict[str, Any]) -> dict[str, Any]:
    """What the golden file pins: every metric and the health figures of a sim log."""
    log = summary["logs"][0]
    h = log["health"]
    return {"metrics": log["metrics"], "source": log["source"], "scenario": log["scenario"],
            "controller": log["controller"], "gains": log["gains"],
            "controller_state_keys": log["controller_state_keys"],
            "health": {k: h[k] for k in ("loop_records", "duration_s", "missing_loop_records",
                                         "timing", "can_rejects", "mavlink_rejects",
                                         "mode_timeline", "fault_timeline", "loss")}}


def _close(actual: Any, expected: Any, rel: float, where: str = "") -> None:
    if isinstance(expected, dict):
        assert set(actual) == set(expected), where
        for k in expected:
            _close(actual[k], expected[k], rel, f"{where}.{k}")
    elif isinstance(expected, list):
        assert len(actual) == len(expected), where
        for k, (a, e) in enumerate(zip(actual, expected, strict=True)):
            _close(a, e, rel, f"{where}[{k}]")
    elif isinstance(expected, float) and not isinstance(expected, bool):
        assert actual == pytest.approx(expected, rel=rel, abs=1e-12), where
    else:
        assert actual == expected, where


def test_golden_log_produces_the_committed_summary(tmp_path: Path) -> None:
    report = analyze([GOLDEN_LOG], tmp_path)
    view = _golden_view(report)
    if os.environ.get("UAVBRAKE_REGENERATE_GOLDEN"):
        GOLDEN_SUMMARY.write_text(json.dumps(view, indent=2) + "\n")
    _close(view, json.loads(GOLDEN_SUMMARY.read_text()), GOLDEN_TOLERANCE)
    # the report is written, and the HTML carries its images inside
    files = report["files"]
    assert {Path(p).name for p in files["plots"]} >= {
        "speed.png", "distance.png", "slip.png", "tracking.png", "current_force.png"}
    html = Path(files["report_html"]).read_text()
    assert html.count("data:image/png;base64,") == len(files["plots"])
    assert json.loads(Path(files["summary"]).read_text())["logs"][0]["label"] == "golden-short"


def _assert_agrees(metrics: dict[str, Any], sim: dict[str, Any]) -> None:
    for key in METRIC_KEYS:
        expected, actual = sim[key], metrics[key]
        if isinstance(expected, bool) or key == "controller_steps":
            assert actual == expected, key
        else:
            assert actual == pytest.approx(expected, rel=SIM_AGREEMENT, abs=1e-9), key


def test_metrics_match_the_committed_sim_json() -> None:
    metrics = analyze([GOLDEN_LOG], None)["logs"][0]["metrics"]
    _assert_agrees(metrics, json.loads(GOLDEN_SIM_JSON.read_text()))


def test_metrics_match_a_live_sim_json(dry_ice_patch_log: tuple[Path, dict],
                                       dry_ice_patch_summary: dict) -> None:
    _, sim = dry_ice_patch_log
    metrics = dry_ice_patch_summary["metrics"]
    _assert_agrees(metrics, sim)
    assert metrics["wheel_lock_time_s"] > 0.1  # the ice locks the wheels: the metric is live
    assert metrics["metrics_basis"].startswith("truth")


def test_truncated_mid_chunk_log_is_analysed_as_far_as_it_goes(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    chunks = write_rechunked(whole)
    assert len(chunks) >= 4
    start, length, first_lost_ns = chunks[len(chunks) // 2]
    cut = tmp_path / "crash.mcap"
    cut.write_bytes(whole.read_bytes()[:start + length // 2])  # a crash in mid-chunk
    _, records = golden_records()
    expected_loops = sum(1 for r in records if round(r["t_s"] * 1e9) < first_lost_ns)
    report = analyze([cut], tmp_path / "out")
    log = report["logs"][0]
    loss = log["health"]["loss"]
    assert loss["truncated"] and not loss["complete"]
    assert loss["bytes_unread"] == length // 2
    assert log["health"]["loop_records"] == expected_loops
    assert log["metrics"]["stopped"] is False  # the stop was in the lost part
    assert log["metrics"]["stopping_distance_m"] > 0  # measured as far as it goes
    md = Path(report["files"]["report_md"]).read_text()
    assert "the file ends before its footer" in md
    assert f"recovered {loss['messages_recovered']} messages" in md


def test_two_logs_side_by_side(tmp_path: Path, dry_ice_patch_log: tuple[Path, dict]) -> None:
    report = analyze([GOLDEN_LOG, dry_ice_patch_log[0], GOLDEN_LOG], tmp_path)
    labels = [s["label"] for s in report["logs"]]
    assert labels == ["golden-short#1", "dry-ice-patch", "golden-short#3"]
    rows = comparison_rows(report["logs"])
    assert rows[0][1:] == labels
    by_name = {r[0]: r[1:] for r in rows}
    assert by_name["scenario"] == ["golden-short", "dry-ice-patch", "golden-short"]
    assert by_name["stop distance [m]"][0] == by_name["stop distance [m]"][2]
    assert by_name["stop distance [m]"][0] != by_name["stop distance [m]"][1]
    html = Path(report["files"]["report_html"]).read_text()
    assert all(f"<th>{label}</th>" in html for label in labels)


def test_flight_log_health_timing_losses_rejects_and_timelines(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    expected = write_daemon_like_log(path)
    log = analyze([path], None)["logs"][0]
    h, m = log["health"], log["metrics"]
    assert log["source"] == "service"
    assert m["metrics_basis"].startswith("logged")
    assert math.isnan(m["braking_efficiency"] if m["braking_efficiency"] is not None
                      else math.nan)
    assert "braking_efficiency" in m["metrics_unavailable"]
    assert m["stopped"] and m["stopping_distance_m"] > 0
    assert h["loop_records"] == expected["loops"]
    assert h["missing_loop_records"] == expected["missing"]
    assert h["deadline_misses"] == expected["deadline_misses"]
    assert h["lateness_us"]["max"] == pytest.approx(12000.0)
    assert h["can_rejects"]["accepted"] == 1
    assert h["can_rejects"]["bad_crc"] == 1
    assert h["can_rejects"]["unexpected_node"] == 1
    assert h["mavlink_rejects"]["accepted"] == 1
    assert h["mavlink_rejects"]["garbage_bytes"] == 7
    faults = [f for f in h["fault_timeline"] if f["source"] == "loop"]
    assert faults[0]["faults"] == ["EMA_STATUS_STALE"] and faults[1]["faults"] == ["none"]
    assert any("BRAKING -> FAULT" in f["faults"][0] for f in h["fault_timeline"])
    assert {"wheel": 0, "from": "STANDBY", "to": "BRAKING"}.items() <= \
        next(e for e in h["mode_timeline"] if e["to"] == "BRAKING").items()


@pytest.mark.parametrize("name", available())
def test_plant_from_summary_inverts_plant_summary(name: str) -> None:
    plant = load_scenario(name).plant
    summary = json.loads(json.dumps(json_safe(plant_summary(plant))))  # as the log has it
    assert plant_from_summary(summary) == plant


@pytest.mark.parametrize("workers", [1, 2])
def test_chunk_index_reader_equals_the_recovering_reader(tmp_path: Path, workers: int) -> None:
    path = tmp_path / "chunked.mcap"
    write_rechunked(path)
    fast = load_trace(path, workers=workers)
    messages, loss = read_log(path)
    slow = trace_from_messages(messages, loss, str(path))
    assert fast.loss["reader"].startswith("chunk index") and fast.loss["complete"]
    assert slow.loss["reader"].startswith("read_log")
    np.testing.assert_array_equal(fast.t_s, slow.t_s)
    for key in slow.wheels:
        np.testing.assert_array_equal(fast.wheels[key], slow.wheels[key])
    for key in slow.state:
        np.testing.assert_array_equal(fast.state[key], slow.state[key])
    assert fast.truth is not None and slow.truth is not None
    np.testing.assert_array_equal(fast.truth["slip"], slow.truth["slip"])
    np.testing.assert_array_equal(fast.mode, slow.mode)
    assert fast.run == slow.run
    assert fast.loss["messages_recovered"] == slow.loss["messages_recovered"]
    assert fast.loss["messages_by_topic"] == slow.loss["messages_by_topic"]


def test_damage_inside_a_chunk_falls_back_to_the_recovering_reader(tmp_path: Path) -> None:
    path = tmp_path / "chunked.mcap"
    chunks = write_rechunked(path)
    data = bytearray(path.read_bytes())
    start, length, _ = chunks[1]
    data[start + length // 2] ^= 0xFF  # one flipped byte: the chunk's CRC fails
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    log = analyze([damaged], None)["logs"][0]
    loss = log["health"]["loss"]
    assert loss["reader"].startswith("read_log") and loss["damaged_records"] == 1
    assert not loss["complete"] and not loss["truncated"]
    assert log["health"]["missing_loop_records"] > 0  # the damaged chunk's loops
    assert any("chunk-index reader failed" in n for n in log["notes"])

"""replay: the producing controller reproduces the log; other gains and controllers do not."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocols.errors import ConfigError
from service.analysis.analyze import METRIC_KEYS
from service.analysis.log_import import load_trace
from service.analysis.replay import REPRODUCTION_TOLERANCE_A, replay_closed_loop, replay_open_loop
from tests.analysis.support import GOLDEN_LOG, write_tlog


def test_same_controller_and_gains_reproduce_the_commands(
        dry_ice_patch_log: tuple[Path, dict]) -> None:
    trace = load_trace(dry_ice_patch_log[0])
    result = replay_open_loop(trace, "pid")
    assert result["reproduces_log"]
    for wheel in result["wheels"]:
        assert wheel["steps"] > 1000
        assert wheel["max_abs_difference_a"] <= REPRODUCTION_TOLERANCE_A
        # locked-wheel protection released the wheel on the ice: those loops are not stepped
        assert wheel["lock_release_loops"] > 0
    assert result["gains"]["ki_n_per_m"] == trace.run["gains"]["ki_n_per_m"]


def test_other_gains_and_controllers_differ_and_say_by_how_much() -> None:
    trace = load_trace(GOLDEN_LOG)
    softer = replay_open_loop(trace, "pid", {"ki_n_per_m": 10000.0})
    assert not softer["reproduces_log"]
    assert all(w["rms_difference_a"] > 0.5 for w in softer["wheels"])
    assert softer["gains"]["kp_n_per_mps"] == trace.run["gains"]["kp_n_per_mps"]  # others kept
    constant = replay_open_loop(trace, "open-loop", {"current_a": 5.0})
    assert all(w["max_abs_difference_a"] > 5.0 for w in constant["wheels"])


def test_closed_loop_with_the_logged_controller_reproduces_the_landing(
        dry_ice_patch_log: tuple[Path, dict]) -> None:
    # A live log: a committed one reproduces only until the plant or the pipeline changes.
    trace = load_trace(dry_ice_patch_log[0])
    same = replay_closed_loop(trace, "pid")
    # Same plant, runway, seed and gains: the simulator is deterministic.
    for key in ("stopping_distance_m", "stopping_time_s", "braking_efficiency",
                "slip_rms_error", "controller_steps"):
        assert same["replayed"][key] == pytest.approx(same["logged"][key], rel=1e-12), key
    assert set(same["replayed"]) == set(METRIC_KEYS)
    softer = replay_closed_loop(trace, "pid", {"kp_n_per_mps": 250.0, "ki_n_per_m": 5000.0})
    assert softer["replayed"]["stopping_distance_m"] != same["replayed"]["stopping_distance_m"]
    assert softer["difference"]["stopping_distance_m"] == pytest.approx(
        softer["replayed"]["stopping_distance_m"] - softer["logged"]["stopping_distance_m"])


def test_replay_refuses_what_it_cannot_replay(tmp_path: Path) -> None:
    tlog = tmp_path / "t.tlog"
    write_tlog(tlog)
    with pytest.raises(ConfigError, match="MCAP loop log"):
        replay_open_loop(load_trace(tlog), "pid")
    with pytest.raises(ConfigError, match="no plant"):
        replay_closed_loop(load_trace(tlog), "pid")
    with pytest.raises(ConfigError, match="has no gain"):
        replay_open_loop(load_trace(GOLDEN_LOG), "pid", {"nonsense": 1.0})

"""Plots: drawn for the signals a log has, left out for those it has not."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from service.analysis.log_import import load_trace
from service.analysis.plots import write_plots
from tests.analysis.support import GOLDEN_LOG


def test_estimate_and_critic_plots_follow_the_controller_state(tmp_path: Path) -> None:
    pid = load_trace(GOLDEN_LOG)
    names = {f for _, f, _ in write_plots([pid], tmp_path / "pid")}
    assert "estimates.png" not in names and "critic.png" not in names  # pid has neither
    assert "timing.png" not in names  # a sim log has no loop timing
    adaptive = load_trace(GOLDEN_LOG)
    ramp = np.linspace(0.0, 1.0, len(adaptive.t_s))[:, None] * np.ones((1, adaptive.n_wheels))
    adaptive.state.update(theta1_n=1e4 * ramp, excitation=1e-5 * ramp, critic_w0=ramp,
                          optimal_slip=0.15 + 0 * ramp)
    written = write_plots([pid, adaptive], tmp_path / "both")
    names = {f for _, f, _ in written}
    assert {"estimates.png", "critic.png", "slip.png"} <= names
    for _, filename, _ in written:
        assert (tmp_path / "both" / filename).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_log_that_left_max_has_its_brake_mode_timeline_and_plot(tmp_path: Path) -> None:
    """A sim log with a timeline of modes: the summary names each change where it happened,
    the plot draws target against achieved; the golden log (max throughout) has neither."""
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate
    from protocols.mcap_log import LogWriter, LogWriterConfig
    from service.analysis.analyze import analyze
    from service.core.brake_modes import parse_timeline
    from service.lockstep.sim_log import sim_loop_sink

    path = tmp_path / "modes.mcap"
    writer = LogWriter(path, LogWriterConfig(drop_when_full=False))
    result = simulate(load_scenario("wet"), brake_modes=parse_timeline("decel:low,manual:0.4@2"),
                      loop_sink=sim_loop_sink(writer), record_state=False)
    writer.close()
    summary = analyze([path], tmp_path / "report")
    timeline = summary["logs"][0]["health"]["brake_mode_timeline"]
    onset_s = float(result.trace["t_s"][np.argmax(result.trace["mode"][:, 0] != "STANDBY")])
    assert [e["to"] for e in timeline] == ["manual:0.4"]
    assert abs(timeline[0]["t_s"] - (onset_s + 2.0)) < 0.01
    assert (tmp_path / "report" / "brake_mode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    golden = {f for _, f, _ in write_plots([load_trace(GOLDEN_LOG)], tmp_path / "golden")}
    assert "brake_mode.png" not in golden

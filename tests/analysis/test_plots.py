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

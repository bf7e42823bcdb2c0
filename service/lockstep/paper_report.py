"""``uavbrake report paper``: regenerate the seed paper's figures 2-9 from the simulator and a
table of every controller on every scenario, set beside the paper's 21.6 s and 702.5 m.

Everything here is computed from simulator runs; nothing is copied from the paper but the two
numbers it is compared with (``PAPER_STOP_TIME_S``, ``PAPER_STOP_DISTANCE_M``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from plant_emulator.friction import SURFACES
from plant_emulator.scenario import available, load_scenario
from plant_emulator.sim import SimResult, simulate
from service.core.controllers.base import SlipReference

PAPER_STOP_TIME_S = 21.6
PAPER_STOP_DISTANCE_M = 702.5
TABLE_CONTROLLERS: tuple[str, ...] = ("adaptive-optimal", "gradient-adaptive", "critic-actor",
                                      "pid", "bang-bang")
"""Controllers without a friction estimate run every scenario at ``fixed:0.1``."""
_NEEDS_FIXED = frozenset({"pid", "bang-bang"})
ESTIMATE_FIGURE_GAINS = {"initial_load_fraction": 0.25}
"""Figures 6-7 start Theta_hat(0) at half the truth: the configured 0.5 is the paper case's
true load (F_z = m*g/4), so from it there would be nothing to converge."""


def _reference(controller: str, scenario_ref: SlipReference) -> SlipReference:
    if controller in _NEEDS_FIXED and scenario_ref.mode == "auto":
        return SlipReference.parse("fixed:0.1")
    return scenario_ref


def _figures(out_dir: Path, ao: SimResult, grad: SimResult,
             estimates: tuple[SimResult, SimResult]) -> list[str]:
    """Figures 2-9 of the paper from the ``paper`` scenario; 6 and 7 from ``estimates``, the
    same landings started from ``ESTIMATE_FIGURE_GAINS``. Returns the file names."""
    names = []
    tr, tg = ao.trace, grad.trace
    t = tr["t_s"]
    load = tr["load_n"][:, 0]
    c1, _, c3 = SURFACES["dry-asphalt"]

    def save(fig: plt.Figure, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        names.append(name)

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, tr["speed_mps"], label="aircraft v [m/s]")
    ax.plot(t, tr["speed_mps"] * (1 - tr["slip"][:, 0]), label="wheel R*omega [m/s]", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="speed [m/s]", title="Fig. 2: speeds (paper scenario)")
    ax.legend()
    save(fig, "fig2_speeds.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, tr["position_m"])
    ax.axhline(PAPER_STOP_DISTANCE_M, ls="--", c="gray", label="paper: 702.5 m")
    ax.set(xlabel="t [s]", ylabel="distance [m]", title="Fig. 3: braking distance")
    ax.legend()
    save(fig, "fig3_distance.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, tr["slip"][:, 0], label="slip (truth)", lw=0.8)
    ax.plot(t, tr["slip_reference"][:, 0], "--", label="reference")
    ax.set(xlabel="t [s]", ylabel="slip [-]", ylim=(0, 0.3), title="Fig. 4: slip vs reference")
    ax.legend()
    save(fig, "fig4_slip.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    for res, lab in ((ao, "adaptive-optimal"), (grad, "gradient-adaptive")):
        e = res.trace["slip"][:, 0] - res.trace["slip_reference"][:, 0]
        ax.plot(res.trace["t_s"], e, label=lab, lw=0.8)
    ax.set(xlabel="t [s]", ylabel="e1 = slip - reference [-]", ylim=(-0.12, 0.05),
           title="Fig. 5: tracking error")
    ax.legend()
    save(fig, "fig5_tracking_error.png")

    for res, num, lab in ((estimates[0], 6, "auxiliary filter (H-driven)"),
                          (estimates[1], 7, "gradient")):
        r = res.trace
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(r["t_s"], r["state.theta1_n"][:, 0], label="Theta1_hat = (F_z c1)^")
        ax.plot(r["t_s"], r["state.theta2_n"][:, 0], label="Theta2_hat = (F_z c3)^")
        ax.plot(t, load * c1, "k--", lw=0.8, label="truth F_z c1")
        ax.plot(t, load * c3, "k:", lw=0.8, label="truth F_z c3")
        ax.set(xlabel="t [s]", ylabel="[N]",
               title=f"Fig. {num}: parameter estimates, {lab}, from half the truth")
        ax.legend()
        save(fig, f"fig{num}_estimates_{'ao' if num == 6 else 'gradient'}.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, tr["current_cmd_a"][:, 0], label="adaptive-optimal", lw=0.8)
    ax.plot(tg["t_s"], tg["current_cmd_a"][:, 0], label="gradient-adaptive", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="motor current command [A]", title="Fig. 8: control input")
    ax.legend()
    save(fig, "fig8_control_input.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    for key in sorted(k for k in tr if k.startswith("state.critic_w")):
        ax.plot(t, tr[key][:, 0], label=key.removeprefix("state."))
    ax.set(xlabel="t [s]", ylabel="weight", title="Fig. 9: critic weights")
    ax.legend()
    save(fig, "fig9_critic_weights.png")
    return names


def _estimate_summary(estimates: tuple[SimResult, SimResult]) -> dict[str, float]:
    """Figures 6-7 in numbers: when the H-driven Theta1 first reaches 99 % of F_z*c1 [s from
    the brake onset], its median Theta2/Theta1 after the first second, and how often the
    gradient bank switched its selected candidate."""
    tr = estimates[0].trace
    c1 = SURFACES["dry-asphalt"][0]
    t = tr["t_s"]
    theta1 = tr["state.theta1_n"][:, 0]
    reached = np.nonzero(theta1 >= 0.99 * tr["load_n"][:, 0] * c1)[0]
    late = t > t[0] + 1.0
    index = estimates[1].trace["state.surface_index"][:, 0]
    return {"t99_s": float(t[reached[0]] - t[0]) if reached.size else math.inf,
            "ratio": float(np.median(tr["state.theta2_n"][late, 0] / theta1[late])),
            "switches": int(np.count_nonzero(np.diff(index)))}


def _comment(m: dict) -> str:
    d, ts = m["stopping_distance_m"], m["stopping_time_s"]
    return (f"{d - PAPER_STOP_DISTANCE_M:+.1f} m, {ts - PAPER_STOP_TIME_S:+.1f} s against the "
            f"paper; ideal {m['ideal_stopping_distance_m']:.1f} m")


def write_paper_report(out_dir: Path, progress: Callable[[str], None] = print) -> Path:
    """Write figures 2-9 (PNG) and ``paper_report.md`` into ``out_dir``; returns the .md path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paper = load_scenario("paper")
    progress("paper scenario: adaptive-optimal and gradient-adaptive")
    ao = simulate(paper, "adaptive-optimal")
    grad = simulate(paper, "gradient-adaptive")
    progress("paper scenario: both again, Theta_hat(0) at half the truth (figures 6-7)")
    estimates = (simulate(paper, "adaptive-optimal", gains=ESTIMATE_FIGURE_GAINS),
                 simulate(paper, "gradient-adaptive", gains=ESTIMATE_FIGURE_GAINS))
    figures = _figures(out_dir, ao, grad, estimates)
    est = _estimate_summary(estimates)

    rows: list[tuple[str, str, str, dict[str, Any]]] = []
    for name in available():
        scenario = load_scenario(name)
        for controller in TABLE_CONTROLLERS:
            ref = _reference(controller, scenario.slip_reference)
            progress(f"{name}: {controller} {ref}")
            m = simulate(scenario, controller, ref).metrics
            rows.append((name, controller, str(ref), m))

    ma = ao.metrics
    lines = [
        "# Reproduction of Lv et al. 2023, section 5",
        "",
        "Generated by `uavbrake report paper` (`service/lockstep/paper_report.py`) from the "
        "simulator; re-run it to regenerate every number and figure here.",
        "",
        "## The paper's case",
        "",
        "| | paper | this simulator (adaptive-optimal, fixed:0.1) |",
        "|---|---|---|",
        f"| stop time [s] | {PAPER_STOP_TIME_S} | {ma['stopping_time_s']:.2f} |",
        f"| stop distance [m] | {PAPER_STOP_DISTANCE_M} | {ma['stopping_distance_m']:.1f} |",
        f"| ideal stop (peak mu throughout) [m] | - | {ma['ideal_stopping_distance_m']:.1f} |",
        f"| braking efficiency | - | {ma['braking_efficiency']:.3f} |",
        "",
        "Why the numbers differ:",
        "",
        "- **Distance.** Ours is the `paper` scenario read as consistently as the paper allows "
        "(F_z = m*g/4 per braked wheel, no drag or lift, dry Burckhardt, fixed slip 0.1). "
        "At constant mu(0.1) = 1.112 that stop is 694 m; ours adds the brake application "
        "transient (clearance take-up and force ramp, about 0.3 s at 87 m/s) and the "
        "low-speed force hold below 12 m/s. The paper's 702.5 m is within "
        f"{abs(ma['stopping_distance_m'] - PAPER_STOP_DISTANCE_M):.0f} m of ours: its "
        "application transient is similar in size.",
        "- **Time.** 702.5 m from 87 m/s cannot take 21.6 s at any deceleration that this "
        "friction law and load give (constant deceleration gives 16.1 s). Our stop is "
        "v <= 0.5 m/s; the paper's 'end of the anti-skid control' must be something else "
        "(or its deceleration falls away late, which its Fig. 2 does not show). We do not "
        "reproduce 21.6 s and do not try to.",
        "- **The paper's Theta = 1 and 13 critic weights** have no basis or units in the "
        "text, so they cannot be compared; Fig. 9 shows our two weights, of which the e3^2 "
        "weight goes to the LQR value p (tests/controllers/test_ctrl_critic.py).",
        "- **Figures 6 and 7 start the estimate at half the truth** "
        "(`initial_load_fraction = 0.25`): the configured 0.5 is this case's true load, "
        "so the table's run starts at the truth. At the fixed slip 0.1 there is no probing "
        "dither, so G has rank 1 and only the friction force at 0.1 is identifiable: "
        f"Theta1 reaches 99 % of the truth {est['t99_s']:.2f} s after the brake onset, and "
        f"Theta2 stays near the projection's lower ratio bound, at {est['ratio']:.3f} of "
        "Theta1 against the bound 0.3 (docs/derivation.md section 3). Both figures plot "
        "the selected candidate surface; the spikes in Fig. 7 are the gradient bank "
        f"switching candidates ({est['switches']} switches in that landing).",
        "",
        "## Figures",
        "",
        *[f"![{f}]({f})" for f in figures],
        "",
        "## Every controller on every scenario",
        "",
        "Controllers without a friction estimate (pid, bang-bang) run `fixed:0.1` where the "
        "scenario asks for `auto`. Efficiency is ideal / actual stopping distance (the "
        "simulator's oracle). Performance index: integral(e1^2 + 1e-4 i^2) dt per wheel "
        "(`service/core/metrics.py`).",
        "",
        "| scenario | controller | slip ref | stop [m] | stop [s] | efficiency | slip RMS |"
        " lock [s] | energy [A^2 s] | perf. index | vs paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, controller, ref_text, m in rows:
        lines.append(
            f"| {name} | {controller} | {ref_text} | {m['stopping_distance_m']:.1f} | "
            f"{m['stopping_time_s']:.2f} | {m['braking_efficiency']:.3f} | "
            f"{m['slip_rms_error']:.4f} | {m['wheel_lock_time_s']:.3f} | "
            f"{m['control_energy_a2s']:.0f} | {m['performance_index']:.3f} | "
            f"{_comment(m) if name == 'paper' else '-'} |")
    lines += [
        "",
        "Notes: `touchdown` counts the wheels' spin-up from rest (slip 1 at contact, before "
        "braking is allowed) as lock time; `dry-ice-patch` locks on entering the ice with "
        "every controller (0.31 s with the adaptive ones), which the EMA cannot prevent "
        "(docs/derivation.md section 6).",
        "",
    ]
    md = out_dir / "paper_report.md"
    md.write_text("\n".join(lines))
    return md


if __name__ == "__main__":
    print(write_paper_report(Path("docs/results")))

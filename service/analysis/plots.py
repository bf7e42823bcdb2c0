"""PNG plots of one or more ``LogTrace``s (matplotlib, Agg backend), overlaid when several.

``write_plots(traces, out_dir) -> [(title, file name, caption)]``. A plot whose signals no trace
carries (no ``theta*`` state under pid, say) is left out, and the caption list says so.
Long logs are decimated to ``MAX_POINTS`` per line: a picture has fewer pixels than an hour of
500 Hz loops.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from service.analysis.trace import LogTrace, Progress, mode_keys
from service.core.metrics import reference_position_m
from service.core.modes import Mode

MAX_POINTS = 4000
"""Samples per plotted line at most."""
WHEEL_STYLES = ("-", "--", ":", "-.")
Draw = Callable[[Axes, list[LogTrace], bool], bool]
"""``draw(ax, traces, many) -> drew anything``."""


def _step(n: int) -> int:
    return max(1, n // MAX_POINTS)


def _wheel_label(trace: LogTrace, many: bool, w: int, what: str = "") -> str:
    head = f"{trace.label} " if many else ""
    return f"{head}{what}wheel {w}".strip()


def _speeds(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    drew = False
    for c, t in enumerate(traces):
        s = slice(None, None, _step(len(t.t_s)))
        color = f"C{c}"
        head = f"{t.label} " if many else ""
        if np.any(np.isfinite(t.speed_mps)):
            ax.plot(t.t_s[s], t.speed_mps[s], color=color, lw=1.5, label=f"{head}reference speed")
            drew = True
        if t.truth is not None:
            ax.plot(t.t_s[s], t.truth["speed_mps"][s], color=color, lw=0.8, alpha=0.6,
                    label=f"{head}true speed")
        radius = (t.plant or {}).get("wheel", {}).get("radius_m")
        ws = t.wheels.get("wheel_speed_radps")
        for w in range(t.n_wheels):
            if ws is not None and radius:
                lin = radius * ws[:, w]
            elif "slip" in t.wheels:
                lin = t.speed_mps * (1.0 - t.wheels["slip"][:, w])  # R*omega = v*(1 - slip)
            else:
                continue
            ax.plot(t.t_s[s], lin[s], color=color, lw=0.8, ls=WHEEL_STYLES[w % 4],
                    label=_wheel_label(t, many, w, "R*omega "))
            drew = True
            observed = t.wheels.get("observer_wheel_speed_radps")
            if observed is None or not radius or not np.any(np.isfinite(observed[:, w])):
                continue
            ax.plot(t.t_s[s], radius * observed[s, w], color=f"C{c + 2}", lw=0.8,
                    ls=WHEEL_STYLES[w % 4], label=_wheel_label(t, many, w, "observer R*omega "))
            if t.truth is not None and "slip" in t.truth:
                true_lin = t.truth["speed_mps"] * (1.0 - t.truth["slip"][:, w])
                ax.plot(t.t_s[s], true_lin[s], color="k", lw=0.6, alpha=0.5,
                        ls=WHEEL_STYLES[w % 4], label=_wheel_label(t, many, w, "true R*omega "))
    ax.set_ylabel("speed [m/s]")
    return drew


def _distance(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    drew = False
    for c, t in enumerate(traces):
        s = slice(None, None, _step(len(t.t_s)))
        head = f"{t.label} " if many else ""
        if t.truth is not None:
            ax.plot(t.t_s[s], t.truth["position_m"][s], color=f"C{c}", label=f"{head}true")
            drew = True
        if np.any(np.isfinite(t.speed_mps)):
            ax.plot(t.t_s[s], reference_position_m(t.t_s, t.speed_mps)[s], color=f"C{c}",
                    ls="--", label=f"{head}integrated reference speed")
            drew = True
    ax.set_ylabel("distance [m]")
    return drew


def _slip(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    drew = False
    for c, t in enumerate(traces):
        s = slice(None, None, _step(len(t.t_s)))
        for w in range(t.n_wheels):
            ls = WHEEL_STYLES[w % 4]
            if "slip" in t.wheels:
                ax.plot(t.t_s[s], t.wheels["slip"][s, w], color=f"C{c}", ls=ls, lw=1.0,
                        label=_wheel_label(t, many, w, "measured slip "))
                drew = True
            if t.truth is not None:
                ax.plot(t.t_s[s], t.truth["slip"][s, w], color=f"C{c}", ls=ls, lw=0.6,
                        alpha=0.5, label=_wheel_label(t, many, w, "true slip "))
            if "slip_reference" in t.wheels:
                ax.plot(t.t_s[s], t.wheels["slip_reference"][s, w], color="k", ls=ls, lw=0.8,
                        label=_wheel_label(t, many, w, "reference "))
            if "optimal_slip" in t.state:
                ax.plot(t.t_s[s], t.state["optimal_slip"][s, w], color="C3", ls=ls, lw=0.8,
                        label=_wheel_label(t, many, w, "estimated optimal "))
    ax.set_ylabel("slip [-]")
    ax.set_ylim(-0.05, 0.6)
    return drew


def _tracking(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    drew = False
    for c, t in enumerate(traces):
        if "slip" not in t.wheels or "slip_reference" not in t.wheels:
            continue
        s = slice(None, None, _step(len(t.t_s)))
        err = np.where(t.mode == Mode.BRAKING,
                       t.wheels["slip"] - t.wheels["slip_reference"], np.nan)
        for w in range(t.n_wheels):
            ax.plot(t.t_s[s], err[s, w], color=f"C{c}", ls=WHEEL_STYLES[w % 4], lw=0.8,
                    label=_wheel_label(t, many, w))
            drew = True
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("slip - reference, BRAKING [-]")
    return drew


def _states(prefixes: tuple[str, ...], ylabel: str) -> Draw:
    """Controller state keys with these prefixes; ``excitation*`` on its own right axis (its
    scale is unrelated to the estimates')."""
    def draw(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
        drew = False
        right: Axes | None = None
        for c, t in enumerate(traces):
            s = slice(None, None, _step(len(t.t_s)))
            keys = sorted(k for k in t.state if k.startswith(prefixes))
            for j, key in enumerate(keys):
                target = ax
                if key.startswith("excitation"):
                    right = right or ax.twinx()
                    right.set_ylabel("excitation (right, grey)")
                    target = right
                for w in range(t.n_wheels):
                    target.plot(t.t_s[s], t.state[key][s, w],
                                color="C7" if target is right else f"C{(c + j) % 10}",
                                ls=WHEEL_STYLES[w % 4], lw=0.8,
                                label=_wheel_label(t, many, w, f"{key} "))
                    drew = True
        ax.set_ylabel(ylabel)
        return drew
    return draw


def _current_force(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    drew = False
    ax2 = ax.twinx()
    for c, t in enumerate(traces):
        s = slice(None, None, _step(len(t.t_s)))
        for w in range(t.n_wheels):
            ls = WHEEL_STYLES[w % 4]
            if "current_cmd_a" in t.wheels:
                ax.plot(t.t_s[s], t.wheels["current_cmd_a"][s, w], color=f"C{c}", ls=ls,
                        lw=0.8, label=_wheel_label(t, many, w, "command "))
                drew = True
            if "motor_current_a" in t.wheels:
                ax.plot(t.t_s[s], t.wheels["motor_current_a"][s, w], color=f"C{c}", ls=ls,
                        lw=0.5, alpha=0.5, label=_wheel_label(t, many, w, "measured "))
                drew = True
            if "clamp_force_n" in t.wheels:
                ax2.plot(t.t_s[s], t.wheels["clamp_force_n"][s, w] / 1e3, color="C7", ls=ls,
                         lw=0.8)
    ax.set_ylabel("motor current [A] (colours)")
    ax2.set_ylabel("clamp force [kN] (grey)")
    return drew


def _timing(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    drew = False
    for c, t in enumerate(traces):
        if t.source == "sim" or t.lateness_us is None:
            continue
        head = f"{t.label} " if many else ""
        styles: tuple[tuple[np.ndarray | None, str, Literal["step", "stepfilled"]], ...] = (
            (t.lateness_us, "lateness", "step"), (t.compute_us, "compute", "stepfilled"))
        for values, what, style in styles:
            v = values[np.isfinite(values)] if values is not None else np.array([])
            if v.size:
                ax.hist(v, bins=100, histtype=style, alpha=0.5 if style == "stepfilled" else 1,
                        color=f"C{c}", label=f"{head}{what}")
                drew = True
    ax.set_yscale("log")
    ax.set_xlabel("[us]")
    ax.set_ylabel("loops")
    return drew


DECELERATION_WINDOW_S = 0.5
"""The deceleration of an autopilot's rollout: the ground speed's change over this window [s]
(its fixes come at 5-10 Hz, each with a few cm/s of noise)."""


def _rollout(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    """An autopilot's log: ground speed and deceleration from touchdown (its ``rollout_metrics``
    touchdown), and each wheel's slip from its distances where the log has them."""
    from service.analysis.autopilot import rollout_metrics

    drew = False
    right = None
    for c, t in enumerate(traces):
        if t.rollout is None or len(t.t_s) < 3:
            continue
        t0 = rollout_metrics(t).get("touchdown_t_s", float(t.t_s[0]))
        head = f"{t.label} " if many else ""
        ax.plot(t.t_s - t0, t.speed_mps, color=f"C{c}", label=f"{head}ground speed")
        right = right or ax.twinx()
        later = np.searchsorted(t.t_s, t.t_s + DECELERATION_WINDOW_S)
        ok = later < len(t.t_s)
        k = np.nonzero(ok)[0]
        decel = (t.speed_mps[k] - t.speed_mps[later[ok]]) / (t.t_s[later[ok]] - t.t_s[k])
        right.plot(t.t_s[k] + 0.5 * DECELERATION_WINDOW_S - t0, decel, color=f"C{c}", ls="--",
                   lw=0.8, label=f"{head}deceleration")
        wheels = t.rollout.wheel_slip(t.t_s, t.speed_mps)
        if wheels is not None:
            for w in range(wheels[1].shape[1]):
                right.plot(wheels[0] - t0, 10.0 * wheels[1][:, w], color=f"C{c}",
                           ls=WHEEL_STYLES[w % 4], lw=0.5, alpha=0.6,
                           label=f"{head}wheel {w + 1} slip x 10")
        drew = True
    if right is not None:
        right.set_ylabel("deceleration [m/s^2] (dashed); slip x 10 (thin)")
    ax.set_ylabel("ground speed [m/s]")
    ax.set_xlabel("time since touchdown [s]")
    return drew


def _brake_modes(ax: Axes, traces: list[LogTrace], many: bool) -> bool:
    """The brake mode's target against the deceleration achieved (the governor's, from the
    reference speed; and the plant's, in a sim log), each change of mode marked and named."""
    drew = False
    for c, t in enumerate(traces):
        if t.brake_mode is None or t.brake_decel_mps2 is None or t.brake_target is None:
            continue
        head = f"{t.label} " if many else ""
        decel = np.where(np.char.startswith(t.brake_mode, "decel"), t.brake_target, np.nan)
        ax.plot(t.t_s, decel, color=f"C{c}", lw=1.5, ls=":", label=f"{head}target")
        ax.plot(t.t_s, t.brake_decel_mps2, color=f"C{c}", lw=0.8,
                label=f"{head}deceleration (reference speed)")
        if t.truth is not None and len(t.t_s) > 2:
            true = -np.gradient(t.truth["speed_mps"], t.t_s)
            ax.plot(t.t_s, true, color=f"C{c}", lw=0.4, alpha=0.5,
                    label=f"{head}deceleration (plant)")
        key = mode_keys(t.brake_mode)
        changes = np.concatenate(([0], np.nonzero(key[1:] != key[:-1])[0] + 1))
        for k in changes:
            ax.axvline(float(t.t_s[k]), color=f"C{c}", lw=0.5, alpha=0.6)
            ax.annotate(str(t.brake_mode[k]), (float(t.t_s[k]), 1.0),
                        xycoords=("data", "axes fraction"), rotation=90, fontsize=7,
                        va="top", ha="right", color=f"C{c}")
        drew = True
    ax.set_ylabel("deceleration [m/s^2]")
    return drew


ESTIMATE_PREFIXES = ("theta", "excitation")
CRITIC_PREFIXES = ("critic_w",)

PLOTS: tuple[tuple[str, str, Draw, str], ...] = (
    ("Aircraft and wheel speed", "speed.png", _speeds,
     "Reference speed (the controller's estimate), true speed (sim), and each wheel's R*omega: "
     "the sample, the wheel-speed observer's estimate where it was in use, and (sim, with the "
     "observer) the plant's."),
    ("Distance", "distance.png", _distance,
     "Distance from touchdown: true position (sim), and the reference speed integrated."),
    ("Slip per wheel", "slip.png", _slip,
     "Measured slip against its reference (black) and the estimated optimal slip (red, "
     "controller state optimal_slip, when the controller has it); true slip faint (sim)."),
    ("Tracking error", "tracking.png", _tracking,
     "Slip minus reference while the controller is in command (BRAKING)."),
    ("Parameter estimates and excitation", "estimates.png",
     _states(ESTIMATE_PREFIXES, "estimate"),
     "Controller state keys starting with theta or excitation."),
    ("Critic weights", "critic.png", _states(CRITIC_PREFIXES, "critic weight"),
     "Controller state keys critic_w*."),
    ("Current and clamp force", "current_force.png", _current_force,
     "Commanded and measured motor current (left), clamp force (right, grey)."),
    ("Rollout (an autopilot's log)", "rollout.png", _rollout,
     "Ground speed (left) and deceleration over 0.5 s (right, dashed) from touchdown, and each "
     "wheel's slip times 10 (thin) where the log has wheel distances."),
    ("Brake mode", "brake_mode.png", _brake_modes,
     "The brake mode's timeline (each change marked and named), its target deceleration "
     "(dotted) and the deceleration achieved: the governor's, from the reference speed, and "
     "the plant's (sim). Drawn for a log that left max."),
    ("Loop timing", "timing.png", _timing,
     "Histogram of loop start lateness and compute time (daemon logs; sim logs have none)."),
)


def write_plots(traces: list[LogTrace], out_dir: Path,
                progress: Progress | None = None) -> list[tuple[str, str, str]]:
    """Draw every plot some trace has data for into ``out_dir`` (created); returns (title, file,
    caption) of each written, in report order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    many = len(traces) > 1
    written = []
    for k, (title, filename, draw, caption) in enumerate(PLOTS):
        if progress:
            progress(f"plot {filename}", k / len(PLOTS))
        fig, ax = plt.subplots(figsize=(10, 4.5), dpi=90)
        try:
            if not draw(ax, traces, many):
                continue
            ax.set_title(title)
            if not ax.get_xlabel():
                ax.set_xlabel("time since run start [s]")
            ax.grid(True, alpha=0.3)
            handles, labels = ax.get_legend_handles_labels()
            if handles:
                ax.legend(handles[:16], labels[:16], fontsize=7, loc="best")
            fig.tight_layout()
            fig.savefig(out_dir / filename)
            written.append((title, filename, caption))
        finally:
            plt.close(fig)
    if progress:
        progress("plots", 1.0)
    return written

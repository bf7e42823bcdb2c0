"""Landing metrics from a trace: the one definition behind the simulator's ``--json``, the
emulator's result and the post-flight analysis of a log.

All inputs are numpy arrays, one sample per loop (or emulator tick) from touchdown or before:
``t_s`` [n], ``speed_mps`` [n], ``position_m`` [n], and per wheel [n, wheels]: ``slip``,
``slip_reference``, ``motor_current_a`` and ``mode`` (strings). The stop is ``speed <= 0.5
m/s``, measured from the brake onset; a wheel is locked above ``lock_slip(optimal_slip)`` once it
has spun up (``spun_up``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.core.modes import Mode

STOP_SPEED_MPS = 0.5
"""The stop: ground speed at or below this [m/s], measured from the brake onset."""
LOCK_SLIP = 0.5
"""A spun-up wheel above this slip counts as locked [-], on a surface whose optimal slip is
unknown (a flight log) or at most 0 (``lock_slip``)."""
SPIN_UP_SLIP = 0.2
"""A wheel has spun up once its slip has fallen below this [-]: R*omega >= 0.8 v, the
pipeline's touchdown protection (``spin_up_ratio`` in configs/service.toml)."""
PERFORMANCE_CURRENT_WEIGHT_PER_A2 = 1e-4
"""Weight r of the current in the performance index J = integral(e1^2 + r*i^2) dt [1/A^2]:
20 A costs as much as a slip error of 0.2."""


@dataclass(frozen=True, slots=True)
class StopPoint:
    stopped: bool
    index: int
    """Sample index at or after the stop (the last sample if it never stopped)."""
    time_s: float
    position_m: float


def find_stop(t_s: np.ndarray, speed_mps: np.ndarray, position_m: np.ndarray,
              onset_index: int) -> StopPoint:
    """First crossing of ``STOP_SPEED_MPS`` after the onset, interpolated between samples."""
    below = np.nonzero(speed_mps[onset_index:] <= STOP_SPEED_MPS)[0]
    if below.size == 0:
        return StopPoint(False, len(t_s) - 1, float(t_s[-1]), float(position_m[-1]))
    k = onset_index + int(below[0])
    if k == 0 or speed_mps[k - 1] == speed_mps[k]:
        return StopPoint(True, k, float(t_s[k]), float(position_m[k]))
    frac = (speed_mps[k - 1] - STOP_SPEED_MPS) / (speed_mps[k - 1] - speed_mps[k])
    return StopPoint(True, k, float(t_s[k - 1] + frac * (t_s[k] - t_s[k - 1])),
                     float(position_m[k - 1] + frac * (position_m[k] - position_m[k - 1])))


def lock_slip(optimal_slip: float | None = None) -> float:
    """The lock threshold [-]: ``max(LOCK_SLIP, (1 + optimal_slip)/2)``, half-way from the
    surface's optimal slip to a wheel at rest, so that braking at a peak near 0.45 is not
    called a lock. ``optimal_slip`` is the runway's largest true optimal slip; None (unknown,
    a flight log) gives ``LOCK_SLIP``."""
    if optimal_slip is None:
        return LOCK_SLIP
    return max(LOCK_SLIP, 0.5 * (1.0 + optimal_slip))


def _integral(t_s: np.ndarray, y: np.ndarray) -> float:
    """Left-rectangle integral: each loop's value held for its period, as the ZOH applies it."""
    if len(t_s) < 2:
        return 0.0
    dt = np.diff(t_s)
    return float(np.sum(y[:-1] * dt))


def spun_up(slip: np.ndarray) -> np.ndarray:
    """[n, wheels] bool: whether each wheel has spun up by each sample, i.e. its slip has been
    below ``SPIN_UP_SLIP`` at that sample or any before it (an unknown, NaN slip is not).

    This is the rule for when a high slip is a lock. A wheel that touched down at rest (slip 1)
    and has not spun up yet is not locked, though its slip is high: it has never turned. Once it
    has turned at (nearly) the aircraft's speed, slip above ``LOCK_SLIP`` is a lock, in any mode
    of the controller: a wheel that locks while the service is in FAULT, SPIN_UP or STANDBY is
    locked all the same. It reads the slip alone, so it gives the same answer on the plant's
    truth (simulator, emulator) and on a flight log's measured slip."""
    return np.logical_or.accumulate(slip < SPIN_UP_SLIP, axis=0)


def stop_and_lock_metrics(t_s: np.ndarray, speed_mps: np.ndarray, position_m: np.ndarray,
                          slip: np.ndarray, onset_index: int, cutoff_speed_mps: float,
                          ideal_stopping_distance_m: float,
                          lock_slip_threshold: float = LOCK_SLIP) -> dict[str, float | bool]:
    """The stop from the brake onset (``find_stop``) and wheel lock up to it:

    - ``stopping_distance_m``, ``stopping_time_s`` from the onset sample to the stop;
      ``braking_efficiency`` = ideal / actual distance (0 without a stop);
    - ``wheel_lock_time_s``: time [s] in which any wheel was locked (spun up, ``spun_up``, and
      slip > ``lock_slip_threshold``, from ``lock_slip``) while ``speed_mps >
      cutoff_speed_mps`` (below it slip divides by a small speed and the brake holds a force
      instead), each sample held until the next;
    - ``max_slip``: the largest slip of a spun-up wheel in the same samples (0 if none); a
      wheel spinning up after touchdown counts from its first sample below ``SPIN_UP_SLIP``.
    A NaN slip (unknown in a flight log) is neither locked nor the maximum."""
    stop = find_stop(t_s, speed_mps, position_m, onset_index)
    window = slice(onset_index, stop.index + 1)
    t, lam = t_s[window], slip[window]
    counted = spun_up(slip)[window] & (speed_mps[window] > cutoff_speed_mps)[:, None] \
        & np.isfinite(lam)
    locked_any = np.any(counted & (lam > lock_slip_threshold), axis=1)
    distance = stop.position_m - float(position_m[onset_index])
    return {
        "stopped": stop.stopped,
        "stopping_distance_m": distance,
        "stopping_time_s": stop.time_s - float(t_s[onset_index]),
        "ideal_stopping_distance_m": ideal_stopping_distance_m,
        "braking_efficiency": (ideal_stopping_distance_m / distance
                               if stop.stopped and distance > 0 else 0.0),
        "max_slip": float(np.max(lam[counted])) if np.any(counted) else 0.0,
        "wheel_lock_time_s": _integral(t, locked_any.astype(float)),
    }


def landing_metrics(t_s: np.ndarray, speed_mps: np.ndarray, position_m: np.ndarray,
                    slip: np.ndarray, slip_reference: np.ndarray, motor_current_a: np.ndarray,
                    mode: np.ndarray, onset_index: int, cutoff_speed_mps: float,
                    ideal_stopping_distance_m: float,
                    lock_slip_threshold: float = LOCK_SLIP) -> dict[str, float | bool]:
    """``stop_and_lock_metrics`` (lock above ``lock_slip_threshold``), and how the controller
    did from the onset to the stop: ``slip_rms_error`` over its BRAKING samples,
    ``control_energy_a2s`` (integral of the sum of the squared currents), ``peak_current_a``,
    ``performance_index`` (J = integral(e^2 + r*i^2) dt while BRAKING,
    ``PERFORMANCE_CURRENT_WEIGHT_PER_A2``)."""
    stop_and_lock = stop_and_lock_metrics(t_s, speed_mps, position_m, slip, onset_index,
                                          cutoff_speed_mps, ideal_stopping_distance_m,
                                          lock_slip_threshold)
    window = slice(onset_index, find_stop(t_s, speed_mps, position_m, onset_index).index + 1)
    t = t_s[window]
    lam, ref, cur, md = slip[window], slip_reference[window], motor_current_a[window], mode[window]
    braking = md == Mode.BRAKING
    err = np.where(braking, lam - np.nan_to_num(ref), 0.0)
    n_braking = int(np.count_nonzero(braking))
    slip_rms_error = float(np.sqrt(np.sum(err ** 2) / n_braking)) if n_braking else 0.0
    # The order of ``uavbrake sim --json``: the stop, then slip, lock and current.
    return {
        **{k: v for k, v in stop_and_lock.items() if k not in ("max_slip", "wheel_lock_time_s")},
        "slip_rms_error": slip_rms_error,
        "max_slip": stop_and_lock["max_slip"],
        "wheel_lock_time_s": stop_and_lock["wheel_lock_time_s"],
        "control_energy_a2s": _integral(t, np.sum(cur ** 2, axis=1)),
        "peak_current_a": float(np.max(np.abs(cur))) if cur.size else 0.0,
        "performance_index": _integral(t, np.sum(
            err ** 2 + PERFORMANCE_CURRENT_WEIGHT_PER_A2 * cur ** 2 * braking, axis=1)),
    }


def controller_steps(mode: np.ndarray) -> int:
    """``controller_steps``: wheel-loops in Mode.BRAKING over the whole trace (``mode`` [n,
    wheels]), the slip controller's loops (a locked-wheel release among them)."""
    return int(np.count_nonzero(mode == Mode.BRAKING))


def reference_position_m(t_s: np.ndarray, speed_mps: np.ndarray) -> np.ndarray:
    """Distance [m] integrated from a speed trace (trapezoid; unknown speed counts as 0)."""
    v = np.nan_to_num(speed_mps)
    if len(t_s) < 2:
        return np.zeros(len(t_s))
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t_s))))

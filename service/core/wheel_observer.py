"""A wheel-speed observer for a late and sparse wheel speed: between samples and across their
latency it predicts the wheel from its own dynamics, and each sample corrects the estimate at
the instant it was measured. Pure: no clock, every time is a ``dt`` or an age passed in.

The model is the wheel equation the estimator uses (``docs/derivation.md`` sections 2, 11):

    J_w omega' = s R F_t(lambda, v) - K_b P - B_w omega,   lambda = (v - R omega) / v

with ``P`` the clamp force (measured on CAN every loop, on time), ``F_t`` the tyre force of a
friction shape, and ``s`` [-] the scale by which the shape is off, a random walk the samples
estimate (a scale, not an added torque: a law that is off is off in its slope too, and the
slope sets how far the slip moves when the clamp force does). ``WheelObserver`` is an extended
Kalman filter on ``[omega, s]``; the wheel never turns faster than it would roll free, nor
backwards. A sample measured ``age`` ago is a measurement of ``omega`` at that instant: the
observer goes back to the stored state nearest before it, corrects it there, and steps forward
again with the inputs it stored (a delayed-measurement filter by re-propagation).

``ObserverBank`` runs one observer per shape of a grid of Burckhardt shapes and takes the
estimate of the one whose samples surprised it least lately. The controller's own friction
estimate is not the law: learned from the same late samples, it was off by 2-20x on `dry` at
50 Hz and 20 ms, and an observer on it locked more than none (docs/derivation.md section 11).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from service.core.controllers.base import NominalModel

TyreForce = Callable[[float, float], float]
"""(slip [-], ground speed [m/s]) -> tyre force mu F_z [N]."""
SLIP_STEP = 1e-4
"""Slip step of the tyre force's numerical slope [-]."""
SPEED_FLOOR_MPS = 1.0
"""The slip's speed floor [m/s], as the plant's."""
SCALE_MIN = 0.02
SCALE_MAX = 2.0
"""The scale is a shape's ``c1``: runways' peak friction lies between 0.05 (ice) and 1.2 (dry
asphalt), about 0.7 c1 at the decline of 0.4, so c1 within 0.07-1.7; these bounds hold it with
room."""


@dataclass(frozen=True, slots=True)
class ObserverGains:
    """The observer's noise model (``docs/derivation.md`` section 11 derives each)."""

    wheel_speed_noise_radps: float
    """Standard deviation of a sample [rad/s]."""
    scale_walk_per_sqrt_s: float
    """How fast the law's scale may change: its random walk [1 / sqrt(s)]."""
    history_s: float
    """How far back samples are met [s]: at least the oldest age a sample may have."""


class WheelObserver:
    """One wheel's observer. ``step`` once a loop, with a sample when one arrived."""

    def __init__(self, model: NominalModel, gains: ObserverGains) -> None:
        self.model = model
        self.gains = gains
        self.omega_radps = math.nan
        """The estimate now [rad/s]; NaN before the first sample."""
        self.scale = 1.0
        """``s``, the scale of the law [-]."""
        self._p = (0.0, 0.0, 0.0)
        """Covariance (p_ww, p_ws, p_ss)."""
        self._t_s = 0.0
        # The history: the state after each step, and the step's inputs, oldest first.
        self._times: deque[float] = deque()
        self._states: deque[tuple[float, float, float, float, float]] = deque()
        """(omega, s, p_ww, p_ws, p_ss) after the step ending at the time of the same index."""
        self._inputs: deque[tuple[float, float, float]] = deque()
        """(dt, clamp force, speed) of that step."""
        self._sample_age_s = math.nan
        """The last sample's age on arrival [s]."""
        self._sample_interval_s = math.nan
        """Between the last two samples' instants [s]."""
        self._last_sample_s = math.nan
        """The last sample's instant [s, the observer's time]."""
        self.innovation_radps = math.nan
        """The last sample minus the estimate at its instant, before the correction
        [rad/s]."""

    @property
    def sigma_radps(self) -> float:
        """Standard deviation of the estimate now [rad/s]."""
        return math.sqrt(max(self._p[0], 0.0))

    @property
    def sample_interval_s(self) -> float:
        """Between the last two samples' instants [s]; NaN before two."""
        return self._sample_interval_s

    def lagged(self) -> tuple[float, float, float] | None:
        """(wheel speed [rad/s], clamp force [N], speed [m/s]) of the stored instant one
        sample interval before the last sample's: a lag that moves on smoothly, loop by loop,
        and stays where samples on both sides have corrected the estimate, with the inputs of
        that instant. None until two samples came, or when the history does not reach back
        so far."""
        lag_s = self._sample_age_s + self._sample_interval_s
        times = self._times
        if math.isnan(lag_s) or not times or times[0] > self._t_s - lag_s:
            return None
        at_s = self._t_s - lag_s
        k = len(times) - 1
        while k > 0 and times[k] > at_s:
            k -= 1
        omega = self._states[k][0]
        _, force_n, speed_mps = self._inputs[k]
        return omega, force_n, speed_mps

    def reset(self) -> None:
        """Forget everything: the next sample starts the estimate again."""
        self.omega_radps = math.nan
        self.scale = 1.0
        self._p = (0.0, 0.0, 0.0)
        self._times.clear()
        self._states.clear()
        self._inputs.clear()
        self._sample_age_s = self._sample_interval_s = self._last_sample_s = math.nan

    def step(self, dt_s: float, clamp_force_n: float, speed_mps: float, tyre: TyreForce,
             sample_radps: float = math.nan, sample_age_s: float = 0.0) -> float:
        """Advance by ``dt_s`` with the clamp force [N] and the reference speed [m/s] of this
        loop; ``sample_radps`` (not NaN) measured ``sample_age_s`` before now corrects the
        estimate. Returns the estimate now [rad/s]."""
        self._t_s += dt_s
        if math.isnan(self.omega_radps):
            if math.isnan(sample_radps):
                return math.nan
            self._start(sample_radps)
        else:
            self._advance(dt_s, clamp_force_n, speed_mps, tyre)
            self._record(dt_s, clamp_force_n, speed_mps)
        if not math.isnan(sample_radps):
            measured_s = self._t_s - sample_age_s
            self._sample_interval_s = measured_s - self._last_sample_s
            self._sample_age_s, self._last_sample_s = sample_age_s, measured_s
            self._correct(sample_radps, measured_s, tyre)
        return self.omega_radps

    # --- internals ----------------------------------------------------------------------
    def _start(self, omega: float) -> None:
        g = self.gains
        self.omega_radps = omega
        self.scale = 1.0
        # The law's scale unknown: a standard deviation of 1 (the law may be off by its size).
        self._p = (g.wheel_speed_noise_radps ** 2, 0.0, 1.0)
        self._times.clear()
        self._states.clear()
        self._inputs.clear()

    def _record(self, dt_s: float, force_n: float, speed_mps: float) -> None:
        self._times.append(self._t_s)
        self._states.append((self.omega_radps, self.scale, *self._p))
        self._inputs.append((dt_s, force_n, speed_mps))
        oldest = self._t_s - self.gains.history_s
        while self._times and self._times[0] < oldest:
            self._times.popleft()
            self._states.popleft()
            self._inputs.popleft()


    def _advance(self, dt_s: float, force_n: float, speed_mps: float, tyre: TyreForce) -> None:
        """One step: linearly implicit Euler on omega (stiff at low speed, as the plant's),
        and the covariance through the same linearisation."""
        m = self.model
        r, jw, bw = m.wheel_radius_m, m.wheel_inertia_kgm2, m.axle_friction_nmps
        omega, scale = self.omega_radps, self.scale
        v = max(speed_mps, SPEED_FLOOR_MPS)
        lam = (speed_mps - r * omega) / v
        # Odd in slip, as the plant's laws (a wheel faster than the ground is pulled back by
        # the same law, mirrored), and saturated at 1.
        sign = -1.0 if lam < 0.0 else 1.0
        lam_abs = min(abs(lam), 1.0)
        f_t = sign * tyre(lam_abs, speed_mps)
        high = min(lam_abs + SLIP_STEP, 1.0)
        slope = (tyre(high, speed_mps) - tyre(lam_abs - SLIP_STEP, speed_mps)) / (
            high - lam_abs + SLIP_STEP)
        brake_nm = m.torque_per_force_m * max(force_n, 0.0)
        tyre_nm = scale * r * f_t
        f = (tyre_nm - brake_nm - bw * omega) / jw
        a = (-scale * slope * r * r / v - bw) / jw   # d(omega')/d(omega)
        denom = 1.0 - dt_s * a if a < 0.0 else 1.0
        phi_ww = 1.0 / denom                          # the implicit step's gain
        phi_ws = dt_s * r * f_t / (jw * denom)
        omega_next = omega + dt_s * f / denom
        if omega_next < 0.0 or (omega <= 0.0 and tyre_nm <= brake_nm):
            omega_next = 0.0                          # a locked wheel stays locked
        self.omega_radps = min(omega_next, speed_mps / r)  # no faster than rolling free
        p_ww, p_ws, p_ss = self._p
        q_ss = self.gains.scale_walk_per_sqrt_s ** 2 * dt_s
        # P <- Phi P Phi^T + Q, Phi = [[phi_ww, phi_ws], [0, 1]]
        n_ww = phi_ww * phi_ww * p_ww + 2.0 * phi_ww * phi_ws * p_ws + phi_ws * phi_ws * p_ss
        n_ws = phi_ww * p_ws + phi_ws * p_ss
        self._p = (n_ww, n_ws, p_ss + q_ss)

    def _update(self, sample_radps: float) -> None:
        p_ww, p_ws, p_ss = self._p
        innovation_var = p_ww + self.gains.wheel_speed_noise_radps ** 2
        k_w, k_s = p_ww / innovation_var, p_ws / innovation_var
        e = sample_radps - self.omega_radps
        self.innovation_radps = e
        if self.omega_radps <= 0.0:
            # Locked (in the estimate), the wheel says nothing of the tyre's scale: a locked
            # wheel's slip is 1 whatever the law, so only omega is corrected.
            k_s = 0.0
        self.omega_radps = max(self.omega_radps + k_w * e, 0.0)
        self.scale = min(max(self.scale + k_s * e, SCALE_MIN), SCALE_MAX)
        self._p = ((1.0 - k_w) * p_ww, (1.0 - k_w) * p_ws, p_ss - k_s * p_ws)

    def _correct(self, sample_radps: float, measured_s: float, tyre: TyreForce) -> None:
        """The sample at its measurement instant, then forward again to now."""
        times = self._times
        if not times or measured_s >= times[-1]:
            self._update(sample_radps)
            if times:
                self._states[-1] = (self.omega_radps, self.scale, *self._p)
            return
        # The stored state nearest before the instant (the first one if it is older still).
        k = 0
        while k + 1 < len(times) and times[k + 1] <= measured_s:
            k += 1
        omega, scale, p_ww, p_ws, p_ss = self._states[k]
        self.omega_radps, self.scale, self._p = omega, scale, (p_ww, p_ws, p_ss)
        self._update(sample_radps)
        self._states[k] = (self.omega_radps, self.scale, *self._p)
        for i in range(k + 1, len(times)):
            dt_s, force_n, speed_mps = self._inputs[i]
            self._advance(dt_s, force_n, speed_mps, tyre)
            self._states[i] = (self.omega_radps, self.scale, *self._p)


GRAVITY_MPS2 = 9.80665
"""Standard gravity [m/s^2]."""


def shape_laws(model: NominalModel, c2: tuple[float, ...], decline: float,
               c4: tuple[float, ...] = (0.0,)) -> list[TyreForce]:
    """One ``shape_law`` per ``c2`` and ``c4``, at the static load per braked wheel."""
    load_n = model.mass_kg * GRAVITY_MPS2 / model.braked_wheels
    return [shape_law(a, decline, b, load_n) for b in c4 for a in c2]


def shape_law(c2: float, decline: float, c4: float, load_n: float) -> TyreForce:
    """The tyre force [N] of slip and ground speed of a Burckhardt shape normalised to
    ``c1 = 1``: ``load (1 - exp(-c2 s) - decline s) exp(-c4 s v)``; the observer's scale is
    then its ``c1``."""
    def force_n(slip: float, speed_mps: float) -> float:
        return load_n * (1.0 - math.exp(-c2 * slip) - decline * slip) * math.exp(
            -c4 * slip * speed_mps)
    return force_n


class ObserverBank:
    """One wheel's observers, one per friction shape (a log-spaced grid in ``c2``, as the
    estimator's candidates: any Burckhardt law lies between two of them), each with its own
    scale; the estimate is that of the observer whose samples surprised it least lately
    (the mean squared innovation over ``SCORE_TIME_S``)."""

    SCORE_TIME_S = 0.2
    """Time constant of each observer's innovation score [s]."""

    def __init__(self, model: NominalModel, gains: ObserverGains,
                 laws: list[TyreForce]) -> None:
        self.laws = laws
        self.observers = [WheelObserver(model, gains) for _ in laws]
        self.scores = [0.0] * len(laws)
        self.best = 0
        """Index of the observer the estimate comes from."""

    def reset(self) -> None:
        for o in self.observers:
            o.reset()
        self.scores = [0.0] * len(self.observers)
        self.best = 0

    def step(self, dt_s: float, clamp_force_n: float, speed_mps: float,
             sample_radps: float = math.nan, sample_age_s: float = 0.0) -> float:
        """As ``WheelObserver.step``, for every shape; the best one's estimate [rad/s]."""
        for k, (o, law) in enumerate(zip(self.observers, self.laws, strict=True)):
            o.step(dt_s, clamp_force_n, speed_mps, law, sample_radps, sample_age_s)
            if not math.isnan(sample_radps) and not math.isnan(o.innovation_radps):
                w = min(1.0, self._sample_weight(o))
                self.scores[k] += w * (o.innovation_radps ** 2 - self.scores[k])
        self.best = min(range(len(self.scores)), key=self.scores.__getitem__)
        return self.observers[self.best].omega_radps

    def _sample_weight(self, o: WheelObserver) -> float:
        interval = o.sample_interval_s
        return 1.0 if math.isnan(interval) else 1.0 - math.exp(-interval / self.SCORE_TIME_S)

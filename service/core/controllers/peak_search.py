"""The optimal slip found on the measured friction curve, not read off a model alone
(``docs/derivation.md`` section 6).

The estimator's ``Theta_hat`` fits a whole curve over a 1 s window. At a nearly constant slip
only the curve's value and slope at the operating point are in the data, and the load on the
wheel rises as lift falls: a slip that drifts up while the load grows looks like friction that
grows with slip, and the model's optimum follows the slip up. This search measures the slope
where the wheel is instead, from the probing dither alone:

- the slip, filtered as eq. (7) filters the regressor (``slip_f``), and the filtered friction
  acceleration ``y`` of eq. (8) are high-passed twice (``highpass_s``): the load's slow change
  and the reference's own ramps drop out, the dither stays;
- both are demodulated at the dither frequency over ``window_s``, and the ratio of their
  components gives the measured slope ``s = (dy/dslip)/y`` [1/slip], relative to the
  friction at the operating point, so it does not depend on the load;
- a step to where the candidate's exponential puts the peak, from the measured slope and the
  model's curvature ``F''/F`` at the operating point: with ``a = -(F''/F)/c2``, the slope
  ``F'/F`` falls from ``s`` to 0 over ``ln(a/(a - s))/c2`` of slip (to first order Newton's
  ``-s/(F''/F)``, which undershoots from below a Burckhardt peak: its curvature fades towards
  the peak). Limited to ``step_fraction`` of the estimate, it is followed by the estimate with
  ``time_constant_s``. At the peak ``s = 0`` whatever the model's curvature, so the fixed
  point is the true peak; a wrong curvature changes only the rate.
"""

from __future__ import annotations

import math

_CAP_WINDOWS = 3.0
"""Windows of slope readings that the model's optimum may hold a rise of the estimate."""


class PeakSearch:
    """The measured-slope search around the slip being tracked; one per wheel."""

    __slots__ = ("_c_lc", "_c_ls", "_c_yc", "_c_ys", "_capped_s", "_highpass_s", "_lam_f",
                 "_lam_hp1", "_lam_lp1", "_lam_lp2", "_lam_op", "_lam_prev", "_off_limit_s",
                 "_quiet_s", "_started", "_step_fraction", "_time_constant_s", "_window_s",
                 "_y_hp1", "_y_lp1", "_y_lp2", "_y_mean", "estimate", "slope_per_slip", "valid")

    def __init__(self, highpass_s: float, window_s: float, step_fraction: float,
                 time_constant_s: float) -> None:
        if min(highpass_s, window_s, step_fraction, time_constant_s) <= 0.0:
            raise ValueError("peak search: every time constant and the step must be > 0")
        self._highpass_s = highpass_s
        self._window_s = window_s
        self._step_fraction = step_fraction
        self._time_constant_s = time_constant_s
        self._started = False
        self._quiet_s = 0.0
        self._capped_s = 0.0
        self._off_limit_s = window_s
        self._lam_prev = self._lam_f = self._lam_op = 0.0
        self._lam_lp1 = self._lam_lp2 = self._lam_hp1 = 0.0
        self._y_lp1 = self._y_lp2 = self._y_hp1 = self._y_mean = 0.0
        self._c_ls = self._c_lc = self._c_ys = self._c_yc = 0.0
        self.estimate = math.nan
        """The searched optimal slip [-]; NaN until ``seed``."""
        self.slope_per_slip = 0.0
        """The measured relative slope (dy/dslip)/y at the operating point [1/slip]."""
        self.valid = False
        """Whether the dither has excited the regression enough for a slope."""

    @property
    def filtered_slip(self) -> float:
        """The slip through the filter of eq. (7) (trapezoid, as Psi_f) [-]."""
        return self._lam_f

    def reset(self) -> None:
        """Forget the regression and the estimate (a runway change, the sweep's end); no
        slope is read until a window of new samples is in."""
        self._c_ls = self._c_lc = self._c_ys = self._c_yc = 0.0
        self._quiet_s = 0.0
        self.estimate = math.nan
        self.valid = False

    def seed(self, slip: float) -> None:
        """Start the estimate at ``slip`` if it has none."""
        if math.isnan(self.estimate):
            self.estimate = slip

    def update(self, slip: float, y_radps2: float, filter_time_constant_s: float, dt_s: float,
               dither_amplitude: float, dither_phase_rad: float) -> None:
        """One sample: ``slip`` measured, ``y_radps2`` the filtered friction acceleration of
        eq. (8), ``filter_time_constant_s`` kappa of eq. (7), the dither's amplitude [-] and
        phase [rad] in the reference. The slope is valid while the slip's component at the
        dither frequency reaches 0.15 of the dither amplitude, and from one window after the
        high-passed slip last went beyond 3x the dither amplitude."""
        if not self._started:
            self._started = True
            self._lam_prev = self._lam_f = self._lam_op = slip
            self._lam_lp1 = self._lam_lp2 = slip
            self._y_lp1 = self._y_lp2 = self._y_mean = y_radps2
        a = math.exp(-dt_s / filter_time_constant_s)
        # slip_f: the slip through the filter of eq. (7), trapezoid as Psi_f, so that y against
        # it is the local slope of Theta^T Psi.
        self._lam_f = a * self._lam_f + (1.0 - a) * 0.5 * (slip + self._lam_prev)
        self._lam_prev = slip
        # Two first-order high-passes: a ramp (the reference moving, the load growing as lift
        # falls) leaves no offset, which a single one would leave and the demodulation
        # would read as slope.
        k_hp = 1.0 - math.exp(-dt_s / self._highpass_s)
        self._lam_lp1 += k_hp * (self._lam_f - self._lam_lp1)
        self._lam_hp1 = self._lam_f - self._lam_lp1
        self._lam_lp2 += k_hp * (self._lam_hp1 - self._lam_lp2)
        l_hp = self._lam_hp1 - self._lam_lp2
        self._y_lp1 += k_hp * (y_radps2 - self._y_lp1)
        self._y_hp1 = y_radps2 - self._y_lp1
        self._y_lp2 += k_hp * (self._y_hp1 - self._y_lp2)
        y_hp = self._y_hp1 - self._y_lp2
        # Demodulation at the dither (both quadratures: the slip lags the reference).
        sn, cs = math.sin(dither_phase_rad), math.cos(dither_phase_rad)
        k_w = 1.0 - math.exp(-dt_s / self._window_s)
        self._c_ls += k_w * (l_hp * sn - self._c_ls)
        self._c_lc += k_w * (l_hp * cs - self._c_lc)
        self._c_ys += k_w * (y_hp * sn - self._c_ys)
        self._c_yc += k_w * (y_hp * cs - self._c_yc)
        self._y_mean += k_w * (y_radps2 - self._y_mean)
        self._lam_op += k_w * (slip - self._lam_op)
        # A high-passed slip beyond 3x the dither moved for another reason (a release by the
        # EMA on its own, a lock): no slope is read until one window after it.
        if abs(l_hp) > 3.0 * dither_amplitude:
            self._quiet_s = 0.0
        self._quiet_s += dt_s
        power = self._c_ls * self._c_ls + self._c_lc * self._c_lc
        low = 0.15 * dither_amplitude
        self.valid = (power >= low * low and self._y_mean > 0.0
                      and self._quiet_s >= self._window_s)
        if self.valid:
            self.slope_per_slip = ((self._c_ys * self._c_ls + self._c_yc * self._c_lc)
                                   / power / self._y_mean)

    def step(self, curvature_per_slip2: float, exponent_per_slip: float, model_slip: float,
             slip_min: float, slip_max: float, dt_s: float,
             at_torque_limit: bool = False) -> float:
        """Move the estimate towards ``slip_op + ln(a/(a - s))/c2`` [-], the peak of the
        candidate's exponential through the measured slope ``s``: ``curvature_per_slip2`` is
        the model's F''/F at the operating point [1/slip^2] (< 0), ``exponent_per_slip`` its
        c2 [1/slip], and ``a = -curvature/c2``. A slope at or above ``a`` (no peak on that
        exponential) steps by the limit. The estimate stays put while the slope is not valid
        or the curvature is not negative. The tangent's Newton step, ``-s/curvature``, had a
        fixed point below a steep peak: on ``ice`` (0.0315) from 0.020 it reached 0.023, the
        reference runs 0.2/v below the estimate, and the search settled at 0.025.

        On the rising side (``s > 0``) with both the step's target and the model's optimum
        ``model_slip`` above the estimate, the estimate goes at once to the lower of the two,
        and the model caps it. Everywhere else it follows the step with ``time_constant_s``.

        Once the model is trusted (``model_slip`` > 0), the estimate does not rise above the
        model's optimum: a slope read while the reference climbs (or while the load grows as
        lift dumps) reads ahead, and without the cap that positive feedback took a dry wheel's
        estimate from 0.1 to 0.40 against a 0.17 peak after a fault re-entry.

        ``at_torque_limit`` (the brake is at its torque limit): the estimate does not rise,
        and does not fall below the operating slip. The slip then follows the brake's torque
        limit, not the dither: a reference above it is one the brake cannot reach, and the
        slope read there is not the curve's (on ``pad-friction-low`` it read -0.2 to -0.4
        /slip at 0.08, below a 0.17 peak, and took gradient-adaptive's estimate to 0.06:
        0.650). For one window after the limit the estimate rises only with
        ``time_constant_s``, not at once: the slope is demodulated over ``window_s``, so
        until a window of samples off the limit is in, the reading still holds samples taken
        at it. Where the command touched the limit and left it from one sample to the next,
        one sample off it took the estimate at once to a newly selected candidate's model
        optimum (0.125 to 0.19 on a 0.118 peak), and the wheel crossed the peak at 13 m/s and
        locked for 0.012 s (``heavy``, surfaces drawn with seed 14, surface 132)."""
        self._off_limit_s = 0.0 if at_torque_limit else self._off_limit_s + dt_s
        may_rise = not at_torque_limit
        if math.isnan(self.estimate) or not self.valid or curvature_per_slip2 >= 0.0:
            return self.estimate
        op = self._lam_op
        limit = self._step_fraction * max(op, self.estimate)
        slope = self.slope_per_slip
        reach = -curvature_per_slip2 / exponent_per_slip
        step = math.log(reach / (reach - slope)) / exponent_per_slip if slope < reach else limit
        step = min(limit, max(-limit, step))
        target = min(slip_max, max(slip_min, op + step))
        # The slope's sign says on which side of the operating slip the peak lies: an
        # estimate is not moved against it (the operating slip lags a rising reference).
        if self.slope_per_slip > 0.0:
            target = max(target, self.estimate)
        else:
            target = min(target, self.estimate)
        if not may_rise:
            # Nor below the slip the brake holds there: that slip is the most the brake gives.
            target = min(self.estimate, max(target, op))
        # The cap holds a rise for at most _CAP_WINDOWS windows of positive slope: a reading
        # biased by a climb lasts about one window, a model that fits the wrong curve for good.
        if model_slip > 0.0 and target > max(model_slip, self.estimate) \
                and self._capped_s < _CAP_WINDOWS * self._window_s:
            self._capped_s += dt_s
            target = max(model_slip, self.estimate)
        elif self.slope_per_slip <= 0.0:
            self._capped_s = 0.0
        if self._off_limit_s >= self._window_s and self.slope_per_slip > 0.0 \
                and min(target, model_slip) > self.estimate:
            self.estimate = min(target, model_slip)
        else:
            self.estimate += (1.0 - math.exp(-dt_s / self._time_constant_s)) * (
                target - self.estimate)
        return self.estimate


_HALF_OCTAVE = math.sqrt(2.0)


class PeakSweep:
    """The first look at the curve (``docs/derivation.md`` section 6): from the slip it is
    started at, the reference rises exponentially, ``start * exp(t / time_constant_s)``, never
    more than ``lead_ratio`` times the slip the wheel has reached, and the filtered friction
    acceleration ``y`` of eq. (8) is recorded against the slip filtered the same way (eq. (7)).
    The sweep ends when ``y`` has fallen ``drop_fraction`` below its largest value at a higher
    slip (the peak is passed), when ``y`` grows with an elasticity below ``min_elasticity``
    over a half octave of slip (a flat top), when the reference reaches ``slip_max``, or when
    the brake is at its torque limit; ``peak_slip`` is then the slip at the largest ``y``, and
    at the torque limit not below the slip the sweep started from. An
    exponential sweep spends the same time on every octave of slip, as the peaks are spread
    (log-uniform in 0.03-0.45), and overshoots each peak by the same fraction of it."""

    __slots__ = ("_drop_fraction", "_lam_f", "_lam_mark", "_lam_prev", "_lead_ratio",
                 "_min_elasticity", "_start_slip", "_started", "_time_constant_s", "_y", "_y_mark",
                 "_y_max", "active", "peak_slip", "reference")

    def __init__(self, time_constant_s: float, drop_fraction: float,
                 lead_ratio: float, min_elasticity: float) -> None:
        if min(time_constant_s, drop_fraction) <= 0.0 or lead_ratio <= 1.0:
            raise ValueError("peak sweep: the time constant and the drop must be > 0, the "
                             "lead ratio > 1")
        self._time_constant_s = time_constant_s
        self._drop_fraction = drop_fraction
        self._lead_ratio = lead_ratio
        self._min_elasticity = min_elasticity
        self._lam_mark = self._y_mark = 0.0
        self._start_slip = 0.0
        self._started = False
        self._lam_f = self._lam_prev = 0.0
        self._y = self._y_max = 0.0
        self.active = False
        """Whether the sweep drives the reference."""
        self.peak_slip = math.nan
        """The slip at the largest friction seen [-]; NaN before a sweep ends."""
        self.reference = 0.0
        """The sweep's slip reference [-]."""

    def start(self, slip_from: float) -> None:
        """Begin a sweep at ``slip_from`` [-] (the first braking, a runway change); > 0, or
        the exponential rise would run away downwards."""
        if not slip_from > 0.0:
            raise ValueError(f"peak sweep: a start at slip {slip_from} is not above 0")
        self.active = True
        self._start_slip = slip_from
        self.reference = slip_from
        self.peak_slip = math.nan
        self._y_max = 0.0
        self._lam_mark = self._y_mark = 0.0

    def update(self, slip: float, y_radps2: float, filter_time_constant_s: float,
               dt_s: float) -> None:
        """One sample of the measured slip and ``y`` (every step, as ``PeakSearch.update``)."""
        if not self._started:
            self._started = True
            self._lam_f = self._lam_prev = slip
        a = math.exp(-dt_s / filter_time_constant_s)
        self._lam_f = a * self._lam_f + (1.0 - a) * 0.5 * (slip + self._lam_prev)
        self._lam_prev = slip
        self._y = y_radps2
        if not self.active:
            return
        if y_radps2 > self._y_max and self._lam_f > 0.0:     # a braked sample of the curve
            self._y_max = y_radps2
            self.peak_slip = self._lam_f
        if self._lam_mark <= 0.0 and self._lam_f > 0.0 and y_radps2 > 0.0:
            self._lam_mark, self._y_mark = self._lam_f, y_radps2

    def step(self, slip: float, slip_max: float, resolution: float, at_torque_limit: bool,
             dt_s: float) -> float:
        """Advance the reference from the measured ``slip`` [-] and return it; the sweep ends
        (``active`` False) when the peak is passed (the friction has fallen while the slip
        went ``resolution`` [-] beyond the slip at its largest value), at ``slip_max`` or at
        the torque limit."""
        passed = (self._y_max > 0.0 and self._lam_f > self.peak_slip + resolution
                  and self._y < (1.0 - self._drop_fraction) * self._y_max)
        # Elasticity d ln y / d ln slip over each half octave of slip: the friction has
        # stopped growing with the slip (a flat top past a low peak) though it has not fallen.
        # Only from twice the resolution: below it, at touchdown speed, a half octave spans
        # about one of the encoder's slip quanta (0.23/v, 0.0046 at 50 m/s), and y steps by
        # the count-to-count noise (one count over kappa, ~40 rad/s^2), a fifth of a light
        # aircraft's friction there. On `light` (3.5 t) with a 0.38 peak at friction 0.41
        # (surfaces drawn with seed 14, surface 26), y read 196 then 155 at slip 0.015-0.017,
        # the sweep ended there, and the search took 3.5 s to climb to the peak (0.886).
        if self._lam_mark > 0.0 and self._lam_f >= _HALF_OCTAVE * self._lam_mark:
            if self._lam_mark >= 2.0 * resolution and (
                    self._y <= 0.0 or math.log(self._y / self._y_mark)
                    < self._min_elasticity * math.log(self._lam_f / self._lam_mark)):
                passed = True
            # The next half octave starts here; a mark needs a positive y, and without one
            # ``update`` takes the next.
            if self._y > 0.0:
                self._lam_mark, self._y_mark = self._lam_f, self._y
            else:
                self._lam_mark = self._y_mark = 0.0
        at_max = self.reference >= slip_max and self._lam_f >= slip_max / self._lead_ratio
        if passed or at_torque_limit or at_max:
            self.active = False
            if math.isnan(self.peak_slip):
                self.peak_slip = min(slip_max, max(slip, 0.0))
            if at_torque_limit and not passed:
                # The brake has no torque left before the peak is passed: the slip at the
                # largest friction so far says where the brake stopped, not where the peak
                # is, so the sweep does not end below the slip it started from. A sweep
                # restarted by the lift dumpers' load step (the runway-change detector fires
                # on it) ended at once at the torque limit on high-friction surfaces, at the
                # few samples of the step's slip dip: 0.032 on a 0.070 peak (surfaces drawn
                # with seed 14, surface 29: 0.950, and 0.963 with this).
                self.peak_slip = max(self.peak_slip, self._start_slip)
            return self.peak_slip
        self.reference = min(slip_max, self.reference * math.exp(dt_s / self._time_constant_s),
                             max(self.reference, self._lead_ratio * slip))
        return self.reference

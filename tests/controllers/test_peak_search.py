"""The peak search against a Burckhardt law it does not know: the slope it measures from the
dither, and the optimum it converges to, checked on the law's own slope and peak."""

from __future__ import annotations

import itertools
import math

import pytest

from plant_emulator.friction import Burckhardt
from plant_emulator.surfaces import burckhardt_from_peak
from service.core.controllers.peak_search import PeakSearch, PeakSweep

DT_S, KAPPA_S, DITHER_HZ = 0.002, 0.02, 3.0
SCALE = 0.3 / 0.95                       # R/J_w


def _search() -> PeakSearch:
    return PeakSearch(highpass_s=0.1, window_s=0.33, step_fraction=0.6, time_constant_s=0.25)


class _FilteredFriction:
    """y of eq. (8) for a known law: (R/J_w)*F_z*mu(slip) through the filter of eq. (7)."""

    def __init__(self, law: Burckhardt) -> None:
        self.law, self.y, self.prev = law, 0.0, math.nan

    def __call__(self, slip: float, load_n: float) -> float:
        now = SCALE * load_n * self.law.mu_and_slope(slip, 0.0)[0]
        prev = now if math.isnan(self.prev) else self.prev
        a = math.exp(-DT_S / KAPPA_S)
        self.y = a * self.y + (1.0 - a) * 0.5 * (now + prev)
        self.prev = now
        return self.y


def _measured_slope(law: Burckhardt, slip_op: float, load_rate_per_s: float,
                    slip_rate_per_s: float) -> float:
    """The search's slope after 3 s of a dithered slip (lagging its reference by 0.6 rad)
    around ``slip_op``, the load growing at ``load_rate_per_s`` of 20 kN, the slip ramping
    through ``slip_op`` at 3 s."""
    friction, search = _FilteredFriction(law), _search()
    amp = 0.0136
    for k in range(1500):
        t = k * DT_S
        phase = 2.0 * math.pi * DITHER_HZ * t
        slip = slip_op + slip_rate_per_s * (t - 3.0) + amp * math.sin(phase - 0.6)
        search.update(slip, friction(slip, 20000.0 * (1.0 + load_rate_per_s * t)), KAPPA_S,
                      DT_S, amp, phase)
    assert search.valid
    return search.slope_per_slip


@pytest.mark.parametrize("slip_op", [0.08, 0.17, 0.3])
def test_measured_slope_is_the_law_s_slope_under_a_growing_load(slip_op: float) -> None:
    """The load grows 10 %/s (lift falling), in step with time and so with any slow change:
    the two high-passes and the demodulation leave the law's slope relative to its friction,
    within 5 % (0.02 /slip at the peak)."""
    law = Burckhardt(1.2801, 23.99, 0.52)
    mu, slope = law.mu_and_slope(slip_op, 0.0)
    assert _measured_slope(law, slip_op, 0.1, 0.0) == pytest.approx(slope / mu, rel=0.05,
                                                                    abs=0.02)


def test_a_ramping_slip_reads_the_slope_a_little_ahead() -> None:
    """Measured limit: while the slip ramps at 0.02 /s the slope reads as F'' r / omega-like
    lead, +0.11 /slip at the dry peak, which puts the searched peak about
    0.11/10.7 = 0.01 above it while the reference climbs; steady, it is 0.01 /slip."""
    law = Burckhardt(1.2801, 23.99, 0.52)
    peak = law.peak(0.0)[0]
    assert abs(_measured_slope(law, peak, 0.0, 0.0)) < 0.02
    assert 0.05 < _measured_slope(law, peak, 0.0, 0.02) < 0.15


@pytest.mark.parametrize(("law", "slip_op"),
                         [(Burckhardt(0.857, 33.822, 0.347), 0.09),     # wet asphalt, peak 0.131
                          (Burckhardt(1.0, 40.0, 0.3), 0.09)])          # in no table, peak 0.122
def test_one_step_from_below_lands_on_the_peak_of_the_law_s_exponential(
        law: Burckhardt, slip_op: float) -> None:
    """From a slip well below the peak, with the law's own curvature and exponent, one step
    lands within 5 % of the peak: the step follows the exponential's slope to zero. The
    tangent's Newton step, ``-s/(F''/F)``, falls 12-14 % short of these peaks."""
    c1, c2 = law.c1, law.c2
    peak = law.peak(0.0)[0]
    friction, search = _FilteredFriction(law), _search()
    amp = 0.01
    for k in range(1500):
        phase = 2.0 * math.pi * DITHER_HZ * k * DT_S
        slip = slip_op + amp * math.sin(phase - 0.6)
        search.update(slip, friction(slip, 20000.0), KAPPA_S, DT_S, amp, phase)
    assert search.valid
    search.seed(slip_op)
    mu = law.mu_and_slope(slip_op, 0.0)[0]
    curvature = -c1 * c2 * c2 * math.exp(-c2 * slip_op) / mu                  # F''/F
    newton = slip_op - search.slope_per_slip / curvature
    assert newton < 0.9 * peak
    assert search.step(curvature, c2, 0.5, 0.02, 0.5, DT_S) == pytest.approx(peak, rel=0.05)


@pytest.mark.parametrize("wrong", [0.7, 1.5])
@pytest.mark.parametrize(("peak_slip", "peak_mu", "falloff"),
                         [(0.05, 1.3, 0.6), (0.17, 0.5, 0.8), (0.40, 0.9, 0.45)])
def test_the_search_converges_to_the_true_peak_from_the_initial_slip(
        peak_slip: float, peak_mu: float, falloff: float, wrong: float) -> None:
    """A wheel that tracks the estimate (with the dither, a 0.1 s lag) on a surface in no
    table, from 0.1, with a curvature that is the law's times ``wrong``: within 5 % of the
    true optimum after 6 s."""
    c1, c2, c3 = burckhardt_from_peak(peak_slip, peak_mu, falloff)
    law = Burckhardt(c1, c2, c3)
    friction, search = _FilteredFriction(law), _search()
    search.seed(0.1)
    slip = 0.1
    for k in range(3000):
        t = k * DT_S
        phase = 2.0 * math.pi * DITHER_HZ * t
        amp = max(0.01, 0.08 * search.estimate)
        slip += (DT_S / 0.1) * (search.estimate - slip)
        measured = slip + amp * math.sin(phase)
        search.update(measured, friction(measured, 20000.0), KAPPA_S, DT_S, amp, phase)
        mu = law.mu_and_slope(slip, 0.0)[0]
        curvature = -wrong * c1 * c2 * c2 * math.exp(-c2 * slip) / mu     # wrong x F''/F
        search.step(curvature, c2, 0.5, 0.02, 0.5, DT_S)
    assert search.estimate == pytest.approx(peak_slip, rel=0.05)


def _held_at(law: Burckhardt, start: float, held: float, limit_steps: int,
             steps: int = 1500) -> list[float]:
    """The search's estimate at every step of a dithered slip around ``held``, with the brake
    at its torque limit for the first ``limit_steps`` steps."""
    c1, c2 = law.c1, law.c2
    friction, search = _FilteredFriction(law), _search()
    search.seed(start)
    estimates = []
    for k in range(steps):
        t = k * DT_S
        phase = 2.0 * math.pi * DITHER_HZ * t
        amp = max(0.01, 0.08 * held)
        measured = held + amp * math.sin(phase)
        search.update(measured, friction(measured, 20000.0), KAPPA_S, DT_S, amp, phase)
        mu = law.mu_and_slope(held, 0.0)[0]
        estimates.append(search.step(-c1 * c2 * c2 * math.exp(-c2 * held) / mu, c2, 0.5, 0.02,
                                     0.5, DT_S, at_torque_limit=k < limit_steps))
    return estimates


def test_at_the_torque_limit_the_estimate_does_not_rise() -> None:
    """Below a 0.40 peak the measured slope is positive, and the estimate climbs from 0.1;
    with the brake at its torque limit it stays at 0.1. Above the peak it comes down, and at
    the torque limit not below the slip the brake holds."""
    law = Burckhardt(*burckhardt_from_peak(0.40, 0.9, 0.45))
    assert _held_at(law, 0.1, 0.1, 0)[-1] > 0.15
    assert _held_at(law, 0.1, 0.1, 1500)[-1] == 0.1
    assert _held_at(law, 0.48, 0.48, 0)[-1] < 0.46
    assert 0.445 < _held_at(law, 0.48, 0.45, 1500)[-1] < 0.46


def test_for_one_window_after_the_torque_limit_the_estimate_does_not_jump() -> None:
    """The slope is demodulated over the search's window (0.33 s), so a reading still holds
    samples of the torque limit for a window after the brake leaves it. Below a 0.40 peak,
    with the model's optimum at 0.5, the estimate held at 0.1 by the limit moves in that
    window by at most the search's time-constant step (0.25 s: under 0.8 % of the gap a
    step), not at once to the step's target (0.05 above it), and climbs after it."""
    law = Burckhardt(*burckhardt_from_peak(0.40, 0.9, 0.45))
    window_steps = round(0.33 / DT_S)
    estimates = _held_at(law, 0.1, 0.1, 600)
    assert max(estimates[:600]) == 0.1
    in_window = estimates[599:600 + window_steps - 1]
    step_bound = (1.0 - math.exp(-DT_S / 0.25)) * (0.5 - 0.1)
    assert max(b - a for a, b in itertools.pairwise(in_window)) <= step_bound
    assert estimates[-1] > 0.15


def _sweep(peak_slip: float, peak_mu: float, falloff: float,
           load_rate_per_s: float) -> tuple[float, float, float]:
    """A wheel whose slip follows the sweep's reference with a 0.05 s lag from a standstill of
    the brake (slip 0), on a law in no table, the load growing at ``load_rate_per_s`` of
    20 kN: (the sweep's peak slip, the largest slip reached, the sweep's duration [s])."""
    law = Burckhardt(*burckhardt_from_peak(peak_slip, peak_mu, falloff))
    friction = _FilteredFriction(law)
    sweep = PeakSweep(time_constant_s=0.2, drop_fraction=0.02, lead_ratio=1.5,
                      min_elasticity=0.05)
    sweep.start(0.1)
    slip = slip_max = t = 0.0
    while sweep.active:
        assert t < 2.0, "the sweep did not end"
        reference = sweep.step(slip, 0.5, 0.01, False, DT_S)
        slip += (DT_S / 0.05) * (reference - slip)
        sweep.update(slip, friction(slip, 20000.0 * (1.0 + load_rate_per_s * t)), KAPPA_S,
                     DT_S)
        slip_max, t = max(slip_max, slip), t + DT_S
    return sweep.peak_slip, slip_max, t


@pytest.mark.parametrize(("peak_slip", "peak_mu", "falloff"),
                         [(0.03, 1.0, 0.92), (0.03, 1.2, 0.41), (0.06, 0.3, 0.7),
                          (0.17, 1.2, 0.6), (0.28, 1.3, 0.44), (0.40, 0.9, 0.92),
                          (0.44, 0.6, 0.5)])
@pytest.mark.parametrize("load_rate_per_s", [0.0, 0.1])
def test_the_sweep_finds_the_peak_of_a_law_it_does_not_know(
        peak_slip: float, peak_mu: float, falloff: float, load_rate_per_s: float) -> None:
    """From 0.1, on laws in no table with peaks from 0.03 to 0.44, steep and flat fall-offs,
    with the load steady or growing 10 %/s: the sweep ends within 0.6 s, at a slip whose
    friction is within 4 % of the peak's, and the wheel never goes past max(0.5, (1 + peak)/2)
    (the lock criterion). Measured limit: a peak below 0.1 is passed during the clamp-up,
    faster than the filters' 20 ms, and the largest filtered friction comes after it. On the
    steep 0.03 peak the sweep ends at 0.083-0.087 (friction 0.969-0.971 of the peak's), and
    the search takes it down from there."""
    law = Burckhardt(*burckhardt_from_peak(peak_slip, peak_mu, falloff))
    found, deepest, duration_s = _sweep(peak_slip, peak_mu, falloff, load_rate_per_s)
    assert duration_s < 0.6
    assert law.mu_and_slope(found, 0.0)[0] >= 0.96 * peak_mu
    assert deepest < max(0.5, (1.0 + peak_slip) / 2.0)


@pytest.mark.parametrize(("start", "ends_at"), [(0.05, 0.08), (0.1, 0.1)])
def test_at_the_torque_limit_the_sweep_ends_where_it_is(start: float, ends_at: float) -> None:
    """A brake at its torque limit cannot follow the sweep upwards: it ends at once, at the
    slip of the largest friction so far, and not below the slip it started from (that slip
    is where the brake stopped, not where the peak is: a sweep restarted by a load step ended
    at the few samples of the step's slip dip)."""
    sweep = PeakSweep(time_constant_s=0.2, drop_fraction=0.02, lead_ratio=1.5,
                      min_elasticity=0.05)
    sweep.start(start)
    sweep.update(0.08, 100.0, KAPPA_S, DT_S)
    assert sweep.step(0.08, 0.5, 0.01, True, DT_S) == pytest.approx(ends_at)
    assert not sweep.active


def test_a_sweep_that_passed_the_peak_ends_there_even_at_the_torque_limit() -> None:
    """The start is a floor only for a sweep the torque limit cut short: one that has seen
    the friction fall past its largest value ends at that value's slip."""
    sweep = PeakSweep(time_constant_s=0.2, drop_fraction=0.02, lead_ratio=1.5,
                      min_elasticity=0.05)
    sweep.start(0.1)
    for slip, y in ((0.05, 80.0), (0.06, 100.0), (0.08, 90.0), (0.09, 85.0)):
        for _ in range(20):     # long enough for the filtered slip to reach each step
            sweep.update(slip, y, KAPPA_S, DT_S)
    assert sweep.step(0.09, 0.5, 0.01, True, DT_S) < 0.07
    assert not sweep.active


def test_the_sweep_takes_a_friction_that_falls_to_zero_or_below() -> None:
    """A friction reading at or below 0 (a wheel spinning up, a sensor glitch) while the sweep
    runs: it ends or goes on, but never takes a log of a non-positive ratio."""
    sweep = PeakSweep(time_constant_s=0.2, drop_fraction=0.02, lead_ratio=1.5,
                      min_elasticity=0.05)
    sweep.start(0.1)
    slip = 0.02
    for y in (100.0, 120.0, 0.0, -50.0, 80.0, 150.0, 160.0):
        for _ in range(60):
            slip *= 1.005
            sweep.update(slip, y, KAPPA_S, DT_S)
            reference = sweep.step(slip, 0.5, 0.01, False, DT_S)
            assert math.isfinite(reference)


def test_below_twice_the_resolution_noise_is_not_a_flat_top() -> None:
    """The encoder's count-to-count noise at a light aircraft's low friction: the reading
    falls from 150 to 140 over the half octave from slip 0.011 to 0.016. Below 0.02 (twice
    the 0.01 resolution) that is not a flat top, and the sweep goes on (it ended there on
    `light`); the same fall above 0.02 ends it."""
    sweep = PeakSweep(time_constant_s=0.2, drop_fraction=0.02, lead_ratio=1.5,
                      min_elasticity=0.05)
    sweep.start(0.1)

    def hold(slip: float, y: float, samples: int) -> None:
        for _ in range(samples):
            sweep.update(slip, y, KAPPA_S, DT_S)
            sweep.step(slip, 0.5, 0.01, False, DT_S)

    hold(0.011, 150.0, 100)
    hold(0.016, 140.0, 100)         # the filtered slip passes sqrt(2) x 0.011
    assert sweep.active, "noise below slip 0.02 ended the sweep"
    hold(0.05, 140.0, 200)
    assert not sweep.active

"""The surface generator: a drawn (peak slip, peak friction, fall-off) is the Burckhardt law's,
checked on the law itself (``friction.Burckhardt.peak`` and ``mu_and_slope``)."""

from __future__ import annotations

import math

import pytest

from plant_emulator.friction import SURFACES, Burckhardt
from plant_emulator.scenario import load_scenario
from plant_emulator.surfaces import (
    FALLOFF_RANGE,
    PEAK_MU_RANGE,
    PEAK_SLIP_RANGE,
    burckhardt_from_peak,
    draw_surfaces,
    runway_optimal_slip,
)
from service.core.metrics import LOCK_SLIP, lock_slip


@pytest.mark.parametrize("peak_slip", [0.03, 0.1, 0.25, 0.45])
@pytest.mark.parametrize("peak_mu", [0.05, 0.7, 1.4])
@pytest.mark.parametrize("falloff", [0.4, 0.7, 0.95])
def test_coefficients_give_the_drawn_peak_and_falloff(peak_slip: float, peak_mu: float,
                                                      falloff: float) -> None:
    c1, c2, c3 = burckhardt_from_peak(peak_slip, peak_mu, falloff)
    law = Burckhardt(c1, c2, c3)
    slip, mu = law.peak(0.0)
    assert slip == pytest.approx(peak_slip, rel=1e-9)
    assert mu == pytest.approx(peak_mu, rel=1e-9)
    assert law.mu_and_slope(1.0, 0.0)[0] / mu == pytest.approx(falloff, rel=1e-9)
    assert law.mu_and_slope(peak_slip, 0.0)[1] == pytest.approx(0.0, abs=1e-9 * c1 * c2)


def test_the_table_s_dry_asphalt_is_recovered_from_its_own_peak() -> None:
    """An independent check of the solution: dry asphalt's (c1, c2, c3) from the three
    numbers its own law gives."""
    law = Burckhardt(*SURFACES["dry-asphalt"])
    slip, mu = law.peak(0.0)
    c = burckhardt_from_peak(slip, mu, law.mu_and_slope(1.0, 0.0)[0] / mu)
    assert c == pytest.approx(SURFACES["dry-asphalt"], rel=1e-6)


def test_unreachable_or_invalid_surfaces_are_refused() -> None:
    for args in [(0.0, 1.0, 0.5), (0.5, 1.0, 0.5), (0.2, 0.0, 0.5), (0.2, 1.0, 1.0)]:
        with pytest.raises(ValueError):
            burckhardt_from_peak(*args)


def test_the_draw_is_seeded_within_its_ranges_and_log_uniform_in_peak_slip() -> None:
    drawn = draw_surfaces(400, 14)
    assert drawn[:10] == draw_surfaces(10, 14)
    assert drawn != draw_surfaces(400, 15)
    for s in drawn:
        assert PEAK_SLIP_RANGE[0] <= s.peak_slip <= PEAK_SLIP_RANGE[1]
        assert PEAK_MU_RANGE[0] <= s.peak_mu <= PEAK_MU_RANGE[1]
        assert FALLOFF_RANGE[0] <= s.falloff_ratio <= FALLOFF_RANGE[1]
    # log-uniform: the geometric mid-point splits the draw in half (binomial, 400 draws)
    mid = math.sqrt(PEAK_SLIP_RANGE[0] * PEAK_SLIP_RANGE[1])
    below = sum(1 for s in drawn if s.peak_slip < mid)
    assert 160 <= below <= 240, below


def test_lock_threshold_follows_the_runway_s_highest_optimum() -> None:
    assert lock_slip(None) == LOCK_SLIP
    assert lock_slip(0.0) == LOCK_SLIP
    assert lock_slip(0.45) == pytest.approx(0.725)
    dry = load_scenario("dry-ice-patch").plant
    assert runway_optimal_slip(dry) == pytest.approx(
        math.log(1.2801 * 23.99 / 0.52) / 23.99)       # dry asphalt beats the ice's 0.031

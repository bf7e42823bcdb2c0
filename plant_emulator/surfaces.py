"""Random Burckhardt surfaces for the surfaces bench: a surface is drawn as three physical
numbers (peak slip, peak friction, fall-off ``mu(1)/mu_peak``) and solved for ``c1, c2, c3``.

The solution (``docs/derivation.md`` section 10): with ``x = c2*lambda*``, the peak condition
``c1*c2*exp(-x) = c3`` gives

    mu_peak = c1*(1 - (1 + x)*exp(-x))
    rho(x)  = mu(1)/mu_peak = (1 - exp(-x/lambda*) - (x/lambda*)*exp(-x)) / (1 - (1 + x)*exp(-x))

``rho`` rises monotonically in ``x`` towards 1 (a flat plateau, ``c3 -> 0``), so ``x`` is found by
bisection, then ``c2 = x/lambda*``, ``c1 = mu_peak/(1 - (1 + x)*exp(-x))``, ``c3 = c1*c2*exp(-x)``.
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

from plant_emulator.friction import make_law
from plant_emulator.params import FrictionPatch, PlantParams, Runway

PEAK_SLIP_RANGE = (0.03, 0.45)
"""Peak slip, drawn log-uniform [-]."""
PEAK_MU_RANGE = (0.05, 1.4)
"""Peak friction coefficient, drawn uniform [-]."""
FALLOFF_RANGE = (0.4, 0.95)
"""Fall-off ``mu(1)/mu_peak``, drawn uniform [-]."""


@dataclass(frozen=True, slots=True)
class DrawnSurface:
    """One random surface: what was drawn and the Burckhardt coefficients that realise it."""

    index: int
    peak_slip: float
    peak_mu: float
    falloff_ratio: float
    c1: float
    c2: float
    c3: float


def _falloff_ratio(x: float, peak_slip: float) -> float:
    """rho(x) = mu(1)/mu_peak of the Burckhardt law with c2*lambda* = x [-]."""
    ex = math.exp(-x)
    c2 = x / peak_slip
    return (1.0 - math.exp(-c2) - c2 * ex) / (1.0 - (1.0 + x) * ex)


def burckhardt_from_peak(peak_slip: float, peak_mu: float,
                         falloff_ratio: float) -> tuple[float, float, float]:
    """``(c1, c2, c3)`` of the Burckhardt law ``c1*(1 - exp(-c2*s)) - c3*s`` whose peak is
    ``peak_mu`` at slip ``peak_slip`` and whose friction at slip 1 is ``falloff_ratio*peak_mu``.

    ValueError unless ``0 < peak_slip < 0.5``, ``peak_mu > 0`` and ``0 < falloff_ratio < 1``
    (a peak at or beyond 0.5 has no fall-off in (0, 1) for every ratio)."""
    if not (0.0 < peak_slip < 0.5 and peak_mu > 0.0 and 0.0 < falloff_ratio < 1.0):
        raise ValueError(f"surface: need 0 < peak_slip < 0.5, peak_mu > 0, 0 < falloff < 1; "
                         f"got {peak_slip}, {peak_mu}, {falloff_ratio}")
    lo, hi = 1e-3, 60.0
    if not _falloff_ratio(lo, peak_slip) < falloff_ratio < _falloff_ratio(hi, peak_slip):
        raise ValueError(f"surface: fall-off {falloff_ratio} unreachable at peak slip "
                         f"{peak_slip}")
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if _falloff_ratio(mid, peak_slip) < falloff_ratio:
            lo = mid
        else:
            hi = mid
    x = 0.5 * (lo + hi)
    c2 = x / peak_slip
    c1 = peak_mu / (1.0 - (1.0 + x) * math.exp(-x))
    return c1, c2, c1 * c2 * math.exp(-x)


def draw_surfaces(count: int, seed: int) -> list[DrawnSurface]:
    """``count`` surfaces from ``random.Random(seed)``: peak slip log-uniform in
    ``PEAK_SLIP_RANGE``, peak friction uniform in ``PEAK_MU_RANGE``, fall-off uniform in
    ``FALLOFF_RANGE``. The same seed gives the same list, and a shorter list is a prefix."""
    rng = random.Random(seed)
    lo, hi = math.log(PEAK_SLIP_RANGE[0]), math.log(PEAK_SLIP_RANGE[1])
    out = []
    for k in range(count):
        peak_slip = math.exp(rng.uniform(lo, hi))
        peak_mu = rng.uniform(*PEAK_MU_RANGE)
        falloff = rng.uniform(*FALLOFF_RANGE)
        c1, c2, c3 = burckhardt_from_peak(peak_slip, peak_mu, falloff)
        out.append(DrawnSurface(k, peak_slip, peak_mu, falloff, c1, c2, c3))
    return out


def with_uniform_burckhardt(params: PlantParams, surface: str,
                            coefficients: tuple[float, float, float]) -> PlantParams:
    """``params`` on a runway that is one Burckhardt surface ``(c1, c2, c3)`` under every
    braked wheel, named ``surface``."""
    patch = FrictionPatch(0.0, surface, "burckhardt", (*coefficients, 0.0))
    return dataclasses.replace(params, runway=Runway(
        tuple((patch,) for _ in range(params.aircraft.braked_wheels))))


def runway_optimal_slip(params: PlantParams) -> float:
    """The largest true optimal slip over every patch of the runway, at standstill (the speed
    term only lowers it) [-]: what ``service.core.metrics.lock_slip`` takes."""
    return max(make_law(p.model, p.coefficients).peak(0.0)[0]
               for patches in params.runway.patches_by_wheel for p in patches)

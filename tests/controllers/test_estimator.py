"""The auxiliary filter of eqs. (6)-(9) in discrete time, against an exactly integrated wheel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.friction import SURFACES
from service.core.controllers.estimator import EstimatorGains, SurfaceBank, log_spaced

RADIUS_M, INERTIA_KGM2, LOAD_N = 0.3, 0.95, 22000.0
DT_S = 0.002                      # the controller's 500 Hz
SUBSTEPS = 40                     # the wheel is integrated 40x finer than it is sampled


def _slip(t_s: float) -> float:
    """A landing's slip: a 50 ms rise to 0.17, then the +-0.01, 3 Hz probing dither."""
    return 0.17 * (1.0 - math.exp(-t_s / 0.05)) + 0.01 * math.sin(2.0 * math.pi * 3.0 * t_s)


def _known_accel_radps2(t_s: float) -> float:
    """F of eq. (6): the brake torque building with the slip, and moving with the dither."""
    return -7000.0 * (1.0 - math.exp(-t_s / 0.05)) - 300.0 * math.sin(
        2.0 * math.pi * 3.0 * t_s + 1.0)


def _one_candidate_bank(c2: float) -> tuple[EstimatorGains, SurfaceBank]:
    """The H law on one candidate, its filter at kappa = 20 ms."""
    gains = EstimatorGains(filter_time_constant_s=0.02, forgetting_per_s=1.0,
                           sigma_h_per_s=5000.0, sigma_ft_nps=5000.0, peak_slip_min=0.02,
                           peak_slip_max=0.5, gamma_gradient=0.0)
    return gains, SurfaceBank((c2,), gains, wheel_radius_m=RADIUS_M,
                              wheel_inertia_kgm2=INERTIA_KGM2, initial_theta1_n=12000.0,
                              initial_peak_slip=0.1, use_h=True)


def test_windowed_least_squares_of_the_filtered_regression_is_the_true_theta() -> None:
    """With a constant Theta the filtered regression (8) y = Theta^T Psi_f holds, so
    G^{-1} Q is Theta. The filtered derivative of omega integrates omega_dot over each sample
    interval, so F_f and Psi_f must integrate over the same interval: evaluating Psi at the
    interval's end (a half-sample lead) put the c3 component 34 % off after 1 s of this
    landing-like slip, while the slip was rising at up to 3.4 /s."""
    c1, c2, c3 = SURFACES["dry-asphalt"]
    theta = np.array([LOAD_N * c1, LOAD_N * c3])
    bank = _one_candidate_bank(c2)[1]
    scale = RADIUS_M / INERTIA_KGM2

    def omega_dot(t_s: float) -> float:
        lam = _slip(t_s)
        return scale * (theta[0] * (1.0 - math.exp(-c2 * lam)) - theta[1] * lam) \
            + _known_accel_radps2(t_s)

    h = DT_S / SUBSTEPS
    omega, t_s = 200.0, 0.0
    for _ in range(500):                              # 1 s
        bank.update(_slip(t_s), omega, _known_accel_radps2(t_s), DT_S)
        for _ in range(SUBSTEPS):                     # trapezoid, 50 us
            omega += 0.5 * h * (omega_dot(t_s) + omega_dot(t_s + h))
            t_s += h
    g = np.array([[bank.g11[0], bank.g12[0]], [bank.g12[0], bank.g22[0]]])
    q = np.array([bank.q1[0], bank.q2[0]])
    rel = np.linalg.solve(g, q) / theta - 1.0
    assert abs(rel[0]) < 0.005, rel
    assert abs(rel[1]) < 0.05, rel


def test_grid_projection_bounds_each_candidate_s_optimum_and_reports_when_it_acts() -> None:
    """The projection keeps ln(Theta1*c2/Theta2)/c2 in [peak_slip_min, peak_slip_max] for every
    candidate of a log-spaced grid, and ``on_bound`` says whether it acted."""
    grid = log_spaced(2.5, 330.0, 16)
    assert grid[0] == pytest.approx(2.5) and grid[-1] == pytest.approx(330.0)
    assert grid[1] / grid[0] == pytest.approx(grid[-1] / grid[-2])
    gains = EstimatorGains(filter_time_constant_s=0.02, forgetting_per_s=1.0,
                           sigma_h_per_s=5000.0, sigma_ft_nps=5000.0, peak_slip_min=0.02,
                           peak_slip_max=0.5, gamma_gradient=0.0)
    bank = SurfaceBank(grid, gains, wheel_radius_m=RADIUS_M, wheel_inertia_kgm2=INERTIA_KGM2,
                       initial_theta1_n=12000.0, initial_peak_slip=0.1, use_h=True)
    for j, c2 in enumerate(grid):        # Theta_hat(0) at the initial optimum, where allowed
        ratio = min(c2 * math.exp(-0.1 * c2), 1.0 - math.exp(-c2))   # mu(1) >= 0 bounds it
        assert bank.optimal_slip(j) == pytest.approx(math.log(c2 / ratio) / c2, rel=1e-9)
    assert bank.optimal_slip(0) > 0.3 and bank.optimal_slip(15) == pytest.approx(0.1)
    for j in range(bank.size):           # drive every estimate to c3 = 0: lambda* -> infinity
        bank.theta2[j] = 0.0
    bank.update(0.1, 200.0, -7000.0, DT_S)
    for j in range(bank.size):
        assert 0.02 - 1e-9 <= bank.optimal_slip(j) <= 0.5 + 1e-9
        assert bank.on_bound[j]


@pytest.mark.parametrize("skip", [True, False])
def test_a_gap_skipped_leaves_the_filtered_regression_where_the_friction_puts_it(
        skip: bool) -> None:
    """The landing above, with 50 ms in which no sample is taken (a stall of the service) and
    the wheel spins up by 20 rad/s (the EMA released). Skipped (``skip_gap``), the next
    interval starts at its own sample, and y moves by less than 5 %; not skipped, the spin-up
    enters y whole, 20 rad/s over kappa (1000 rad/s^2, 12 % of the friction's), as a friction
    the tyre never gave, and G, Q, H and the runway-change detector take it in."""
    c1, c2, c3 = SURFACES["dry-asphalt"]
    gains, bank = _one_candidate_bank(c2)
    scale = RADIUS_M / INERTIA_KGM2

    def friction_radps2(lam: float) -> float:
        return scale * LOAD_N * (c1 * (1.0 - math.exp(-c2 * lam)) - c3 * lam)

    omega, t_s = 200.0, 0.0
    for _ in range(500):
        lam = _slip(t_s)
        bank.update(lam, omega, _known_accel_radps2(t_s), DT_S)
        omega += DT_S * (friction_radps2(lam) + _known_accel_radps2(t_s))
        t_s += DT_S
    y_before = bank.y
    if skip:
        bank.skip_gap()
    lam = _slip(t_s)
    bank.update(lam, omega + 20.0, _known_accel_radps2(t_s), DT_S)
    if skip:
        assert abs(bank.y / y_before - 1.0) < 0.05
    else:
        assert bank.y - y_before > 0.9 * 20.0 / gains.filter_time_constant_s

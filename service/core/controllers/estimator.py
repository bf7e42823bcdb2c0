"""Friction estimation with the auxiliary filter, eqs. (6)-(12) and (22)-(24), and the bank of
candidate surfaces that gives the optimal slip (``auto`` slip reference).

Estimation model (``docs/derivation.md`` section 2). The wheel equation

    J_w*omega_dot = mu*F_z*R - K_b*P_A - B_w*omega

with Burckhardt friction ``mu = c1*(1 - exp(-c2*lambda)) - c3*lambda`` is linear in

    Theta = F_z*[c1, c3]                           [N]
    Psi   = (R/J_w)*[1 - exp(-c2*lambda), -lambda]  [1/(kg m)]   for a fixed candidate c2
    F     = -(K_b*P_A + B_w*omega)/J_w             [rad/s^2]   (known)

    omega_dot = Theta^T Psi + F                                             (6)

The slip equation (1) is this one times ``-R/v`` plus known terms, so it carries the same
``Theta``; it is estimated here before the division by ``v`` because then ``Psi`` does not
grow as ``1/v`` and ``G`` keeps its scale over the whole landing.

Each candidate ``c2`` has its own ``Psi_f``, ``G``, ``Q`` and ``Theta_hat``; the shared filtered
derivative of ``omega`` and ``F_f`` are computed once. The candidates are a log-spaced grid in
``c2`` (``log_spaced``), not a table of surfaces: any Burckhardt law lies between two of them.
The best candidate is the one with the smallest windowed residual
``Theta^T G Theta - 2 Theta^T Q + R_yy`` (exact weighted least-squares residual over the same
forgetting window as ``G``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class EstimatorGains:
    filter_time_constant_s: float
    """kappa in eq. (7) [s]."""
    forgetting_per_s: float
    """l in eq. (9) [1/s]."""
    sigma_h_per_s: float
    """Gain of the exponential part sigma*H of eq. (23) [1/(s * G unit)]."""
    sigma_ft_nps: float
    """Gain of the finite-time part sigma*G^T H/||H|| of eq. (23) [N/(s * G unit)]."""
    peak_slip_min: float
    """Projection: lower bound of each candidate's optimal slip ln(Theta1*c2/Theta2)/c2 [-]."""
    peak_slip_max: float
    """Projection: upper bound of each candidate's optimal slip [-]."""
    gamma_gradient: float
    """Gain of the prediction-error gradient law (the baseline) [N^2 kg m / s ...]; 0 in the
    auxiliary-filter estimator."""


class SurfaceBank:
    """Per-candidate ``Theta_hat`` estimators driven by ``H`` (or by the gradient baseline)."""

    __slots__ = (
        "_a",
        "_b",
        "_c2",
        "_decay",
        "_f_f",
        "_f_prev",
        "_gains",
        "_last_dt",
        "_omega_prev",
        "_psi_scale",
        "_ratio_max",
        "_ratio_min",
        "_resync",
        "_ryy",
        "_started",
        "_use_h",
        "_z",
        "best",
        "f_now",
        "g11",
        "g12",
        "g22",
        "on_bound",
        "psi1",
        "psi2",
        "psi_f1",
        "psi_f2",
        "q1",
        "q2",
        "residual",
        "theta1",
        "theta2",
        "y",
    )

    def __init__(self, c2: tuple[float, ...], gains: EstimatorGains, *,
                 wheel_radius_m: float, wheel_inertia_kgm2: float, initial_theta1_n: float,
                 initial_peak_slip: float, use_h: bool) -> None:
        if not c2 or min(c2) <= 0.0:
            raise ValueError("surface bank: c2 must be a non-empty list of positive numbers")
        if not 0.0 < gains.peak_slip_min < gains.peak_slip_max:
            raise ValueError("surface bank: need 0 < peak_slip_min < peak_slip_max")
        self._c2 = tuple(c2)
        self._gains = gains
        self._psi_scale = wheel_radius_m / wheel_inertia_kgm2
        self._use_h = use_h
        n = len(c2)
        self._last_dt = -1.0
        self._a = self._b = self._decay = 0.0
        self._started = False
        self._resync = False
        """The next update starts its interval afresh (``skip_gap``)."""
        self._omega_prev = 0.0
        self._f_prev = 0.0
        self._z = 0.0
        self._f_f = 0.0
        self._ryy = 0.0
        self.psi_f1 = [0.0] * n
        self.psi_f2 = [0.0] * n
        self.psi1 = [0.0] * n
        self.psi2 = [0.0] * n
        self.g11 = [0.0] * n
        self.g12 = [0.0] * n
        self.g22 = [0.0] * n
        self.q1 = [0.0] * n
        self.q2 = [0.0] * n
        # Projection bounds on Theta2/Theta1 = c3/c1 per candidate: the optimal slip
        # ln(c1*c2/c3)/c2 in [peak_slip_min, peak_slip_max] is c3/c1 in
        # [c2*exp(-c2*peak_slip_max), c2*exp(-c2*peak_slip_min)], and mu(1) >= 0 (a locked
        # wheel has no negative friction) is c3/c1 <= 1 - exp(-c2).
        self._ratio_min = [c * math.exp(-c * gains.peak_slip_max) for c in c2]
        self._ratio_max = [min(c * math.exp(-c * gains.peak_slip_min), 1.0 - math.exp(-c))
                           for c in c2]
        # Theta_hat(0): the curve of each candidate with its optimal slip at
        # initial_peak_slip (inside the bounds). It only needs to be finite; H removes its error.
        self.theta1 = [initial_theta1_n] * n
        self.theta2 = [initial_theta1_n * min(max(c * math.exp(-c * initial_peak_slip), lo), hi)
                       for c, lo, hi in zip(c2, self._ratio_min, self._ratio_max, strict=True)]
        self.on_bound = [False] * n
        self.residual = [0.0] * n
        self.best = 0
        self.y = 0.0
        self.f_now = 0.0

    def reset(self) -> None:
        """Forget all data (the runway changed): G, Q, R_yy and the residuals restart at 0."""
        n = len(self._c2)
        for lst in (self.g11, self.g12, self.g22, self.q1, self.q2, self.residual):
            lst[:] = [0.0] * n
        self._ryy = 0.0

    def skip_gap(self) -> None:
        """The loop did not run for a while (a stall): the next ``update`` starts its sample
        interval at its own sample, as the first one does, and keeps every estimate. Its
        filters take each interval's increment of omega and the trapezoid of F and Psi over
        it, with ``dt_s`` the loop's period: across a gap the increment is the gap's (the
        wheel spun up while the EMA released) while F and Psi are weighted for one period,
        and y = z - F_f took a spike that no friction has."""
        self._resync = True

    def update(self, slip: float, omega_radps: float, known_accel_radps2: float,
               dt_s: float) -> None:
        """One sample of eqs. (7)-(12) and (22)-(23) for every candidate.

        ``known_accel_radps2`` is F of eq. (6), -(K_b*P_A + B_w*omega)/J_w [rad/s^2].
        """
        g = self._gains
        if dt_s != self._last_dt:
            kappa = g.filter_time_constant_s
            self._a = math.exp(-dt_s / kappa)             # filter pole, eq. (7)
            self._b = dt_s / kappa
            self._decay = math.exp(-g.forgetting_per_s * dt_s)
            self._last_dt = dt_s
        a, b, decay = self._a, self._b, self._decay
        first = not self._started
        resync = first or self._resync
        self._resync = False
        if resync:
            self._omega_prev = omega_radps
            self._f_prev = known_accel_radps2
            self._started = True
        # Filtered derivative of omega: z = omega_dot / (kappa*s + 1), eqs. (7)-(8). z takes
        # the increment of omega over the sample interval, so F_f and Psi_f take the trapezoid
        # of F and Psi over the same interval: Psi at the interval's end (a half-sample lead)
        # biased the weak c3 direction by 34 % in a landing's slip rise
        # (tests/controllers/test_estimator.py).
        self._z = a * self._z + (omega_radps - self._omega_prev) / g.filter_time_constant_s
        self._f_f = a * self._f_f + b * 0.5 * (known_accel_radps2 + self._f_prev)   # F_f (7)
        self._omega_prev = omega_radps
        self._f_prev = known_accel_radps2
        self.f_now = known_accel_radps2
        y = self._z - self._f_f                            # = Theta^T Psi_f, eq. (8)
        self.y = y
        self._ryy = decay * self._ryy + dt_s * y * y
        s = self._psi_scale
        sig_h_dt = g.sigma_h_per_s * dt_s
        sig_ft_dt = g.sigma_ft_nps * dt_s
        gam = g.gamma_gradient * dt_s
        use_h = self._use_h
        best = self.best
        best_res = math.inf
        ryy = self._ryy
        for j, c2 in enumerate(self._c2):
            p1 = s * (1.0 - math.exp(-c2 * slip))          # Psi, eq. (6)
            p2 = -s * slip
            if resync:
                self.psi1[j], self.psi2[j] = p1, p2
            f1 = a * self.psi_f1[j] + b * 0.5 * (p1 + self.psi1[j])   # Psi_f, eq. (7)
            f2 = a * self.psi_f2[j] + b * 0.5 * (p2 + self.psi2[j])
            self.psi1[j] = p1
            self.psi2[j] = p2
            self.psi_f1[j] = f1
            self.psi_f2[j] = f2
            g11 = decay * self.g11[j] + dt_s * f1 * f1     # G, eq. (9)
            g12 = decay * self.g12[j] + dt_s * f1 * f2
            g22 = decay * self.g22[j] + dt_s * f2 * f2
            q1 = decay * self.q1[j] + dt_s * f1 * y        # Q, eq. (9)
            q2 = decay * self.q2[j] + dt_s * f2 * y
            self.g11[j], self.g12[j], self.g22[j] = g11, g12, g22
            self.q1[j], self.q2[j] = q1, q2
            t1 = self.theta1[j]
            t2 = self.theta2[j]
            if use_h:
                # Explicit Euler on -sigma*G*Theta_tilde is stable only for
                # sigma*dt*lambda_max(G) < 2: cap the step at 1 (tr G >= lambda_max).
                tr = g11 + g22
                sig_h = sig_h_dt if sig_h_dt * tr <= 1.0 else 1.0 / tr
                sig_ft = sig_ft_dt if sig_h_dt * tr <= 1.0 else sig_ft_dt / (sig_h_dt * tr)
                h1 = g11 * t1 + g12 * t2 - q1              # H = G Theta_hat - Q, eq. (10)
                h2 = g12 * t1 + g22 * t2 - q2
                t1 -= sig_h * h1                           # -sigma*H, eqs. (22)-(23)
                t2 -= sig_h * h2
                h_norm = math.hypot(h1, h2)
                if h_norm > 1e-12:                         # guard H = 0 in eq. (23)
                    inv = sig_ft / h_norm
                    t1 -= inv * (g11 * h1 + g12 * h2)      # -sigma*G^T H/||H||, eq. (23)
                    t2 -= inv * (g12 * h1 + g22 * h2)
            else:
                err = y - (t1 * f1 + t2 * f2)              # filtered prediction error
                t1 += gam * f1 * err                       # gradient law (baseline)
                t2 += gam * f2 * err
            # Projection onto the physical set c1 >= 0 and an optimal slip in [peak_slip_min,
            # peak_slip_max]: near the peak the fall-off c3 is the ill-excited direction, and
            # an estimate drifting to c3 -> 0 would put the optimal slip at infinity. The
            # bounds lie outside every surface's peak; on_bound says when they act.
            t1 = max(t1, 0.0)
            lo, hi = self._ratio_min[j] * t1, self._ratio_max[j] * t1
            self.on_bound[j] = not lo < t2 < hi
            t2 = min(max(t2, lo), hi)
            self.theta1[j] = t1
            self.theta2[j] = t2
            # Windowed LS residual of candidate j: sum e^{-l(t-r)} (y - Theta^T Psi_f)^2.
            res = (t1 * (g11 * t1 + g12 * t2) + t2 * (g12 * t1 + g22 * t2)
                   - 2.0 * (t1 * q1 + t2 * q2) + ryy)
            self.residual[j] = res
            if res < best_res:
                best_res = res
                best = j
        self.best = best

    def excitation(self, j: int) -> float:
        """lambda_min(G) of candidate j [G unit, (1/(kg m))^2 s]."""
        g11, g12, g22 = self.g11[j], self.g12[j], self.g22[j]
        half_tr = 0.5 * (g11 + g22)
        disc = math.sqrt(max(0.25 * (g11 - g22) ** 2 + g12 * g12, 0.0))
        return half_tr - disc

    def window_energy(self) -> float:
        """R_yy: windowed energy of the measured filtered friction acceleration."""
        return self._ryy

    def c2(self, j: int) -> float:
        return self._c2[j]

    @property
    def size(self) -> int:
        return len(self._c2)

    def friction_force_n(self, j: int, slip: float) -> float:
        """Estimated mu*F_z [N] of candidate j at ``slip``."""
        return self.theta1[j] * (1.0 - math.exp(-self._c2[j] * slip)) - self.theta2[j] * slip

    def optimal_slip(self, j: int) -> float:
        """lambda* = ln(Theta1*c2/Theta2)/c2 of candidate j [-]; the projection keeps it in
        [peak_slip_min, peak_slip_max] (``peak_slip_max`` while nothing is identified)."""
        t1, t2, c2 = self.theta1[j], self.theta2[j], self._c2[j]
        g = self._gains
        if t1 <= 0.0 or t2 <= 0.0:
            return g.peak_slip_max
        return min(g.peak_slip_max, max(g.peak_slip_min, math.log(t1 * c2 / t2) / c2))


def log_spaced(low: float, high: float, count: int) -> tuple[float, ...]:
    """``count`` values from ``low`` to ``high`` with a constant ratio (``count`` >= 2)."""
    if not (0.0 < low < high and count >= 2):
        raise ValueError(f"log_spaced: need 0 < low < high and count >= 2; got {low}, {high}, "
                         f"{count}")
    step = math.log(high / low) / (count - 1)
    return tuple(low * math.exp(k * step) for k in range(count))

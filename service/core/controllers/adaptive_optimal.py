"""The paper's adaptive optimal slip controller (Lv et al. 2023, sections 3-4), and the
``gradient-adaptive`` baseline: the same loop with a gradient estimator and no ``H`` term.

Per step, with the states of eq. (4), x1 = slip, x2 = clamp force P_A [N], x3 = motor speed
[rad/s], u = motor current [A]:

1. friction estimate, eqs. (6)-(12), (22)-(24), in :mod:`service.core.controllers.estimator`;
2. slip reference: ``fixed:VALUE``, or ``auto`` from the estimated optimum of the best surface
   candidate with a probing dither (section "auto" of ``docs/derivation.md``);
3. backstepping with RISE, eqs. (13)-(30): e1, e2, virtual motor speed alpha2, e3, mu1, mu2;
4. the single-critic ADP term u_o, eqs. (31)-(43), in :mod:`service.core.controllers.critic`;
5. the current command of eq. (28), clipped to the EMA limit, with conditional-integration
   anti-windup on both RISE integrals and the critic frozen while saturated.

``docs/derivation.md`` restores the signs and lists every choice made here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from protocols.errors import ConfigError
from service.core.controllers.base import NominalModel, SlipReference, WheelCommand, WheelInput
from service.core.controllers.critic import ActorCritic, SingleCritic
from service.core.controllers.estimator import EstimatorGains, SurfaceBank, log_spaced
from service.core.controllers.peak_search import PeakSearch, PeakSweep
from service.core.metrics import LOCK_SLIP

_GRAVITY_MPS2 = 9.80665
_SWEEP_LEAD_RATIO = 1.5
"""The sweep's reference leads the slip the wheel has reached by at most this ratio: the
sweep goes as fast as the EMA can follow, and no faster."""
_TORQUE_LIMIT_FRACTION = 0.9
"""A clamp force above this fraction of the EMA's stall force, with the command at the current
limit, is the brake at its torque limit: the dither (8 % of the slip, a few % of the force)
cannot be followed upwards there."""


def _parse_floats(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.replace(",", " ").split())
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected numbers separated by spaces") from None
    if not values:
        raise ConfigError(f"{what}: empty list")
    return values


@dataclass(frozen=True, slots=True)
class LoopGains:
    """Gains shared by ``adaptive-optimal`` and ``gradient-adaptive``; units in the names."""

    k1_per_s: float
    """k1 of eq. (13): slip-error bandwidth [1/s] (paper 3)."""
    k2_per_s: float
    """k2 of eq. (14): e2 bandwidth [1/s] (paper 25)."""
    ks1_per_s: float
    """ks1 of eq. (19): RISE gain on e2 [1/s] (paper 0.7)."""
    beta1_per_s3: float
    """beta1 of eq. (19): RISE sign gain [1/s^3] (paper 4.5)."""
    k3_per_s: float
    """k3 of eq. (25) [1/s] (paper: not given)."""
    ks2_per_s: float
    """ks2 of eq. (29) [1/s] (paper 10)."""
    beta2_radps3: float
    """beta2 of eq. (29) [rad/s^3] (paper 8)."""
    alpha_filter_s: float
    """Time constant of the filter that gives alpha2_dot (dynamic-surface filter) [s]."""
    gamma_tracking: float
    """Gamma of eq. (22): tracking-error part of the update [N^2 s kg m ...]; see the doc."""
    critic_q: float
    """Q of eq. (33): weight on e3^2."""
    critic_r: float
    """R of eq. (33): weight on u_o^2."""
    critic_powers: str
    """Even powers of the critic basis phi_k = e_s^2 (e3/e_s)^p_k, e.g. '2 4'."""
    critic_scale_radps: float
    """e_s, the basis scale [rad/s]."""
    critic_learning_rate: float
    """Upsilon of eq. (44) [1/s]."""
    critic_forgetting_per_s: float
    """l of eq. (41) [1/s]."""
    filter_time_constant_s: float
    """kappa of eq. (7) [s]."""
    forgetting_per_s: float
    """l of eq. (9) [1/s]."""
    bank_c2_min: float
    """Smallest c2 of the candidate grid [-] (the flattest curve, the highest peak slip)."""
    bank_c2_max: float
    """Largest c2 of the candidate grid [-]."""
    bank_size: int
    """Candidates, log-spaced in c2 from ``bank_c2_min`` to ``bank_c2_max``, one 2-parameter
    estimator each [-]."""
    switch_residual_ratio: float
    """The best-fitting candidate replaces the one in use once its residual is below this
    fraction of that one's [-]."""
    initial_load_fraction: float
    """Theta_hat(0): Theta1 is this fraction of the aircraft's weight, shared evenly by the
    braked wheels (c1 = 1); Theta2 puts each candidate's optimum at ``slip_initial`` [-]."""
    slip_min: float
    """Lower bound of the auto slip reference [-]."""
    slip_max: float
    """Upper bound of the auto slip reference [-]."""
    slip_initial: float
    """Auto reference before the estimate is trusted, and after a runway change [-]."""
    slip_reference_bandwidth_per_s: float
    """Bandwidth of the critically damped filter that shapes the auto reference [1/s]."""
    dither_amplitude: float
    """Probing dither on the auto reference, amplitude at least [-] ..."""
    dither_fraction: float
    """... or this fraction of the reference, if larger [-]: the same relative probe on every
    curve, whose cost (curvature x amplitude^2) scales with the peak alike."""
    search_highpass_s: float
    """Peak search (``peak_search.PeakSearch``): high-pass time constant that leaves the
    dither in slip and friction and removes the load's drift [s]."""
    search_window_s: float
    """Peak search: window of the measured-slope regression [s]."""
    search_step_fraction: float
    """Peak search: largest step, as a fraction of the operating slip [-]."""
    search_time_constant_s: float
    """Peak search: time constant with which the estimate follows the step [s]."""
    sweep_time_constant_s: float
    """Time constant of the first sweep's exponential rise in slip (``PeakSweep``) [s];
    0 starts at ``slip_initial`` with the search alone."""
    sweep_drop_fraction: float
    """The sweep ends once the friction falls this fraction below its largest value [-] ..."""
    sweep_min_elasticity: float
    """... or grows, over a half octave of slip, with an elasticity d ln(friction)/d ln(slip)
    below this [-]."""
    dither_hz: float
    """Probing dither frequency [Hz]."""
    excitation_min: float
    """lambda_min(G) above which the auto reference follows the estimate [G unit]."""
    change_threshold: float
    """Runway change: |filtered prediction error| / estimated peak friction accel [-]."""
    change_hold_s: float
    """Runway change: the threshold must be exceeded this long [s]."""
    force_floor_n: float
    """Below this clamp force the motor is not driven further open [N]."""
    peak_slip_min: float
    """Projection: lower bound of every candidate's optimal slip [-]."""
    peak_slip_max: float
    """Projection: upper bound of every candidate's optimal slip [-]; above every peak the
    controller is built for."""
    peak_margin_fraction: float
    """The auto reference sits this fraction of the estimated optimal slip below it [-] ..."""
    peak_margin_speed_mps: float
    """... plus this over the speed [m/s]: slip dynamics scale as 1/v, so at low speed the
    reference moves onto the stable side of the peak, where friction itself damps slip."""
    hold_speed_mps: float
    """Below this speed the clamp force is held instead of the slip tracked [m/s]; below a
    higher speed at which the settled slip loop needed a deep-slip release
    (``_note_deep_release``)."""
    hold_force_fraction: float
    """Held force as a fraction of the averaged force the slip loop needed [-]."""
    hold_force_gain_apn: float
    """Proportional gain of the force hold [A/N]."""
    hold_damping_asprad: float
    """Motor-speed damping of the force hold [A s/rad]."""
    model_slip_filter_s: float
    """Low-pass time constant of the slip at which that term is evaluated [s]."""
    model_fade_low_mps: float
    """Below this speed the friction model's high-pass term is not used in e1_dot [m/s]."""
    model_fade_high_mps: float
    """Above this speed it is used in full [m/s]."""
    deep_slip_error: float
    """Slip error above which the command is full release until the slip is back [-] ..."""
    deep_slip_fraction: float
    """... or above this fraction of the slip reference, if that is larger [-]: on a flat curve
    with a high peak the same error is further from a lock."""
    rise1_integral_limit_per_s2: float
    """Anti-windup bound on |integral part of mu1| [1/s^2]."""
    rise2_integral_limit_radps2: float
    """Anti-windup bound on |integral part of mu2| [rad/s^2]."""
    reentry_ramp_s: float = field(default=0.0, kw_only=True)
    """After a gap in the loop (a stall of the service), the time over which the clamp force
    returns to what the loop held before it [s] (``resume``); 0: no re-entry, the loop goes
    on from the state it held (optional: a file without the key)."""


@dataclass(frozen=True, slots=True)
class AdaptiveOptimalGains(LoopGains):
    """``adaptive-optimal``'s gains."""

    sigma_h_per_s: float
    """sigma of eq. (23), exponential part [1/(s G unit)]."""
    sigma_ft_nps: float
    """sigma of eq. (23), finite-time part [N/(s G unit)]."""


@dataclass(frozen=True, slots=True)
class GradientAdaptiveGains(LoopGains):
    """``gradient-adaptive``'s gains."""

    gamma_gradient: float
    """Gradient-law gain [N^2 s kg^2 m^2 ... see docs/derivation.md]."""


@dataclass(frozen=True, slots=True)
class CriticActorGains(LoopGains):
    """``critic-actor``'s gains."""

    sigma_h_per_s: float
    """sigma of eq. (23), exponential part [1/(s G unit)]."""
    sigma_ft_nps: float
    """sigma of eq. (23), finite-time part [N/(s G unit)]."""
    actor_rate_per_s: float
    """Rate at which the actor's weights follow the critic's [1/s]."""


class AdaptiveOptimalController:
    """``adaptive-optimal``: auxiliary-filter estimation, backstepping + RISE, single critic."""

    _g: LoopGains
    """The gains in use (``gains``)."""

    # Module-level classes named here: mypyc compiles no class nested in a class.
    Gains: ClassVar[type[LoopGains]] = AdaptiveOptimalGains
    _USE_H: ClassVar[bool] = True
    POSITIVE_GAINS: ClassVar[frozenset[str]] = frozenset({
        "alpha_filter_s", "filter_time_constant_s", "model_slip_filter_s", "critic_q",
        "critic_r", "critic_scale_radps"})
    """Gains divided by (the filters' time constants) or required positive by the critic."""
    CONSTRUCTION_GAINS: ClassVar[frozenset[str]] = frozenset({
        "critic_q", "critic_r", "critic_powers", "critic_scale_radps", "critic_learning_rate",
        "critic_forgetting_per_s", "filter_time_constant_s", "forgetting_per_s", "bank_c2_min",
        "bank_c2_max", "bank_size", "peak_slip_min", "peak_slip_max", "sigma_h_per_s",
        "sigma_ft_nps",
        "gamma_gradient", "initial_load_fraction", "search_highpass_s", "search_window_s",
        "search_step_fraction", "search_time_constant_s", "sweep_time_constant_s",
        "sweep_drop_fraction", "sweep_min_elasticity"})
    """Gains built into the estimator bank and the critic at construction: a live change
    would not reach them, so their MAVLink parameters take effect at the next start
    (``restart = true`` in configs/parameters.toml, which the parameter table checks)."""

    @staticmethod
    def _make_critic(model: NominalModel, gains: LoopGains,
                     powers: tuple[int, ...]) -> SingleCritic:
        return SingleCritic(
            model.k5, gains.critic_q, gains.critic_r, powers=powers,
            scale_radps=gains.critic_scale_radps, learning_rate=gains.critic_learning_rate,
            forgetting_per_s=gains.critic_forgetting_per_s,
            initial_weights=tuple(0.0 for _ in powers))

    @property
    def gains(self) -> LoopGains:
        return self._g

    @gains.setter
    def gains(self, new: LoopGains) -> None:
        """Retune live; every gain but ``CONSTRUCTION_GAINS`` is read at each step."""
        frozen = [f for f in self.CONSTRUCTION_GAINS
                  if getattr(new, f, None) != getattr(self._g, f, None)]
        if frozen:
            raise ConfigError(f"gain(s) {', '.join(sorted(frozen))} cannot change while "
                              f"running")
        self._g = new

    def __init__(self, model: NominalModel, slip_reference: SlipReference,
                 gains: LoopGains) -> None:
        self._m = model
        self._ref = slip_reference
        self._g = gains
        try:
            c2 = log_spaced(gains.bank_c2_min, gains.bank_c2_max, gains.bank_size)
        except ValueError as e:
            raise ConfigError(f"bank_c2_min, bank_c2_max, bank_size: {e}") from None
        powers = tuple(int(p) for p in _parse_floats(gains.critic_powers, "critic_powers"))
        est = EstimatorGains(
            filter_time_constant_s=gains.filter_time_constant_s,
            forgetting_per_s=gains.forgetting_per_s,
            sigma_h_per_s=getattr(gains, "sigma_h_per_s", 0.0),
            sigma_ft_nps=getattr(gains, "sigma_ft_nps", 0.0),
            peak_slip_min=gains.peak_slip_min,
            peak_slip_max=gains.peak_slip_max,
            gamma_gradient=getattr(gains, "gamma_gradient", 0.0))
        # Nominal load for Theta_hat(0) only.
        load0 = (gains.initial_load_fraction * model.mass_kg * _GRAVITY_MPS2
                 / model.braked_wheels)
        try:
            self._bank = SurfaceBank(c2, est, wheel_radius_m=model.wheel_radius_m,
                                     wheel_inertia_kgm2=model.wheel_inertia_kgm2,
                                     initial_theta1_n=load0,
                                     initial_peak_slip=gains.slip_initial, use_h=self._USE_H)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        try:
            self._critic = self._make_critic(model, gains, powers)
            self._search = PeakSearch(gains.search_highpass_s, gains.search_window_s,
                                      gains.search_step_fraction, gains.search_time_constant_s)
            self._sweep = (PeakSweep(gains.sweep_time_constant_s, gains.sweep_drop_fraction,
                                     _SWEEP_LEAD_RATIO, gains.sweep_min_elasticity)
                           if gains.sweep_time_constant_s > 0.0 else None)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        self._critic_keys = tuple(f"critic_w{k}" for k in range(len(powers)))
        """The state's names of the critic weights, made once (the state is logged each loop)."""
        self._auto = slip_reference.mode == "auto"
        fixed = gains.slip_initial if self._auto else slip_reference.value
        self._k2_model = model.k2
        self._k3_model = model.k3
        self._k4_model = model.k4
        self._k5_model = model.k5
        self._t_s = 0.0
        self._started = False
        self._selected = 0
        # Reference state: target, shaped value and its two derivatives.
        self._target = fixed
        self._lam_d = fixed
        self._lam_d_dot = 0.0
        self._lam_d_ddot = 0.0
        self._lam_out = fixed
        self._peak_margin = 0.0
        """The reference's margin below the estimated peak, last computed [-]."""
        self._trusted = False
        self._swept = False                 # the first sweep has started
        self._fitted = False                # the trusted estimate has fitted the data once
        self._change_timer_s = 0.0
        self._changes = 0
        # Backstepping / RISE state.
        self._e1 = self._e2 = self._e3 = 0.0
        self._e2_0 = self._e3_0 = 0.0
        self._i1 = 0.0                      # integral part of mu1, eq. (19)
        self._i2 = 0.0                      # integral part of mu2, eq. (29)
        self._mu1 = self._mu2 = 0.0
        self._alpha2 = 0.0
        self._alpha2_f = 0.0
        self._u_o = 0.0
        self._u = 0.0
        self._saturated = 0.0
        self._saturated_high = False
        """Whether the last command was at the brake's torque limit (the search holds)."""
        self._deep_releases = 0
        self._deep = False
        """Whether the last slip-loop step was a deep-slip release."""
        self._settled_s = 0.0
        """How long the reference has been on the search since the sweep and trust [s]."""
        self._lost_at_mps = 0.0
        """Speed of a deep-slip release of the settled loop, in progress [m/s] (0: none)."""
        self._hold_from_mps = 0.0
        """The hold starts below this speed too: a settled deep-slip release ended there."""
        self._slip_lp = 0.0
        self._force_avg_n = 0.0
        self._ceiling_n = math.inf          # the brake mode's force ceiling this step
        self._capped = False                # the last slip-loop step held at the ceiling
        self._holding = False
        self._hold_deep = False
        """Whether the hold is in a deep-slip release (``_hold``)."""
        self._hold_force_n = 0.0
        self._psi_d_e2 = (0.0, 0.0)         # Gamma-term state of eq. (24)
        self._psi_d_prev = (0.0, 0.0)
        self._tracking_started = False
        self._restarted = False
        self._reentry = False
        """A gap's re-entry is under way (``resume``, ``_reenter``)."""
        self._reentry_target_n = math.nan

    # ------------------------------------------------------------------ reference
    def _update_reference(self, dt_s: float, speed_mps: float,
                          slip: float) -> tuple[float, float, float]:
        """The slip reference and its first two derivatives for this step."""
        if not self._auto:
            return self._lam_d, 0.0, 0.0
        g = self._g
        bank = self._bank
        sweep = self._sweep
        if sweep is not None and not self._swept:
            self._swept = True
            sweep.start(max(g.slip_min, self._lam_d))
        self._detect_change(dt_s)
        j = self._selected
        if bank.excitation(j) >= g.excitation_min:
            self._trusted = True
        if sweep is not None and sweep.active:
            lam = sweep.step(slip, g.slip_max, g.dither_amplitude, self._saturated_high, dt_s)
            if sweep.active:
                self._lam_d_dot = (lam - self._lam_d) / dt_s if dt_s > 0.0 else 0.0
                self._lam_d = self._target = lam
                return lam, self._lam_d_dot, 0.0
            # The sweep has passed the peak: the search goes on from the slip at the
            # largest friction, and the reference steps back to it.
            lam = min(g.slip_max, max(g.slip_min, lam))
            self._search.reset()
            self._search.estimate = lam
            self._lam_d, self._lam_d_dot = lam, 0.0
        lam_star = self._optimal_slip(j, dt_s)
        # The margin holds whether or not the model is trusted: it is the slip dynamics' (1/v),
        # not the model's. Off before trust, a brake at its torque limit (no dither gets
        # through, so G is never excited) tracked the search's estimate itself: at friction
        # 1.4 on a 0.05 peak the estimate sat at 0.064 and the wheel crossed the peak at
        # 12.4 m/s (a 0.036 s lock; surfaces drawn with seed 18, surface 59).
        self._peak_margin = g.peak_margin_fraction * lam_star + g.peak_margin_speed_mps / speed_mps
        self._target = min(g.slip_max, max(g.slip_min, lam_star - self._peak_margin))
        # The critically damped shaping filter, in Euler steps of at most 0.1/wn: one step at
        # the loop's period, and stable after a stall (single steps diverged from a 0.11 s
        # loop period at 8 1/s).
        wn = g.slip_reference_bandwidth_per_s
        steps = max(1, math.ceil(wn * dt_s / 0.1))
        h = dt_s / steps
        acc = 0.0
        for _ in range(steps):
            acc = wn * wn * (self._target - self._lam_d) - 2.0 * wn * self._lam_d_dot
            self._lam_d_dot += h * acc
            self._lam_d += h * self._lam_d_dot
        w = 2.0 * math.pi * g.dither_hz
        amp = self._dither_amplitude(speed_mps)
        s, c = math.sin(w * self._t_s), math.cos(w * self._t_s)
        return (self._lam_d + amp * s, self._lam_d_dot + amp * w * c,
                acc - amp * w * w * s)

    def _dither_amplitude(self, speed_mps: float) -> float:
        """The probing dither's amplitude on the auto reference [-]: ``max(dither_amplitude,
        dither_fraction x reference)``, and below twice ``hold_speed_mps`` at most the margin
        below the estimated peak (``_peak_margin``; not below ``dither_amplitude``, which the
        search needs to read a slope), so that the reference's crest is not above the
        estimated peak there (above 20 m/s, where 0.2/v is below the 0.01 floor, by at most
        their difference). Past the peak the slip diverges as 1/v: at high speed the loop
        meets the crest's short excursion, near the hold speed it did not. With 8 % of a 0.30
        peak (0.024) against the 0.2/v margin (0.017 at 12 m/s), the crest stood 0.007 above
        the estimate, the wheel went past the peak at 12.4 m/s with the brake at its torque
        limit, the deep-slip release came at slip 0.57, and it locked for 0.038 s (surfaces
        drawn with seed 20, surface 193: peak 0.30, friction 1.29, fall-off 0.40). Twice the
        hold speed is the band of ``_note_deep_release``."""
        g = self._g
        amp = max(g.dither_amplitude, g.dither_fraction * self._lam_d)
        if speed_mps < 2.0 * g.hold_speed_mps:
            amp = min(amp, max(g.dither_amplitude, self._peak_margin))
        return amp

    def _detect_change(self, dt_s: float) -> None:
        """The runway-change detector: the selected candidate's prediction error above
        ``change_threshold`` of its peak for ``change_hold_s``; it runs in the slip loop."""
        g = self._g
        bank = self._bank
        sweep = self._sweep
        j = self._selected
        peak_accel = abs(bank.theta1[j]) * self._m.wheel_radius_m / self._m.wheel_inertia_kgm2
        # The prediction at the filtered slip, Theta_hat^T Psi(slip_f), not the filtered
        # regressor Theta_hat^T Psi_f of eq. (7): they agree while the slip varies slowly
        # against kappa, but near the hold speed the encoder's slip quantum (0.23/v, 0.017 at
        # 13.5 m/s) is half ice's peak slip, the measured slip steps between counts, and
        # Psi of a steep candidate (1 - exp(-c2 slip), c2 = 238) steps between 0 and 1 with
        # it. Psi_f then fell well below the friction the wheel had, and the detector fired
        # on a uniform runway: on `ice` at 12-17 m/s, in seeds 1-3 (1-5 times per wheel).
        lam_f = self._search.filtered_slip
        scale = self._m.wheel_radius_m / self._m.wheel_inertia_kgm2
        err = bank.y - scale * (bank.theta1[j] * (1.0 - math.exp(-bank.c2(j) * lam_f))
                                - bank.theta2[j] * lam_f)
        # Only a trusted estimate can be contradicted; after a reset the detector waits for
        # the re-identified surface, or it would reset again before G had any data. The first
        # estimate must also have fitted once: it starts from the nominal prior, not from a
        # surface, and trust (G excited) comes before the fit. On snow the error was still
        # above the threshold at trust, and the detector fired 10 ms later on seeds 0, 1
        # and 3, a false change that cost up to 0.013 of efficiency.
        contradicted = abs(err) > g.change_threshold * peak_accel
        if self._trusted and not contradicted:
            self._fitted = True
        if self._trusted and self._fitted and contradicted:
            self._change_timer_s += dt_s
        else:
            self._change_timer_s = 0.0
        if self._change_timer_s >= g.change_hold_s:
            # Runway change: forget the old surface, fall back to the safe reference and
            # re-identify. The slip loop itself releases at once on the slip error.
            bank.reset()
            self._search.reset()
            self._trusted = False
            self._change_timer_s = 0.0
            self._changes += 1
            self._hold_from_mps = self._lost_at_mps = 0.0   # the evidence was the old surface's
            self._lam_d = min(self._lam_d, g.slip_initial)
            self._lam_d_dot = 0.0
            if sweep is not None:
                self._lam_d = max(g.slip_min, self._lam_d)
                sweep.start(self._lam_d)

    def _optimal_slip(self, j: int, dt_s: float) -> float:
        """The optimal slip the reference follows: the peak search (``PeakSearch``) stepped
        with candidate j's curvature F''/F at the slip being tracked, started at
        ``slip_initial``; once the estimate is trusted, capped on the rising side by
        candidate j's model optimum ln(Theta1*c2/Theta2)/c2 (0 before: no cap to jump to)."""
        bank, g = self._bank, self._g
        search = self._search
        search.seed(g.slip_initial)
        model_slip = bank.optimal_slip(j) if self._trusted and not bank.on_bound[j] else 0.0
        lam = self._lam_d
        t1, c2 = bank.theta1[j], bank.c2(j)
        ex = math.exp(-c2 * lam)
        force = t1 * (1.0 - ex) - bank.theta2[j] * lam
        curvature = -t1 * c2 * c2 * ex / force if force > 0.0 else 0.0
        return search.step(curvature, c2, model_slip, g.peak_slip_min, g.peak_slip_max, dt_s,
                           at_torque_limit=self._saturated_high)

    def _select(self) -> int:
        """Best-fitting candidate; its residual must be below ``switch_residual_ratio`` of the
        one in use, because a switch also changes the model in the control law."""
        bank = self._bank
        best, cur = bank.best, self._selected
        if best != cur and bank.residual[best] < self._g.switch_residual_ratio \
                * bank.residual[cur]:
            self._selected = best
        return self._selected

    # ------------------------------------------------------------------ control
    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        """One control period: returns the motor current [A] and the slip being tracked."""
        m, g = self._m, self._g
        v = inp.aircraft_speed_mps
        acc = inp.aircraft_accel_mps2
        omega = inp.wheel_speed_radps
        x2 = inp.clamp_force_n
        x3 = inp.motor_speed_radps
        self._ceiling_n = inp.force_ceiling_n
        r, jw = m.wheel_radius_m, m.wheel_inertia_kgm2
        x1 = (v - r * omega) / v                                       # slip, eq. (2)
        known = -(m.torque_per_force_m * x2 + m.axle_friction_nmps * omega) / jw  # F, eq. (6)
        bank = self._bank
        bank.update(x1, omega, known, dt_s)                            # eqs. (7)-(12), (23)
        if self._auto:
            amp = self._dither_amplitude(v)
            self._search.update(x1, bank.y, g.filter_time_constant_s, dt_s, amp,
                                2.0 * math.pi * g.dither_hz * self._t_s)
            if self._sweep is not None:
                self._sweep.update(x1, bank.y, g.filter_time_constant_s, dt_s)
        if self._reentry:
            reentry = self._reenter(x1, x2, x3, v, dt_s)
            if reentry is not None:
                return reentry
        if v < max(g.hold_speed_mps, self._hold_from_mps):
            return self._hold(x1, x2, x3, dt_s)
        # Clamp force the slip loop needs, averaged: the hold (``_hold``) starts from it.
        self._force_avg_n += (1.0 - math.exp(-dt_s / 0.1)) * (x2 - self._force_avg_n)
        j = self._select()
        lam_d, lam_d_dot, lam_d_ddot = self._update_reference(dt_s, v, x1)

        t1, t2 = bank.theta1[j], bank.theta2[j]
        # omega_dot: the filtered derivative z = y + F_f (low frequencies, measured), the known
        # brake-torque term F - F_f and the friction model Theta_hat^T (Psi - Psi_f) at high
        # frequencies, so the error is only Theta_tilde^T (Psi - Psi_f). The friction part is
        # faded out at low speed: evaluated at the measured slip it turns the encoder's slip
        # quantisation (~0.23/v) into noise through the tyre's steep slope.
        # The model is evaluated at a slip low-passed over a few samples, which removes the
        # count-to-count alternation of the encoder.
        if not self._started:
            self._slip_lp = x1
        self._slip_lp += (1.0 - math.exp(-dt_s / g.model_slip_filter_s)) * (x1 - self._slip_lp)
        fade = min(1.0, max(0.0, (v - g.model_fade_low_mps)
                            / (g.model_fade_high_mps - g.model_fade_low_mps)))
        psi_scale = r / jw
        c2j = bank.c2(j)
        p1 = psi_scale * (1.0 - math.exp(-c2j * self._slip_lp))
        p2 = -psi_scale * self._slip_lp
        omega_dot = bank.y + bank.f_now + fade * (t1 * (p1 - bank.psi_f1[j])
                                                  + t2 * (p2 - bank.psi_f2[j]))
        x1_dot = -(r / v) * omega_dot + (1.0 - x1) * acc / v           # eq. (1)
        e1 = x1 - lam_d                                                # eq. (5)
        e1_dot = x1_dot - lam_d_dot
        e2 = e1_dot + g.k1_per_s * e1                                  # eq. (13)
        if not self._started:
            self._e2_0 = self._rise_offset(e2, g.ks1_per_s, g.rise1_integral_limit_per_s2)
        k1m = r * m.torque_per_force_m / (v * jw)                      # K1, eq. (4)
        k1k2 = k1m * self._k2_model
        # mu1 = -ks1 (e2 - e2(0)) - int(ks1 k2 e2 + beta1 sgn e2), eq. (19)
        di1 = dt_s * (g.ks1_per_s * g.k2_per_s * e2 + g.beta1_per_s3 * _sgn(e2))
        mu1 = -g.ks1_per_s * (e2 - self._e2_0) - self._i1
        # Friction term of the slip equation at the desired trajectory, and its derivative:
        # f_d = -(R^2/(v J_w)) Theta_hat^T phi(lam_d), eq. (17) with x1 -> x1d.
        c2 = bank.c2(j)
        ex = math.exp(-c2 * lam_d)
        kf = r * r / (v * jw)
        phi1, phi2 = 1.0 - ex, -lam_d
        fric_d = t1 * phi1 + t2 * phi2
        fric_d_dot = (t1 * c2 * ex - t2) * lam_d_dot
        f_d_dot = -kf * (fric_d_dot - fric_d * acc / v)
        k1_dot_x2 = -k1m * acc / v * x2                                # dK1/dt * x2
        # Virtual control alpha2 (desired motor speed), eq. (18).
        alpha2 = (lam_d_ddot - g.k1_per_s * e1_dot - g.k2_per_s * e2 + mu1
                  - f_d_dot - k1_dot_x2) / k1k2
        opening_clamped = x2 <= g.force_floor_n and alpha2 < 0.0
        if opening_clamped:
            alpha2 = 0.0          # pads are off the disc: do not run the screw further open
        # Dynamic-surface filter: alpha2_f is the reference for x3, alpha2_dot its derivative.
        tau = g.alpha_filter_s
        if not self._started:
            self._alpha2_f = alpha2
        alpha2_dot = (alpha2 - self._alpha2_f) / tau
        self._alpha2_f += (1.0 - math.exp(-dt_s / tau)) * (alpha2 - self._alpha2_f)
        a2f = self._alpha2_f
        e3 = x3 - a2f                                                  # eq. (16)
        if not self._started:
            self._e3_0 = self._rise_offset(e3, g.ks2_per_s, g.rise2_integral_limit_radps2)
            self._started = True
        di2 = dt_s * (g.ks2_per_s * g.k3_per_s * e3 + g.beta2_radps3 * _sgn(e3))
        mu2 = -g.ks2_per_s * (e3 - self._e3_0) - self._i2              # eq. (29)
        u_o = self._critic.control(e3)                                 # eq. (38)
        u_raw = (self._k4_model * x2 + self._k5_model * a2f + alpha2_dot + mu2
                 + u_o) / self._k3_model                               # eq. (28)
        limit = m.current_limit_a
        # The brake mode's ceiling is a torque limit as the EMA's stall force is: the current
        # that holds it through the hold's force law (never the EMA's RELEASE, a negative
        # command: the ceiling comes down at its rate). The integrals, the critic and the peak
        # search then treat it as they treat the current limit.
        top = limit
        ceiling = self._ceiling_n
        if ceiling < m.stall_clamp_force_n:
            top = max(0.0, self._force_law_a(ceiling, x2, x3))
        u = min(top, max(-limit, u_raw))
        deep = e1 > self._deep_slip_margin(lam_d)
        if deep:
            # Last line before a lock: the wheel is far past the peak, where slip diverges
            # faster (~1/v) than the loop can follow; release fully until it returns.
            u_raw = u = -limit
            self._deep_releases += 1
        self._note_deep_release(deep, v, dt_s)
        # Conditional integration: a RISE integral grows only if that does not push the
        # command further into saturation (both integrals raise u when they decrease).
        high, low = u_raw > top, u_raw < -limit
        if not ((high and di1 < 0.0) or (low and di1 > 0.0)
                or (opening_clamped and di1 > 0.0)):
            lim1 = g.rise1_integral_limit_per_s2
            self._i1 = min(lim1, max(-lim1, self._i1 + di1))
        if not ((high and di2 < 0.0) or (low and di2 > 0.0)):
            lim2 = g.rise2_integral_limit_radps2
            self._i2 = min(lim2, max(-lim2, self._i2 + di2))
        if not (high or low or deep):
            self._critic.learn(e3, u_o, dt_s)                          # eqs. (40)-(44)
        self._tracking_update(j, lam_d, v, e2, dt_s)                   # Gamma term, eq. (24)
        self._t_s += dt_s
        self._e1, self._e2, self._e3 = e1, e2, e3
        self._mu1, self._mu2 = mu1, mu2
        self._alpha2, self._u_o, self._u = alpha2, u_o, u
        self._saturated = 1.0 if (high or low) else 0.0
        # At the current limit with the clamp force near the EMA's stall force, the brake has
        # no torque left for the dither's upper half: the search may not rise (``PeakSearch``).
        self._saturated_high = high and x2 >= _TORQUE_LIMIT_FRACTION * min(
            m.stall_clamp_force_n, ceiling)
        self._capped = high and top < limit
        self._lam_out = lam_d
        return WheelCommand(current_a=u, slip_reference=lam_d, at_ceiling=self._capped)

    def _hold(self, slip: float, force_n: float, motor_speed_radps: float,
              dt_s: float) -> WheelCommand:
        """Low-speed clamp-force hold (not in the paper): below ``hold_speed_mps`` the slip
        quantum of the encoder (0.23/v at 4096 counts and 500 Hz) is as large as the margin
        to the peak, and the slip loop would chatter. Equilibrium slip at a constant force does
        not depend on v, so holding a fraction of the force the loop needed keeps the wheel on
        the stable side. A slip beyond the deep-slip limit releases fully until it is back, as
        in the slip loop, and lowers the held force by 10 % once per excursion: the held force
        was above what the surface gives there. (Lowered every loop instead, a 20 ms excursion
        on a steep surface took the held force to 0.35 of the peak's for the rest of the stop.)"""
        g, m = self._g, self._m
        if not self._holding:
            self._holding = True
            # Held at a brake mode's ceiling, the slip loop needed more than the ceiling: the
            # hold keeps the ceiling's force, which is below that, not a fraction of it. It
            # does not follow a rising ceiling (a governor short of its target raises it):
            # following one, the hold met snow's peak at 12 m/s and locked (decel:low, 0.15 s).
            self._hold_force_n = self._force_avg_n if self._capped \
                else g.hold_force_fraction * self._force_avg_n
        limit = m.current_limit_a
        if slip - self._lam_out > self._deep_slip_margin(self._lam_out):
            if not self._hold_deep:
                self._hold_force_n *= 0.9
            self._hold_deep = True
            self._deep_releases += 1
            self._u = u = -limit
            return WheelCommand(current_a=u, slip_reference=self._lam_out)
        self._hold_deep = False
        ceiling = self._ceiling_n
        u = self._force_law_a(min(self._hold_force_n, ceiling), force_n, motor_speed_radps)
        if math.isfinite(ceiling):
            u = max(0.0, u)  # under a mode its force comes down at the ceiling's rate
        self._u = u
        return WheelCommand(current_a=u, slip_reference=self._lam_out,
                            at_ceiling=ceiling <= self._hold_force_n)

    def _force_law_a(self, target_n: float, force_n: float, motor_speed_radps: float) -> float:
        """The hold's force law [A]: the static current for ``target_n`` (``k4/k3``), a
        proportional term on the force error and damping on the motor speed, within the
        current limit."""
        g, limit = self._g, self._m.current_limit_a
        u = (self._k4_model * target_n / self._k3_model
             + g.hold_force_gain_apn * (target_n - force_n)
             - g.hold_damping_asprad * motor_speed_radps)
        return min(limit, max(-limit, u))

    def _note_deep_release(self, deep: bool, speed_mps: float, dt_s: float) -> None:
        """A deep-slip release of the settled loop below twice ``hold_speed_mps`` moves the
        hold up to the speed it began at, once it has ended without a runway change. The
        loop lost the wheel there, on a surface it had identified and tracked (``auto``
        only), and past the peak the slip diverges as 1/v: it would lose it again at every
        lower speed, and at a lower speed the wheel reaches the lock slip before the EMA has
        released (surfaces bench: with the dynamic-surface filter at 8 ms, three of the four
        landings that locked had one at 12-17 m/s first). A release that the runway-change
        detector explains in the meantime is the new surface's, and does not count.

        Twice the hold speed: there the encoder's slip quantum (0.23/v) is still half what it
        is at the hold speed, and the hold's limits are the hold's own (a runway change in
        the hold is met only by its deep-slip releases). Unbounded, a release at 52 m/s on
        ``dry-ice-patch`` ended before the detector fired, and the hold held the dry force on
        ice: three locks. The detector run in the hold instead fired falsely at 14 m/s on a
        steep low peak (the quantum is half the peak slip there), and the restarted loop did
        not re-apply (0.64). Settled: the sweep is over, the model trusted, and the
        reference's critically damped filter has had 4/wn (0.5 s at 8 1/s; within 10 % of a
        step) to reach the search's estimate: the onset's first releases come before that."""
        g = self._g
        if self._trusted and (self._sweep is None or not self._sweep.active):
            self._settled_s += dt_s
        else:
            self._settled_s = 0.0
        settled = self._settled_s >= 4.0 / g.slip_reference_bandwidth_per_s
        if deep and not self._deep and settled and speed_mps < 2.0 * g.hold_speed_mps:
            self._lost_at_mps = speed_mps
        elif not deep and self._deep and self._lost_at_mps > 0.0:
            self._hold_from_mps = max(self._hold_from_mps, self._lost_at_mps)
            self._lost_at_mps = 0.0
        self._deep = deep

    def _deep_slip_margin(self, reference: float) -> float:
        """Slip above ``reference`` [-] beyond which the wheel is released fully until it is
        back: ``max(deep_slip_error, deep_slip_fraction x reference)``, at most half-way to
        the lock slip ``max(0.5, (1 + reference)/2)`` (``service.core.metrics.lock_slip``). On
        a 0.45 peak the fraction alone put the release at 0.675, and the 24 kN there took
        until 0.71 to come off: past the 0.706 lock slip."""
        g = self._g
        to_lock = max(LOCK_SLIP, 0.5 * (1.0 + reference)) - reference
        return min(max(g.deep_slip_error, g.deep_slip_fraction * reference), 0.5 * to_lock)

    def _tracking_update(self, j: int, lam_d: float, v: float, e2: float,
                         dt_s: float) -> None:
        """Gamma*Psi_d*r1 of eq. (22) in the integrated form (24), without r1 itself:
        int(Psi_d r1) = [Psi_d e2] - int(Psi_d_dot e2 - k2 Psi_d e2)."""
        gam = self._g.gamma_tracking
        if gam == 0.0:
            return
        bank = self._bank
        kf = self._m.wheel_radius_m ** 2 / (v * self._m.wheel_inertia_kgm2)
        # Regressor of the slip equation at the desired slip: -(R^2/(v J_w)) phi(lam_d).
        pd1 = -kf * (1.0 - math.exp(-bank.c2(j) * lam_d))
        pd2 = kf * lam_d
        if not self._tracking_started:      # Theta_hat(0) term: Psi_d(0)*e2(0) cancels
            self._tracking_started = True
            self._psi_d_e2 = (pd1 * e2, pd2 * e2)
            self._psi_d_prev = (pd1, pd2)
            return
        pe1, pe2 = self._psi_d_e2
        prev1, prev2 = self._psi_d_prev
        k2 = self._g.k2_per_s
        d1 = (pd1 * e2 - pe1) - ((pd1 - prev1) * e2 - dt_s * k2 * pd1 * e2)
        d2 = (pd2 * e2 - pe2) - ((pd2 - prev2) * e2 - dt_s * k2 * pd2 * e2)
        bank.theta1[j] += gam * d1
        bank.theta2[j] += gam * d2
        self._psi_d_e2 = (pd1 * e2, pd2 * e2)
        self._psi_d_prev = (pd1, pd2)

    # ------------------------------------------------------------------ restart
    def _rise_offset(self, error: float, ks: float, integral_limit: float) -> float:
        """e(0) of eqs. (19) and (29). After a ``restart`` it is clipped so that the bounded
        RISE integral can cancel ks*e(0): a restart meets the loop in a transient, where the
        error can be extreme (e3 of -1500 rad/s), and an offset beyond the integral's bound
        biased the command open for good: the wheel stayed released and the aircraft did not
        stop (light, a re-entry every 0.37 s, lockstep). The first start is the paper's."""
        if not self._restarted:
            return error
        bound = integral_limit / ks
        return min(bound, max(-bound, error))

    def restart(self) -> None:
        """Re-entry after a release: the RISE offsets e2(0), e3(0) and the filters restart
        from the next measurement, as at the first step, and the RISE integrals from zero
        (they held the force the pads no longer apply); the surface bank, the slip reference
        and the critic are kept. Re-entering with the old loop state held 40 A past the
        friction peak and locked a dry wheel for 24 ms (tests/reliability/test_faults.py);
        zeroing only the integrals still locked (114 ms after 60 ms service stalls)."""
        self._started = False
        self._restarted = True
        self._reentry = False
        self._i1 = self._i2 = 0.0
        self._holding = False
        self._deep = False
        self._lost_at_mps = 0.0

    def resume(self, slip: float, gap_s: float) -> None:
        """Re-entry after a gap in the loop (docs/reliability.md, "A stalled service"). The
        estimator skips the gap's interval (``SurfaceBank.skip_gap``: the runway did not change
        in it, and its filters would read the wheel's spin-up during the EMA's release as
        friction). The clamp force then returns to what the loop needed before the gap
        (``_reenter``), and the slip loop takes over from there as after a release."""
        if self._g.reentry_ramp_s <= 0.0:
            return
        self._bank.skip_gap()
        self._reentry = True
        self._reentry_target_n = math.nan

    def _reenter(self, slip: float, force_n: float, motor_speed_radps: float,
                 speed_mps: float, dt_s: float) -> WheelCommand | None:
        """One loop of the re-entry after a gap, or None once it is over. The goal is the
        force the loop held before the gap (the hold's, in the hold), times
        ``hold_force_fraction``, as the hold takes it. A gap the EMA bridged (the force still
        at the goal, or the slip at the reference: a stall shorter than its command timeout)
        needs nothing more, and the loop goes on from its state, which still matches the
        force. Otherwise the EMA released: the force target ramps to the goal from the force
        measured now, over ``reentry_ramp_s``, through the hold's force law (at full current
        the EMA overshot the hold's force and locked a wheel at 6 m/s), until the measured
        force reaches the goal or the slip the reference (the runway gives less now); then
        the slip loop restarts from there (``restart``, the reference from the measured
        slip), as after a release. A slip beyond the deep-slip margin releases."""
        g, m = self._g, self._m
        holding = speed_mps < max(g.hold_speed_mps, self._hold_from_mps)
        goal_n = min(self._hold_force_n if holding and self._holding
                     else g.hold_force_fraction * self._force_avg_n, self._ceiling_n)
        first = math.isnan(self._reentry_target_n)
        if force_n >= goal_n or slip >= self._lam_out or goal_n <= 0.0:
            self._reentry = False
            if not first and not holding:
                self.restart()
                if self._auto:
                    self._lam_d = min(self._lam_d, max(g.slip_min, slip))
                    self._lam_d_dot = 0.0
            return None
        if first:
            self._reentry_target_n = force_n
        limit = m.current_limit_a
        if slip - self._lam_out > self._deep_slip_margin(self._lam_out):
            self._u = u = -limit
            return WheelCommand(current_a=u, slip_reference=self._lam_out)
        ramp_s = max(g.reentry_ramp_s, dt_s)
        # The target leads the measured force by at most the error at which the force law's
        # proportional term alone reaches the current limit: the pads' clearance, taken up at
        # no force, must not wind the target up (it did, and the EMA came on at 40 A for
        # 60 ms and overshot: a 14 ms lock on wet at 7 m/s; half that lead cost more distance).
        lead_n = limit / g.hold_force_gain_apn if g.hold_force_gain_apn > 0.0 else goal_n
        self._reentry_target_n = min(goal_n, self._reentry_target_n + goal_n * dt_s / ramp_s,
                                     force_n + lead_n)
        self._u = u = self._force_law_a(self._reentry_target_n, force_n, motor_speed_radps)
        return WheelCommand(current_a=u, slip_reference=self._lam_out)

    # ------------------------------------------------------------------ logging
    def state(self) -> dict[str, float]:
        """Flat state for the log; units in the key names, see ``docs/derivation.md``."""
        bank = self._bank
        j = self._selected
        t1 = bank.theta1[j]
        model_lam_star = bank.optimal_slip(j)
        searched = self._search.estimate
        lam_star = model_lam_star if math.isnan(searched) else searched
        peak_force_n = bank.friction_force_n(j, lam_star)
        w = self._critic.weights
        out = {
            "theta1_n": t1,
            "theta2_n": bank.theta2[j],
            "excitation": bank.excitation(j),
            "surface_index": float(j),
            "surface_c2": bank.c2(j),
            "optimal_slip": lam_star,
            "model_optimal_slip": model_lam_star,
            "measured_slope_per_slip": self._search.slope_per_slip,
            "peak_friction_force_n": peak_force_n,
            "projection_active": 1.0 if bank.on_bound[j] else 0.0,
            "estimate_trusted": 1.0 if (self._trusted or not self._auto) else 0.0,
            "runway_changes": float(self._changes),
            "slip_target": self._target,
            "e1": self._e1,
            "e2_per_s": self._e2,
            "e3_radps": self._e3,
            "mu1_per_s2": self._mu1,
            "mu2_radps2": self._mu2,
            "rise1_integral_per_s2": self._i1,
            "rise2_integral_radps2": self._i2,
            "alpha2_radps": self._alpha2,
            "u_o_radps2": self._u_o,
            "saturated": self._saturated,
            "deep_slip_steps": float(self._deep_releases),
            "holding": 1.0 if self._holding else 0.0,
            "hold_force_n": self._hold_force_n,
            "hold_from_mps": self._hold_from_mps,
            "critic_xi_norm": self._critic.xi_norm,
        }
        for key, wk in zip(self._critic_keys, w, strict=True):
            out[key] = wk
        return out


class GradientAdaptiveController(AdaptiveOptimalController):
    """``gradient-adaptive``: the same loop; Theta_hat from the prediction-error gradient law
    ``Theta_hat_dot = gamma*Psi_f*(y - Theta_hat^T Psi_f)``, with no G, Q or H."""

    Gains: ClassVar[type[LoopGains]] = GradientAdaptiveGains
    _USE_H: ClassVar[bool] = False


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class CriticActorController(AdaptiveOptimalController):
    """``critic-actor``: the same loop and estimator; ``u_o`` from a critic-actor ADP (the
    paper's comparison, ref. [31]) instead of the single critic (``critic.ActorCritic``)."""

    Gains: ClassVar[type[LoopGains]] = CriticActorGains
    CONSTRUCTION_GAINS: ClassVar[frozenset[str]] = (
        AdaptiveOptimalController.CONSTRUCTION_GAINS | {"actor_rate_per_s"})

    @staticmethod
    def _make_critic(model: NominalModel, gains: LoopGains,
                     powers: tuple[int, ...]) -> SingleCritic:
        return ActorCritic(
            model.k5, gains.critic_q, gains.critic_r, powers=powers,
            scale_radps=gains.critic_scale_radps, learning_rate=gains.critic_learning_rate,
            forgetting_per_s=gains.critic_forgetting_per_s,
            initial_weights=tuple(0.0 for _ in powers),
            actor_rate_per_s=gains.actor_rate_per_s)  # type: ignore[attr-defined]

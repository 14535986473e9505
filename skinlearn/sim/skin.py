r"""A stretchable piezoresistive skin strip read through a voltage divider into a 10-bit ADC.

Chain (see :class:`skinlearn.sim.config.SkinConfig` for every parameter and its default):

.. math::

    \varepsilon &= \varepsilon_0 + \sigma\,t\,q/L + c_p\,p/p_s
        &&\text{pre-stretch + bending + chamber inflation}\\
    x &= w \ln(1 + e^{\varepsilon/w})
        &&\text{a compressed strip slackens}\\
    y &= x + a_r(x - \bar x_{\tau_r}) + a_c\,\bar x_{\tau_c} + \textstyle\sum_i w_i(P_{r_i}[x] - x)
        &&\text{relaxation, creep, hysteresis}\\
    R &= R_0\,(1 + a_m e^{-c/c_0})(1 + d)(1 + GF\,y + \beta y^2)
        &&\text{first-cycle effect, drift}\\
    N &= \lfloor 1024\,R/(R + R_f) + \nu \rfloor \in [0, 1023]
        &&\text{divider into the ADC, noise } \nu

:math:`\bar x_\tau` is a first-order low-pass of :math:`x` with time constant τ, :math:`P_r` the
play (backlash) operator of half-width r, :math:`c` the number of full-scale strain cycles
completed (counted on unloading, :math:`\mathrm d c = \max(0, -\mathrm d x) / x_{fs}`: the
first loading reads high, later ones less; the paper's two warm-up cycles remove it), :math:`d`
a random walk of the base resistance. :math:`\sigma = +1` for the skin over compartment A
(convex when q > 0); the softplus makes the concave, compressed side barely respond; the
relaxation overshoots ~10 % and the hysteresis is a rate-independent Prandtl–Ishlinskii loop
(unloading reads higher than loading). The model is
updated at the skin board's sample times; its dynamics (τ ≥ 1 s, rate-independent
hysteresis) are slow against any board rate above ~50 Hz.
"""

from __future__ import annotations

import math

from skinlearn.sim.config import SkinConfig
from skinlearn.sim.noise import Stream


def play(x: float, y_prev: float, r: float) -> float:
    """The play operator: output follows ``x`` with a backlash of half-width ``r``."""
    return max(x - r, min(x + r, y_prev))


class Skin:
    """State of one skin strip; :meth:`sample` advances it and returns its resistance (Ω)."""

    def __init__(
        self,
        cfg: SkinConfig,
        length_m: float,
        supply_kpa: float,
        initial_cycles: float,
        noise: Stream,
    ) -> None:
        self.cfg = cfg
        self._bend_gain = cfg.bend_sign * cfg.offset_m / length_m
        self._press_gain = cfg.inflation_strain / supply_kpa
        self._widths = tuple(r * cfg.full_scale_strain for r in cfg.hysteresis_widths)
        self._noise = noise
        x0 = self.slack_strain(cfg.prestrain)
        self.x = self.x_relax = self.x_creep = x0
        self.plays = [x0] * len(self._widths)
        self.cycles = initial_cycles
        self.drift = 0.0
        self.t_s: float | None = None

    def strain(self, q_rad: float, pressure_kpa: float) -> float:
        """Geometric strain ε of the strip (before slack)."""
        return self.cfg.prestrain + self._bend_gain * q_rad + self._press_gain * pressure_kpa

    def slack_strain(self, eps: float) -> float:
        """Softplus: ε for a stretched strip, ~0 for a compressed (slack) one."""
        w = self.cfg.slack_width
        z = eps / w
        return eps if z > 30 else w * math.log1p(math.exp(z))

    def sample(self, t_s: float, q_rad: float, pressure_kpa: float) -> float:
        """Advance the skin's history to time ``t_s`` and return its resistance (Ω)."""
        cfg = self.cfg
        x = self.slack_strain(self.strain(q_rad, pressure_kpa))
        dt = 0.0 if self.t_s is None else t_s - self.t_s
        self.t_s = t_s
        if dt > 0:
            self.x_relax += (x - self.x_relax) * (1.0 - math.exp(-dt / cfg.relax_tau_s))
            self.x_creep += (x - self.x_creep) * (1.0 - math.exp(-dt / cfg.creep_tau_s))
            self.drift += cfg.drift_per_sqrt_hour * math.sqrt(dt / 3600.0) * self._noise.normal()
        if x < self.x:  # a cycle completes on unloading
            self.cycles += (self.x - x) / cfg.full_scale_strain
        self.x = x
        hyst = 0.0
        for i, (r, w) in enumerate(zip(self._widths, cfg.hysteresis_weights, strict=False)):
            self.plays[i] = p = play(x, self.plays[i], r)
            hyst += w * (p - x)
        y = x + cfg.relax_fraction * (x - self.x_relax) + cfg.creep_fraction * self.x_creep + hyst
        first_cycle = 1.0 + cfg.first_cycle_gain * math.exp(-self.cycles / cfg.first_cycle_cycles)
        return (
            cfg.r0_ohm
            * first_cycle
            * (1.0 + self.drift)
            * (1.0 + cfg.gauge_factor * y + cfg.quadratic * y * y)
        )


def adc_counts(resistance_ohm: float, divider_ohm: float, noise_counts: float) -> int:
    """10-bit ratiometric ADC reading of the divider :math:`V/V_{cc} = R/(R + R_f)`."""
    n = math.floor(1024.0 * resistance_ohm / (resistance_ohm + divider_ohm) + noise_counts)
    return 0 if n < 0 else min(n, 1023)

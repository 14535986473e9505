r"""Two pneumatic compartments driven by PWM valves, and the torque they exert.

Per compartment (see :class:`skinlearn.sim.config.PneumaticsConfig`):

.. math::

    e = \mathrm{clip}\!\left(\frac{u - u_0}{u_1 - u_0}, 0, 1\right), \qquad
    p_{ss}(u) = p_s\,(1 - (1 - e)^{\gamma}), \qquad
    \dot p = \frac{p_{ss} - p}{\tau}, \quad \tau = \tau_{fill} \text{ if } p_{ss} > p
    \text{ else } \tau_{vent}

with a dead zone below :math:`u_0` (the valve's minimum on-time × 100 Hz) and saturation above
:math:`u_1`; a compartment with zero duty vents. The torque on the segment, positive toward
compartment A, is :math:`\tau = \tau_A(p_A) - \tau_B(p_B)` with
:math:`\tau_c(p) = \tau_{max,c}\,(a x + (1 - a) x^2)`, :math:`x = p / p_s` (the pleats unfold:
the effective area grows with pressure). Pressures in kPa
(gauge), torque in Nm. The first-order step uses the exact exponential of the linear ODE over
the step, so it is exact for a duty held constant over the step.
"""

from __future__ import annotations

import math

from skinlearn.sim.config import PneumaticsConfig


def steady_pressure_kpa(duty: float, cfg: PneumaticsConfig) -> float:
    """:math:`p_{ss}(u)` for a duty ``u`` in [0, 1]."""
    e = (duty - cfg.dead_zone_duty) / (cfg.saturation_duty - cfg.dead_zone_duty)
    if e <= 0.0:
        return 0.0
    if e >= 1.0:
        return cfg.supply_kpa
    return cfg.supply_kpa * (1.0 - (1.0 - e) ** cfg.fill_exponent)


def compartment_torque_nm(
    pressure_kpa: float, torque_max_nm: float, cfg: PneumaticsConfig
) -> float:
    """:math:`\\tau_c(p) = \\tau_{max}(a x + (1 - a) x^2)` with :math:`x = p / p_s`."""
    x = pressure_kpa / cfg.supply_kpa
    a = cfg.torque_linear_fraction
    return torque_max_nm * (a * x + (1.0 - a) * x * x)


class Pneumatics:
    """Chamber pressures of compartments A and B under commanded duties."""

    def __init__(self, cfg: PneumaticsConfig, dt_s: float) -> None:
        self.cfg = cfg
        self.pressure_kpa = [0.0, 0.0]
        self.duty = (0.0, 0.0)
        self._target = [0.0, 0.0]
        self._k_fill = 1.0 - math.exp(-dt_s / cfg.tau_fill_s)
        self._k_vent = 1.0 - math.exp(-dt_s / cfg.tau_vent_s)

    def set_duty(self, duty_a: float, duty_b: float) -> None:
        self.duty = (duty_a, duty_b)
        self._target = [steady_pressure_kpa(u, self.cfg) for u in self.duty]

    def step(self) -> float:
        """Advance one step; return the net torque on the segment (Nm, positive toward A)."""
        p, cfg = self.pressure_kpa, self.cfg
        for i in (0, 1):
            target = self._target[i]
            k = self._k_fill if target > p[i] else self._k_vent
            p[i] += (target - p[i]) * k
        a, b = cfg.torque_max_nm
        return compartment_torque_nm(p[0], a, cfg) - compartment_torque_nm(p[1], b, cfg)

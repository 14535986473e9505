r"""Slotine–Li adaptive tracking control of the PCC segment, with the usual robustifications.

With the curvature :math:`q` (rad), the reference :math:`q_d(t)` and its derivatives
(sources §2; Slotine & Li 1987 — the paper's minus sign in :math:`s` is a typo):

.. math::

    \tilde q = q - q_d, \qquad
    \dot q_r = \dot q_d - \lambda\tilde q, \qquad
    \ddot q_r = \ddot q_d - \lambda\dot{\tilde q}, \qquad
    s = \dot q - \dot q_r = \dot{\tilde q} + \lambda\tilde q,

.. math::

    \tau = Y(q, \dot q, \dot q_r, \ddot q_r)\,\hat\Theta - K_D\,s

with the regressor :math:`Y` of :mod:`skinlearn.control.pcc` and
:math:`\hat\Theta = [\widehat{mL^2}, \hat K, \hat D]`. On :math:`s = 0` the error obeys
:math:`\dot{\tilde q} = -\lambda\tilde q`, i.e. decays as :math:`e^{-\lambda t}`.

Adaptation (the paper's law is :math:`\dot{\hat\Theta} = -\Gamma Y^\top s`), robustified
(Ioannou & Sun 1996):

.. math::

    \dot{\hat\Theta} = \begin{cases}
        0 & |s| \le \delta \ \text{(dead zone)}\ \text{or the torque saturated (optional)} \\
        -\Gamma\left(Y^\top s_\delta + \sigma(\hat\Theta - \Theta_0)\right) & \text{otherwise}
    \end{cases}
    \qquad s_\delta = s - \delta\,\mathrm{sgn}(s)

followed by the projection of :math:`\hat\Theta` onto the box
:math:`[\Theta_{min}, \Theta_{max}]`. :math:`\delta = 0`, :math:`\sigma = 0` and no projection
is the paper's law. :math:`\hat\Theta` is integrated by explicit Euler over the tick; the torque
of a tick uses the estimate *before* that tick's update.

Units: :math:`q` rad, :math:`\dot q` rad/s, :math:`s` rad/s, :math:`\tau` Nm (the calibration's
nominal torque), :math:`\lambda` 1/s, :math:`K_D` Nms/rad, :math:`\Gamma` diagonal,
:math:`\sigma` 1/(unit of :math:`Y^\top s` per unit of :math:`\Theta`), :math:`\delta` rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from skinlearn.control.config import ControllerConfig
from skinlearn.control.pcc import Theta, regressor


@dataclass(frozen=True, slots=True)
class Reference:
    """The desired curvature and its first two derivatives (rad, rad/s, rad/s²)."""

    q: float
    qd: float
    qdd: float


@dataclass(frozen=True, slots=True)
class AdaptiveState:
    """:math:`\\hat\\Theta`, and the terms of the step that produced it (for the log).

    Attributes:
        theta: the parameter estimate to use at the next step.
        q_err: :math:`\\tilde q` (rad); s: :math:`s` (rad/s); qd_r, qdd_r: the reference
            velocity and acceleration (rad/s, rad/s²); y: the regressor; tau_model:
            :math:`Y\\hat\\Theta` (Nm).
        adapting: whether :math:`\\hat\\Theta` changed (false inside the dead zone, when frozen
            by saturation, or with zero gains); projected: whether the box clipped it.
    """

    theta: Theta
    q_err: float = 0.0
    s: float = 0.0
    qd_r: float = 0.0
    qdd_r: float = 0.0
    y: Theta = (0.0, 0.0, 0.0)
    tau_model: float = 0.0
    adapting: bool = False
    projected: bool = False


@dataclass(frozen=True, slots=True)
class SlotineLi:
    """The control law and its adaptation; :meth:`step` is a pure function of its arguments.

    Attributes:
        lam: :math:`\\lambda` (1/s); kd: :math:`K_D`; gamma: diagonal of :math:`\\Gamma`.
        theta_min, theta_max: the projection box (used if ``projection``).
        sigma, theta_anchor: σ-modification and its :math:`\\Theta_0`.
        dead_zone: :math:`\\delta` on :math:`s` (rad/s).
        tau_range: (lowest, highest) torque the actuators can deliver (Nm); with
            ``freeze_when_saturated`` adaptation holds while the command lies outside it.
    """

    lam: float = 3.2
    kd: float = 0.8
    gamma: Theta = (1.2, 1.2, 1.2)
    projection: bool = False
    theta_min: Theta = (0.0, 0.0, 0.0)
    theta_max: Theta = (math.inf, math.inf, math.inf)
    sigma: float = 0.0
    theta_anchor: Theta = (0.0, 0.0, 0.0)
    dead_zone: float = 0.0
    freeze_when_saturated: bool = False
    tau_range: tuple[float, float] = (-math.inf, math.inf)

    @classmethod
    def from_config(
        cls, cfg: ControllerConfig, tau_range: tuple[float, float] | None = None
    ) -> SlotineLi:
        return cls(
            lam=cfg.lambda_per_s,
            kd=cfg.kd,
            gamma=cfg.gamma,
            projection=cfg.projection,
            theta_min=cfg.theta_min,
            theta_max=cfg.theta_max,
            sigma=cfg.sigma,
            theta_anchor=cfg.sigma_anchor,
            dead_zone=cfg.dead_zone_rad_s,
            freeze_when_saturated=cfg.freeze_when_saturated,
            tau_range=tau_range if tau_range is not None else (-math.inf, math.inf),
        )

    def initial_state(self, theta0: Theta) -> AdaptiveState:
        """The state before the first step (``theta0`` projected if projection is on)."""
        theta = self._project(theta0)[0] if self.projection else theta0
        return AdaptiveState(theta=theta)

    def _project(self, theta: Theta) -> tuple[Theta, bool]:
        lo, hi = self.theta_min, self.theta_max
        out = (
            min(max(theta[0], lo[0]), hi[0]),
            min(max(theta[1], lo[1]), hi[1]),
            min(max(theta[2], lo[2]), hi[2]),
        )
        return out, out != theta

    def step(
        self, state: AdaptiveState, q: float, qd: float, ref: Reference, dt: float
    ) -> tuple[float, AdaptiveState]:
        """One tick: the torque for curvature ``q`` (rad) and rate ``qd`` (rad/s) against
        ``ref``, and the state after adapting over ``dt`` seconds."""
        lam = self.lam
        q_err = q - ref.q
        qd_err = qd - ref.qd
        qd_r = ref.qd - lam * q_err
        qdd_r = ref.qdd - lam * qd_err
        s = qd_err + lam * q_err
        y = regressor(q, qd, qd_r, qdd_r)
        th = state.theta
        tau_model = y[0] * th[0] + y[1] * th[1] + y[2] * th[2]
        tau = tau_model - self.kd * s

        delta = self.dead_zone
        lo, hi = self.tau_range
        frozen = abs(s) <= delta or (self.freeze_when_saturated and not lo <= tau <= hi)
        if frozen or dt <= 0.0:
            new_theta, adapting, projected = th, False, False
        else:
            s_d = s - math.copysign(delta, s)
            g, sig, a = self.gamma, self.sigma, self.theta_anchor
            new_theta = (
                th[0] - dt * g[0] * (y[0] * s_d + sig * (th[0] - a[0])),
                th[1] - dt * g[1] * (y[1] * s_d + sig * (th[1] - a[1])),
                th[2] - dt * g[2] * (y[2] * s_d + sig * (th[2] - a[2])),
            )
            projected = False
            if self.projection:
                new_theta, projected = self._project(new_theta)
            adapting = new_theta != th
        return tau, AdaptiveState(
            theta=new_theta,
            q_err=q_err,
            s=s,
            qd_r=qd_r,
            qdd_r=qdd_r,
            y=y,
            tau_model=tau_model,
            adapting=adapting,
            projected=projected,
        )

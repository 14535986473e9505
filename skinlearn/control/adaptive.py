r"""Slotine–Li adaptive tracking control of n PCC segments, with the usual robustifications.

With the curvatures :math:`q` (rad, one per segment), the reference :math:`q_d(t)` and its
derivatives (sources §2; Slotine & Li 1987 — the paper's minus sign in :math:`s` is a typo),
every line per segment (Λ = λI):

.. math::

    \tilde q = q - q_d, \qquad
    \dot q_r = \dot q_d - \lambda\tilde q, \qquad
    \ddot q_r = \ddot q_d - \lambda\dot{\tilde q}, \qquad
    s = \dot q - \dot q_r = \dot{\tilde q} + \lambda\tilde q,

.. math::

    \tau = Y(q, \dot q, \dot q_r, \ddot q_r)\,\hat\Theta - K_D\,s

with the regressor :math:`Y` of :mod:`skinlearn.control.pcc` and
:math:`\hat\Theta = [\widehat{m_1L_1^2}, \hat K_1, \hat D_1, \dots]`. On :math:`s = 0` the
error obeys :math:`\dot{\tilde q} = -\lambda\tilde q`, i.e. decays as :math:`e^{-\lambda t}`.

Adaptation (the paper's law is :math:`\dot{\hat\Theta} = -\Gamma Y^\top s`), robustified
(Ioannou & Sun 1996):

.. math::

    \dot{\hat\Theta} = \begin{cases}
        0 & \max_i |s_i| \le \delta \ \text{(dead zone)}\ \text{or a torque saturated (optional)} \\
        -\Gamma\left(Y^\top s_\delta + \sigma(\hat\Theta - \Theta_0)\right) & \text{otherwise}
    \end{cases}
    \qquad s_{\delta,i} = \begin{cases} 0 & |s_i| \le \delta \\
        s_i - \delta\,\mathrm{sgn}(s_i) & \text{otherwise} \end{cases}

followed by the projection of :math:`\hat\Theta` onto the box
:math:`[\Theta_{min}, \Theta_{max}]`. :math:`\delta = 0`, :math:`\sigma = 0` and no projection
is the paper's law; one segment is the paper's scalar law exactly. :math:`\hat\Theta` is
integrated by explicit Euler over the tick; the torque of a tick uses the estimate *before*
that tick's update.

Units: :math:`q` rad, :math:`\dot q` rad/s, :math:`s` rad/s, :math:`\tau` Nm (the calibration's
nominal torque), :math:`\lambda` 1/s, :math:`K_D` Nms/rad, :math:`\Gamma` diagonal,
:math:`\sigma` 1/(unit of :math:`Y^\top s` per unit of :math:`\Theta`), :math:`\delta` rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from skinlearn.control.config import ControllerConfig
from skinlearn.control.pcc import Theta
from skinlearn.sim.chain import Chain

Vector = tuple[float, ...]
"""One value per segment."""

UNBOUNDED = (-math.inf, math.inf)


@dataclass(frozen=True, slots=True)
class Reference:
    """The desired curvatures and their first two derivatives, one per segment (rad, rad/s,
    rad/s²)."""

    q: Vector
    qd: Vector
    qdd: Vector


@dataclass(frozen=True, slots=True)
class AdaptiveState:
    """:math:`\\hat\\Theta`, and the terms of the step that produced it (for the log).

    Attributes:
        theta: the parameter estimate to use at the next step (three per segment).
        q_err: :math:`\\tilde q` (rad); s: :math:`s` (rad/s); qd_r, qdd_r: the reference
            velocity and acceleration (rad/s, rad/s²), one per segment; tau_model:
            :math:`Y\\hat\\Theta` (Nm, per segment).
        adapting: whether :math:`\\hat\\Theta` changed (false inside the dead zone, when frozen
            by saturation, or with zero gains); projected: whether the box clipped it.
    """

    theta: Theta
    q_err: Vector = ()
    s: Vector = ()
    qd_r: Vector = ()
    qdd_r: Vector = ()
    tau_model: Vector = ()
    adapting: bool = False
    projected: bool = False


def per_segment(triple: Sequence[float], n: int) -> Theta:
    """A per-segment triple (m·L², K, D) repeated for ``n`` segments: Θ's layout."""
    return tuple(float(x) for x in triple) * n


@dataclass(frozen=True, slots=True)
class SlotineLi:
    """The control law and its adaptation; :meth:`step` is a pure function of its arguments.

    Attributes:
        chain: the model's geometry (segment lengths, gravity); its n is the law's.
        lam: :math:`\\lambda` (1/s); kd: :math:`K_D`; gamma: diagonal of :math:`\\Gamma`
            (per segment, as (m·L², K, D) triples: Θ's layout).
        theta_min, theta_max: the projection box (used if ``projection``), Θ's layout.
        sigma, theta_anchor: σ-modification and its :math:`\\Theta_0`.
        dead_zone: :math:`\\delta` on each :math:`s_i` (rad/s).
        tau_range: per segment, (lowest, highest) torque the actuators can deliver (Nm); with
            ``freeze_when_saturated`` adaptation holds while any command lies outside it.
    """

    chain: Chain = field(default_factory=lambda: Chain((0.124,)))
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
    tau_range: tuple[tuple[float, float], ...] = (UNBOUNDED,)

    def __post_init__(self) -> None:
        p = 3 * self.chain.n
        for name in ("gamma", "theta_min", "theta_max", "theta_anchor"):
            if len(getattr(self, name)) != p:
                raise ValueError(f"{name} needs {p} values (3 per segment)")
        if len(self.tau_range) != self.chain.n:
            raise ValueError(f"tau_range needs one (low, high) per segment ({self.chain.n})")

    @classmethod
    def from_config(
        cls, cfg: ControllerConfig, tau_range: Sequence[tuple[float, float]] | None = None
    ) -> SlotineLi:
        chain = cfg.chain()
        n = chain.n
        return cls(
            chain=chain,
            lam=cfg.lambda_per_s,
            kd=cfg.kd,
            gamma=per_segment(cfg.gamma, n),
            projection=cfg.projection,
            theta_min=per_segment(cfg.theta_min, n),
            theta_max=per_segment(cfg.theta_max, n),
            sigma=cfg.sigma,
            theta_anchor=per_segment(cfg.sigma_anchor, n),
            dead_zone=cfg.dead_zone_rad_s,
            freeze_when_saturated=cfg.freeze_when_saturated,
            tau_range=tuple(tau_range) if tau_range is not None else (UNBOUNDED,) * n,
        )

    def initial_state(self, theta0: Sequence[float]) -> AdaptiveState:
        """The state before the first step (``theta0`` projected if projection is on); a
        (m·L², K, D) triple is used for every segment."""
        th = tuple(float(x) for x in theta0)
        if len(th) == 3:
            th = per_segment(th, self.chain.n)
        if len(th) != 3 * self.chain.n:
            raise ValueError(f"theta0 needs 3 or {3 * self.chain.n} values, got {len(th)}")
        theta = self._project(th)[0] if self.projection else th
        return AdaptiveState(theta=theta)

    def _project(self, theta: Theta) -> tuple[Theta, bool]:
        out = tuple(
            min(max(t, lo), hi)
            for t, lo, hi in zip(theta, self.theta_min, self.theta_max, strict=True)
        )
        return out, out != theta

    def step(
        self,
        state: AdaptiveState,
        q: Sequence[float],
        qd: Sequence[float],
        ref: Reference,
        dt: float,
    ) -> tuple[Vector, AdaptiveState]:
        r"""One tick: the torques for curvatures ``q`` (rad) and rates ``qd`` (rad/s) against
        ``ref``, and the state after adapting over ``dt`` seconds.

        Y is used through its structure (:meth:`Chain.mass_regressor`'s n × n mass block,
        K and D diagonal): :math:`(Y\Theta)_k = \sum_i w_{ki}\Theta_{m,i} + q_k\Theta_{K,k}
        + \dot q_{r,k}\Theta_{D,k}`, and :math:`Y^\top s` likewise."""
        lam, n = self.lam, self.chain.n
        rq, rqd, rqdd = ref.q, ref.qd, ref.qdd
        q_err, qd_r, qdd_r, s = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
        for i in range(n):
            e = q[i] - rq[i]
            ed = qd[i] - rqd[i]
            q_err[i] = e
            qd_r[i] = rqd[i] - lam * e
            qdd_r[i] = rqdd[i] - lam * ed
            s[i] = ed + lam * e
        w = self.chain.mass_regressor(q, qd, qd_r, qdd_r)
        th = state.theta
        tau_model, tau = [0.0] * n, [0.0] * n
        for k in range(n):
            wk = w[k]
            acc = 0.0
            for i in range(n):
                acc += wk[i] * th[3 * i]
            acc += q[k] * th[3 * k + 1]
            acc += qd_r[k] * th[3 * k + 2]
            tau_model[k] = acc
            tau[k] = acc - self.kd * s[k]

        delta = self.dead_zone
        saturated = False
        if self.freeze_when_saturated:
            for t, (lo, hi) in zip(tau, self.tau_range, strict=True):
                if not lo <= t <= hi:
                    saturated = True
        frozen = saturated or all(abs(x) <= delta for x in s)
        if frozen or dt <= 0.0:
            new_theta, adapting, projected = th, False, False
        else:
            s_d = [0.0 if abs(x) <= delta else x - math.copysign(delta, x) for x in s]
            g, sig, a = self.gamma, self.sigma, self.theta_anchor
            new = list(th)
            for i in range(n):
                yts = 0.0
                for k in range(n):
                    yts += w[k][i] * s_d[k]
                for p, y in (
                    (3 * i, yts),
                    (3 * i + 1, q[i] * s_d[i]),
                    (3 * i + 2, qd_r[i] * s_d[i]),
                ):
                    new[p] = th[p] - dt * g[p] * (y + sig * (th[p] - a[p]))
            new_theta = tuple(new)
            projected = False
            if self.projection:
                new_theta, projected = self._project(new_theta)
            adapting = new_theta != th
        return tuple(tau), AdaptiveState(
            theta=new_theta,
            q_err=tuple(q_err),
            s=tuple(s),
            qd_r=tuple(qd_r),
            qdd_r=tuple(qdd_r),
            tau_model=tuple(tau_model),
            adapting=adapting,
            projected=projected,
        )

"""Safety of the control loop: the curvature limit and the finite-value checks.

Every check here is cheap and runs in every tick, before the command is sent. A failed check
raises :class:`~skinlearn.record.session.TickFault`; the session engine then vents every
compartment in the same tick and ends the session, and the message says what happened and
when:

- **non-finite estimate** — the estimator returned NaN or ±inf (or its rate, or the torque,
  is not finite);
- **curvature limit** — the estimate, or a valid motion-capture curvature, lies beyond
  ``±curvature_limit_rad``;
- **uncertain estimate** — the estimator's σ̂ (a seed ensemble's calibrated spread, rad)
  exceeds ``sigma_limit_rad``: the members disagree, as they do when an input leaves the
  range they were trained on (a saturated or detached skin), so the estimate is not to be
  tracked on. A non-finite σ̂ is a non-finite estimate. Estimators without σ̂ skip this check.

The skin watchdog (no skin frame for ``(watchdog_ticks − 1)·T_tick + T_frame``) is the
engine's stream check, set by :func:`skinlearn.control.runner.session_config`; the PWM clamp
is the rig's (``Rig.set_pwm``), the only one.
"""

from __future__ import annotations

import logging
import math

from skinlearn.record.session import TickFault

log = logging.getLogger("skinlearn.control")


class Watchdog:
    """The per-tick checks of the controller's values."""

    def __init__(self, curvature_limit_rad: float, sigma_limit_rad: float = math.inf) -> None:
        self.limit = curvature_limit_rad
        self.sigma_limit = sigma_limit_rad

    def check(
        self,
        tick: int,
        q_hat: float,
        qd_hat: float,
        q_mocap: float | None,
        sigma: float | None = None,
        segment: int | None = None,
    ) -> None:
        """Raise on the first fault found at this tick. ``q_mocap`` is the newest valid
        motion-capture curvature (None without one); ``sigma`` the estimate's σ̂ in rad (None:
        the estimator gives none); ``segment`` (0-based) names the segment in the message when
        there are several."""
        of = "" if segment is None else f" of segment {segment + 1}"
        finite_sigma = sigma is None or math.isfinite(sigma)
        if not (math.isfinite(q_hat) and math.isfinite(qd_hat) and finite_sigma):
            raise TickFault(
                "non_finite",
                "estimator",
                f"estimate{of} not finite at tick {tick} (q̂ = {q_hat}, q̂̇ = {qd_hat}"
                + (f", σ̂ = {sigma})" if sigma is not None else ")"),
                tick,
            )
        if sigma is not None and sigma > self.sigma_limit:
            raise TickFault(
                "uncertain",
                "estimator",
                f"estimate{of} uncertain at tick {tick}: σ̂ = {math.degrees(sigma):.2f}° beyond "
                f"the limit {math.degrees(self.sigma_limit):.2f}° (controller.toml "
                "sigma_limit_rad)",
                tick,
            )
        if abs(q_hat) > self.limit:
            raise TickFault(
                "curvature_limit",
                "estimator",
                f"estimated curvature{of} {math.degrees(q_hat):.1f}° beyond the limit "
                f"±{math.degrees(self.limit):.1f}° at tick {tick}",
                tick,
            )
        if q_mocap is not None and abs(q_mocap) > self.limit:
            raise TickFault(
                "curvature_limit",
                "mocap",
                f"motion-capture curvature{of} {math.degrees(q_mocap):.1f}° beyond the limit "
                f"±{math.degrees(self.limit):.1f}° at tick {tick}",
                tick,
            )

    @staticmethod
    def check_torque(tick: int, tau: float) -> None:
        if not math.isfinite(tau):
            raise TickFault(
                "non_finite", "controller", f"torque not finite at tick {tick} (τ = {tau})", tick
            )

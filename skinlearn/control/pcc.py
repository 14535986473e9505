r"""The PCC model of one planar segment in linear-in-parameters form (sources §3).

.. math::

    m L^2 f(q)\,\ddot q + \tfrac12 m L^2 f'(q)\,\dot q^2 + D\,\dot q + K\,q = \tau

with the shape function :math:`f` of :mod:`skinlearn.sim.segment` (mass lumped at the arc's
centre of mass, series near 0) and no gravity (a horizontal table). With
:math:`C(q, \dot q) = \tfrac12 m L^2 f'(q)\dot q` (so that :math:`\dot M - 2C = 0`) and the
parameter vector :math:`\Theta = [m L^2,\ K,\ D]` the Slotine–Li regressor is

.. math::

    Y(q, \dot q, \dot q_r, \ddot q_r) =
        \left[f(q)\,\ddot q_r + \tfrac12 f'(q)\,\dot q\,\dot q_r,\ \ q,\ \ \dot q_r\right],
    \qquad Y\Theta = M(q)\ddot q_r + (C(q,\dot q) + D)\,\dot q_r + K q .

With :math:`\dot q_r = \dot q` and :math:`\ddot q_r = \ddot q` it gives the model's torque.
Units: rad, rad/s, rad/s², Nm; :math:`\Theta` in kg·m², Nm/rad, Nms/rad (or the calibration's
nominal torque units, see ``docs/control.md``). Plain floats: this runs once per control tick.
"""

from __future__ import annotations

from skinlearn.sim.segment import inertia_shape, inertia_shape_derivative

Theta = tuple[float, float, float]
"""Θ = (m·L² [kg·m²], K [Nm/rad], D [Nms/rad])."""

PARAMETER_NAMES = ("m_l2", "stiffness", "damping")


def regressor(q: float, qd: float, qd_r: float, qdd_r: float) -> Theta:
    """:math:`Y(q, \\dot q, \\dot q_r, \\ddot q_r)` for :math:`\\Theta = [mL^2, K, D]`."""
    return (
        inertia_shape(q) * qdd_r + 0.5 * inertia_shape_derivative(q) * qd * qd_r,
        q,
        qd_r,
    )


def dot(y: Theta, theta: Theta) -> float:
    """:math:`Y\\Theta`."""
    return y[0] * theta[0] + y[1] * theta[1] + y[2] * theta[2]


def inverse_dynamics(theta: Theta, q: float, qd: float, qdd: float) -> float:
    """The torque (Nm) that gives acceleration ``qdd`` at state ``(q, qd)``: :math:`Y(q, \\dot q,
    \\dot q, \\ddot q)\\,\\Theta`."""
    return dot(regressor(q, qd, qd, qdd), theta)


def mass_matrix(theta: Theta, q: float) -> float:
    """:math:`M(q) = mL^2 f(q)` (kg·m²)."""
    return theta[0] * inertia_shape(q)


def coriolis(theta: Theta, q: float, qd: float) -> float:
    """:math:`C(q, \\dot q) = \\tfrac12 mL^2 f'(q)\\dot q` (Nms/rad)."""
    return 0.5 * theta[0] * inertia_shape_derivative(q) * qd

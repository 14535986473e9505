r"""Planar single-segment piecewise-constant-curvature (PCC) dynamics.

The segment is an inextensible arc of length :math:`L` whose bending angle (degree of curvature)
is :math:`q` in radians; its mass :math:`m` is lumped at the arc's centre of mass. On a
horizontal table there is no gravity term:

.. math::

    M(q)\,\ddot q + C(q,\dot q)\,\dot q + D\,\dot q + K\,q + \tau_f = \tau,
    \qquad M(q) = m L^2 f(q), \qquad C(q,\dot q) = \tfrac12 m L^2 f'(q)\,\dot q

with :math:`f(q) = 2(q^2\cos q + q^2 - 4q\sin q - 4\cos q + 4)/q^6` (so :math:`f(0) = 1/36`),
and :math:`\tau_f` the Coulomb friction of the ball transfers under the tip. Units: rad, s, Nm.

The closed forms of :math:`f` and :math:`f'` cancel catastrophically near :math:`q = 0`; below
``SERIES_SWITCH_RAD`` the Taylor series (to :math:`q^{10}` and :math:`q^9`) is used instead.
At the switch both agree to ~1e-12 relative.

Integration: :math:`D/M \approx 4000\ \mathrm{s^{-1}}`, so the system is stiff (a fast mode of
~0.25 ms beside the slow one of :math:`D/K \approx 0.2` s). Explicit schemes need steps below
~0.5 ms. :meth:`skinlearn.sim.chain.Chain.step` (one segment or n; friction and all) is a
linearly implicit Euler step, unconditionally stable; the slow time constant comes out as
:math:`D/K + \Delta t/2` (0.25 % long at the default 1 ms step).
"""

from __future__ import annotations

import math

SERIES_SWITCH_RAD = 0.5


def inertia_shape(q: float) -> float:
    """:math:`f(q)` such that :math:`M(q) = m L^2 f(q)` (dimensionless)."""
    if abs(q) < SERIES_SWITCH_RAD:
        q2 = q * q
        return (
            1 / 36
            - q2 / 720
            + q2**2 / 33600
            - q2**3 / 2721600
            + q2**4 / 335301120
            - q2**5 / 58118860800
        )
    return inertia_shape_closed(q)


def inertia_shape_derivative(q: float) -> float:
    """:math:`f'(q) = df/dq` (1/rad)."""
    if abs(q) < SERIES_SWITCH_RAD:
        q2 = q * q
        return q * (-1 / 360 + q2 / 8400 - q2**2 / 453600 + q2**3 / 41912640 - q2**4 / 5811886080)
    return inertia_shape_derivative_closed(q)


def inertia_shape_closed(q: float) -> float:
    """The closed form of :math:`f(q)` at any :math:`q \\ne 0` (loses precision near 0)."""
    c, s = math.cos(q), math.sin(q)
    return 2 * (q * q * c + q * q - 4 * q * s - 4 * c + 4) / q**6


def inertia_shape_derivative_closed(q: float) -> float:
    """The closed form of :math:`f'(q)` at any :math:`q \\ne 0`."""
    c, s = math.cos(q), math.sin(q)
    return 2 * (-(q**3) * s - 8 * q * q * c - 4 * q * q + 24 * q * s + 24 * c - 24) / q**7

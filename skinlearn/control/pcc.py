r"""The controller's PCC model of n planar segments in linear-in-parameters form.

The dynamics are :mod:`skinlearn.sim.chain` (sources §3 for one segment, §12 for n):

.. math::

    M(q)\ddot q + C(q,\dot q)\dot q + D\dot q + Kq + G(q) = \tau

with the equivalent parameters, three per segment,
:math:`\Theta = [m_1L_1^2,\ K_1,\ D_1,\ \dots,\ m_nL_n^2,\ K_n,\ D_n]` and the regressor
:math:`Y(q, \dot q, \dot q_r, \ddot q_r)` (n rows, 3n columns) such that

.. math::  Y\Theta = M(q)\ddot q_r + (C(q,\dot q) + D)\,\dot q_r + K q + G(q).

For one segment on a table this is the paper's model:
:math:`Y = [f(q)\ddot q_r + \tfrac12 f'(q)\dot q\dot q_r,\ q,\ \dot q_r]`,
:math:`\Theta = [mL^2, K, D]`. With :math:`\dot q_r = \dot q` and :math:`\ddot q_r = \ddot q` it
gives the model's torque. Units: rad, rad/s, rad/s², Nm; :math:`\Theta` in kg·m², Nm/rad,
Nms/rad (or the calibration's nominal torque units, see ``docs/control.md``). Plain floats:
this runs once per control tick.
"""

from __future__ import annotations

from collections.abc import Sequence

from skinlearn.sim.chain import Chain

Theta = tuple[float, ...]
"""Θ = (m₁·L₁² [kg·m²], K₁ [Nm/rad], D₁ [Nms/rad], m₂·L₂², …): three per segment."""

Regressor = tuple[tuple[float, ...], ...]
"""Y: one row per segment, three columns per segment."""


def split(theta: Sequence[float]) -> tuple[list[float], list[float], list[float]]:
    """(m·L², K, D), each per segment, from Θ."""
    return list(theta[0::3]), list(theta[1::3]), list(theta[2::3])


def regressor(
    chain: Chain,
    q: Sequence[float],
    qd: Sequence[float],
    qd_r: Sequence[float],
    qdd_r: Sequence[float],
) -> Regressor:
    """:math:`Y(q, \\dot q, \\dot q_r, \\ddot q_r)` for Θ (n rows of 3n)."""
    n = chain.n
    w = chain.mass_regressor(q, qd, qd_r, qdd_r)
    rows = []
    for k in range(n):
        row = [0.0] * (3 * n)
        row[0::3] = w[k]  # every segment's m·L² column
        row[3 * k + 1], row[3 * k + 2] = q[k], qd_r[k]
        rows.append(tuple(row))
    return tuple(rows)


def dot(y: Regressor, theta: Sequence[float]) -> tuple[float, ...]:
    """:math:`Y\\Theta` (one torque per segment)."""
    out = []
    for row in y:
        acc = 0.0
        for a, b in zip(row, theta, strict=True):
            acc += a * b
        out.append(acc)
    return tuple(out)


def inverse_dynamics(
    chain: Chain,
    theta: Sequence[float],
    q: Sequence[float],
    qd: Sequence[float],
    qdd: Sequence[float],
) -> tuple[float, ...]:
    """The torques (Nm) that give acceleration ``qdd`` at state ``(q, qd)``:
    :math:`Y(q, \\dot q, \\dot q, \\ddot q)\\,\\Theta`."""
    return dot(regressor(chain, q, qd, qd, qdd), theta)


def mass_matrix(chain: Chain, theta: Sequence[float], q: Sequence[float]) -> list[list[float]]:
    """:math:`M(q)` (kg·m²)."""
    return chain.mass_matrix(split(theta)[0], chain.jacobians(q, [0.0] * chain.n))


def coriolis(
    chain: Chain, theta: Sequence[float], q: Sequence[float], qd: Sequence[float]
) -> list[list[float]]:
    """:math:`C(q, \\dot q)` (Nms/rad)."""
    return chain.coriolis(split(theta)[0], chain.jacobians(q, qd), qd)


def gravity(chain: Chain, theta: Sequence[float], q: Sequence[float]) -> list[float]:
    """:math:`G(q)` (Nm)."""
    return chain.gravity_torque(split(theta)[0], chain.jacobians(q, [0.0] * chain.n))

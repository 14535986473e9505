r"""Planar dynamics of n constant-curvature segments in series, with gravity (docs/control.md,
"n segments").

Segment :math:`i` (1-based) is an inextensible arc of length :math:`L_i` bent by :math:`q_i`
(rad, its degree of curvature); its mass :math:`m_i` is lumped at the arc's centre of mass, as
for one segment (sources §3). In the robot's base frame (x along the base tangent, y toward
positive bending) the tangent at the end of segment :math:`i` has angle
:math:`\phi_i = q_1 + \dots + q_i` (:math:`\phi_0 = 0`), the end (ring :math:`i`) and the
centre of mass are

.. math::

    P_i = P_{i-1} + L_i R(\phi_{i-1})\,t(q_i), \qquad
    p_i = P_{i-1} + L_i R(\phi_{i-1})\,c(q_i), \qquad P_0 = 0,

    t(q) = \left(\tfrac{\sin q}{q},\ \tfrac{1-\cos q}{q}\right), \qquad
    c(q) = \left(\tfrac{1-\cos q}{q^2},\ \tfrac{q-\sin q}{q^2}\right)

with :math:`R(\phi)` the rotation by :math:`\phi`. The Jacobian of :math:`p_i`, scaled by
:math:`1/L_i` (:math:`\hat J_{ij} = \partial p_i/\partial q_j / L_i`), is

.. math::

    \hat J_{ij} = \tfrac{L_j}{L_i} R(\phi_{j-1})\,t'(q_j) + S\,(p_i - P_j)/L_i \ (j < i), \qquad
    \hat J_{ii} = R(\phi_{i-1})\,c'(q_i), \qquad \hat J_{ij} = 0 \ (j > i)

(:math:`S` the rotation by 90°: bending segment :math:`j` turns everything beyond
:math:`P_j` about it and reshapes segment :math:`j`). With :math:`\Theta_{m,i} = m_i L_i^2`:

.. math::

    M = \sum_i \Theta_{m,i}\,\hat J_i^\top \hat J_i, \qquad
    C = \sum_i \Theta_{m,i}\,\hat J_i^\top \dot{\hat J}_i, \qquad
    G = -\sum_i \Theta_{m,i}\,\hat J_i^\top g / L_i

(:math:`g` the gravitational acceleration in the base frame, m/s²; on a horizontal table its
in-plane part is 0). For point masses this :math:`C` equals the Christoffel one, so
:math:`\dot M - 2C` is skew-symmetric. The self terms are today's single-segment ones:
:math:`\hat J_{ii}^\top\hat J_{ii} = |c'(q_i)|^2 = f(q_i)` and
:math:`\hat J_{ii}^\top\dot{\hat J}_{ii} = \tfrac12 f'(q_i)\dot q_i`, evaluated with
:func:`skinlearn.sim.segment.inertia_shape` so that one segment on a table is *exactly* the
single-segment model (the coupling terms are then zero and skipped).

The equation of motion, with :math:`K`, :math:`D` diagonal (per segment):

.. math::  M(q)\ddot q + C(q,\dot q)\dot q + D\dot q + Kq + G(q) + \tau_f = \tau

and the regressor of the equivalent parameters
:math:`\Theta = [m_1L_1^2, K_1, D_1, \dots, m_nL_n^2, K_n, D_n]`:

.. math::

    Y_{k,\,m_i} = \hat J_{ik}\cdot\big(\hat a_i - g/L_i\big), \quad
    \hat a_i = \sum_l \hat J_{il}\,\ddot q_{r,l} + \dot{\hat J}_{il}\,\dot q_{r,l}, \qquad
    Y_{k,\,K_i} = \delta_{ki}\,q_i, \quad Y_{k,\,D_i} = \delta_{ki}\,\dot q_{r,i}

so that :math:`Y\Theta = M\ddot q_r + (C + D)\dot q_r + Kq + G`. The lengths and :math:`g` are
known (measured); the masses, stiffnesses and dampings are what adaptation estimates.

Near :math:`q = 0` the closed forms of :math:`t, c` and their derivatives cancel; below
``SERIES_SWITCH_RAD`` (as for :math:`f`) their Taylor series are used, generated here from the
exact coefficients. Units: m, rad, s, kg, Nm. Plain floats: this runs in every control tick
and every physics step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

from skinlearn.sim.segment import SERIES_SWITCH_RAD, inertia_shape, inertia_shape_derivative

Vec2 = tuple[float, float]
STANDARD_GRAVITY = 9.80665
"""m/s²."""

_TERMS = 7  # series terms in q²: the first dropped is < 1e-17 of the leading one at |q| < 0.5


def _even(a: list[float]) -> list[list[float]]:
    """Coefficients in q² of an even series Σ a_k q^{2k}, of its derivative (odd, as
    q·Σ b_k q^{2k}) and of its second derivative (even), ``_TERMS`` each."""
    d1 = [2 * (k + 1) * a[k + 1] for k in range(_TERMS)]
    d2 = [(2 * k + 2) * (2 * k + 1) * a[k + 1] for k in range(_TERMS)]
    return [a[:_TERMS], d1, d2]


def _odd(a: list[float]) -> list[list[float]]:
    """As :func:`_even` for an odd series q·Σ a_k q^{2k} (derivative even, second odd)."""
    d1 = [(2 * k + 1) * a[k] for k in range(_TERMS)]
    d2 = [(2 * k + 3) * (2 * k + 2) * a[k + 1] for k in range(_TERMS)]
    return [a[:_TERMS], d1, d2]


def _alt(shift: int) -> list[float]:
    """(−1)^k / (2k + shift)!, k = 0 … _TERMS (one spare for the derivatives)."""
    return [(-1) ** k / math.factorial(2 * k + shift) for k in range(_TERMS + 1)]


# t_x = sin q/q, t_y = (1 − cos q)/q, c_x = (1 − cos q)/q², c_y = (q − sin q)/q². Per power of
# q², the coefficients of the twelve values arc_functions returns (t, t', t'', c, c', c'', each
# x then y), highest power first for Horner's rule. t_y, t'_x, t''_y, c_y, c'_x and c''_y are odd:
# q times a series in q².
_TX, _TY, _CX, _CY = _even(_alt(1)), _odd(_alt(2)), _even(_alt(2)), _odd(_alt(3))
_ORDER = [(f, d) for pair in ((_TX, _TY), (_CX, _CY)) for d in range(3) for f in pair]
_SERIES = tuple(tuple(f[d][k] for f, d in _ORDER) for k in reversed(range(_TERMS)))


def arc_functions(q: float) -> tuple[Vec2, Vec2, Vec2, Vec2, Vec2, Vec2]:
    """:math:`t, t', t'', c, c', c''` at ``q`` (rad), each an (x, y) pair (dimensionless)."""
    if abs(q) < SERIES_SWITCH_RAD:
        x = q * q
        v0 = v1 = v2 = v3 = v4 = v5 = v6 = v7 = v8 = v9 = v10 = v11 = 0.0
        for a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 in _SERIES:  # Horner in q²
            v0, v1, v2, v3 = v0 * x + a0, v1 * x + a1, v2 * x + a2, v3 * x + a3
            v4, v5, v6, v7 = v4 * x + a4, v5 * x + a5, v6 * x + a6, v7 * x + a7
            v8, v9, v10, v11 = v8 * x + a8, v9 * x + a9, v10 * x + a10, v11 * x + a11
        return (
            (v0, q * v1),
            (q * v2, v3),
            (v4, q * v5),
            (v6, q * v7),
            (q * v8, v9),
            (v10, q * v11),
        )
    c, s = math.cos(q), math.sin(q)
    q2, q3 = q * q, q * q * q
    q4 = q2 * q2
    return (
        (s / q, (1 - c) / q),
        ((q * c - s) / q2, (q * s + c - 1) / q2),
        (-(q2 * s + 2 * q * c - 2 * s) / q3, (q2 * c - 2 * q * s - 2 * c + 2) / q3),
        ((1 - c) / q2, (q - s) / q2),
        ((q * s + 2 * c - 2) / q3, -(q * c + q - 2 * s) / q3),
        ((q2 * c - 4 * q * s - 6 * c + 6) / q4, (q2 * s + 4 * q * c + 2 * q - 6 * s) / q4),
    )


def gravity_in_base(mounting: str, tilt_rad: float = 0.0, g: float = STANDARD_GRAVITY) -> Vec2:
    """The in-plane gravitational acceleration in the base frame (m/s²).

    ``table``: the bending plane is horizontal, no in-plane gravity. ``hanging``: the plane is
    vertical and the base tangent points straight down, g = (g, 0). ``tilt``: the plane is
    vertical and the base tangent is turned by ``tilt_rad`` from straight down (positive
    toward the robot's +y), g = g·(cos α, −sin α); α = π is a robot standing upright.
    """
    if mounting == "table":
        return (0.0, 0.0)
    if mounting == "hanging":
        return (g, 0.0)
    if mounting == "tilt":
        return (g * math.cos(tilt_rad), -g * math.sin(tilt_rad))
    raise ValueError(f"mounting must be 'table', 'hanging' or 'tilt', got {mounting!r}")


@dataclass(frozen=True, slots=True)
class Jacobians:
    """The kinematic terms of one state: ``j[i][l]`` = :math:`\\hat J_{il}`, ``jd[i][l]`` =
    :math:`\\dot{\\hat J}_{il}` (``l`` ≤ ``i``), and the shape values of each segment
    (:math:`f(q_i)`, :math:`f'(q_i)`). ``j`` and ``jd`` are empty where no coupling exists
    (one segment on a table)."""

    f: tuple[float, ...]
    fp: tuple[float, ...]
    j: tuple[tuple[Vec2, ...], ...]
    jd: tuple[tuple[Vec2, ...], ...]


@dataclass(frozen=True)
class Chain:
    """The geometry of n segments: their lengths (m) and the in-plane gravity in the base frame
    (m/s², :func:`gravity_in_base`)."""

    lengths_m: tuple[float, ...]
    gravity: Vec2 = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not self.lengths_m or any(not (0 < L < math.inf) for L in self.lengths_m):
            raise ValueError(f"lengths_m must be one or more lengths > 0, got {self.lengths_m}")
        if not all(math.isfinite(x) for x in self.gravity):
            raise ValueError(f"gravity must be finite, got {self.gravity}")

    @cached_property
    def n(self) -> int:
        return len(self.lengths_m)

    @cached_property
    def coupled(self) -> bool:
        """Whether any term beyond the single-segment ones exists (n > 1 or gravity)."""
        return self.n > 1 or self.gravity != (0.0, 0.0)

    # -- kinematics --------------------------------------------------------------------------
    def rings(self, q: Sequence[float]) -> list[tuple[float, float, float]]:
        """(x, y, φ) of the base (0, 0, 0) and of each ring 1 … n in the base frame (m, rad)."""
        return self._walk(q)[0]

    def _walk(self, q: Sequence[float]) -> tuple[list[tuple[float, float, float]], list[Vec2]]:
        """The rings from base to tip (x, y, φ) and the segments' centres of mass (m)."""
        rings, centres = [(0.0, 0.0, 0.0)], []
        for L, qi in zip(self.lengths_m, q, strict=True):
            x, y, phi = rings[-1]
            arc = arc_functions(qi)
            (tx, ty), (cx, cy) = arc[0], arc[3]
            co, si = math.cos(phi), math.sin(phi)
            centres.append((x + L * (co * cx - si * cy), y + L * (si * cx + co * cy)))
            rings.append((x + L * (co * tx - si * ty), y + L * (si * tx + co * ty), phi + qi))
        return rings, centres

    def jacobians(self, q: Sequence[float], qd: Sequence[float]) -> Jacobians:
        """:math:`\\hat J`, :math:`\\dot{\\hat J}` and the shape values at ``(q, q̇)``."""
        f = tuple(inertia_shape(x) for x in q)
        fp = tuple(inertia_shape_derivative(x) for x in q)
        if not self.coupled:
            return Jacobians(f, fp, (), ())
        n, lengths = self.n, self.lengths_m
        # Per segment l, for the segments beyond it: w_l = L_l R(φ_{l-1}) t'(q_l), its rate, and
        # the ring P_l at its end with the ring's velocity (flat floats: this runs every step).
        wx, wy, wdx, wdy = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
        px, py, vx, vy = [0.0] * (n + 1), [0.0] * (n + 1), [0.0] * (n + 1), [0.0] * (n + 1)
        jj: list[tuple[Vec2, ...]] = []
        jd: list[tuple[Vec2, ...]] = []
        phi = phid = 0.0
        cos, sin = math.cos, math.sin
        for i in range(n):
            L, qi, qdi = lengths[i], q[i], qd[i]
            (tx, ty), (tpx, tpy), (tppx, tppy), (cx, cy), (cpx, cpy), (cppx, cppy) = arc_functions(
                qi
            )
            co, si = cos(phi), sin(phi)
            # Rotated into the base frame: R c, R c', R c'', R t, R t', R t''.
            rcx, rcy = co * cx - si * cy, si * cx + co * cy
            rcpx, rcpy = co * cpx - si * cpy, si * cpx + co * cpy
            rcppx, rcppy = co * cppx - si * cppy, si * cppx + co * cppy
            rtx, rty = co * tx - si * ty, si * tx + co * ty
            rtpx, rtpy = co * tpx - si * tpy, si * tpx + co * tpy
            rtppx, rtppy = co * tppx - si * tppy, si * tppx + co * tppy
            bx, by, bvx, bvy = px[i], py[i], vx[i], vy[i]
            # The centre and its velocity: the base moves, the frame turns at φ̇, the arc reshapes.
            pcx, pcy = bx + L * rcx, by + L * rcy
            vcx = bvx + L * (-phid * rcy + rcpx * qdi)
            vcy = bvy + L * (phid * rcx + rcpy * qdi)
            inv = 1.0 / L
            row: list[Vec2] = []
            row_d: list[Vec2] = []
            for col in range(i):  # Ĵ_il = (w_l + S(p_i − P_l))/L_i and its rate
                rx, ry = pcx - px[col + 1], pcy - py[col + 1]
                rvx, rvy = vcx - vx[col + 1], vcy - vy[col + 1]
                row.append(((wx[col] - ry) * inv, (wy[col] + rx) * inv))
                row_d.append(((wdx[col] - rvy) * inv, (wdy[col] + rvx) * inv))
            row.append((rcpx, rcpy))
            row_d.append((-phid * rcpy + rcppx * qdi, phid * rcpx + rcppy * qdi))
            jj.append(tuple(row))
            jd.append(tuple(row_d))
            wx[i], wy[i] = L * rtpx, L * rtpy
            wdx[i] = L * (-phid * rtpy + rtppx * qdi)
            wdy[i] = L * (phid * rtpx + rtppy * qdi)
            px[i + 1], py[i + 1] = bx + L * rtx, by + L * rty
            vx[i + 1] = bvx + L * (-phid * rty + rtpx * qdi)
            vy[i + 1] = bvy + L * (phid * rtx + rtpy * qdi)
            phi += qi
            phid += qdi
        return Jacobians(f, fp, tuple(jj), tuple(jd))

    # -- dynamics ----------------------------------------------------------------------------
    def mass_matrix(self, m_l2: Sequence[float], jac: Jacobians) -> list[list[float]]:
        """:math:`M(q)` (kg·m²) from ``m_l2`` = :math:`(m_iL_i^2)` and :meth:`jacobians`."""
        return self._gram(m_l2, [m * f for m, f in zip(m_l2, jac.f, strict=True)], jac.j, jac.j)

    def coriolis(
        self, m_l2: Sequence[float], jac: Jacobians, qd: Sequence[float]
    ) -> list[list[float]]:
        """:math:`C(q, \\dot q)` (Nms/rad), the Christoffel factorisation."""
        own = [0.5 * m * fp * v for m, fp, v in zip(m_l2, jac.fp, qd, strict=True)]
        return self._gram(m_l2, own, jac.j, jac.jd)

    def _gram(
        self,
        m_l2: Sequence[float],
        own: Sequence[float],
        left: Sequence[Sequence[Vec2]],
        right: Sequence[Sequence[Vec2]],
    ) -> list[list[float]]:
        """:math:`\\sum_i \\Theta_{m,i}\\,\\hat J_i^\\top B_i` (``left`` = Ĵ, ``right`` = B: Ĵ for
        M, its rate for C), mass i's own (i, i) term replaced by ``own[i]`` (the exact
        single-segment value)."""
        n = self.n
        out = [[0.0] * n for _ in range(n)]
        for i in range(n):
            out[i][i] = own[i]
        for i, (row, other) in enumerate(zip(left, right, strict=True)):
            for k in range(i + 1):  # mass i couples every pair (k, col) with k, col ≤ i
                for col in range(i + 1):
                    if k == i and col == i:
                        continue
                    out[k][col] += m_l2[i] * (row[k][0] * other[col][0] + row[k][1] * other[col][1])
        return out

    def gravity_torque(self, m_l2: Sequence[float], jac: Jacobians) -> list[float]:
        """:math:`G(q)` (Nm): the gradient of the masses' potential energy."""
        n = self.n
        out = [0.0] * n
        gx, gy = self.gravity
        if gx == 0.0 and gy == 0.0:
            return out
        for i, row in enumerate(jac.j):
            w = m_l2[i] / self.lengths_m[i]
            for k in range(i + 1):
                out[k] -= w * (row[k][0] * gx + row[k][1] * gy)
        return out

    def gravity_regressor(self, q: Sequence[float]) -> list[list[float]]:
        r""":math:`\Gamma(q)` (dimensionless, n × n) with :math:`G(q) = \Gamma(q)\,\beta`,
        linear in the gravity parameters :math:`\beta_i = m_i\,|g|\,L_i` (Nm):

        .. math::  \Gamma_{ki}(q) = -\hat J_{ik}(q)\cdot\hat g \quad (k \le i), \qquad
            \Gamma_{ki} = 0 \ (k > i)

        (:math:`\hat g = g/|g|`, from :math:`G = -\sum_i m_iL_i\,\hat J_i^\top g`). Only the
        segments' length ratios enter. One segment hanging: :math:`\Gamma = -c_x'(q)
        = q/12 - q^3/180 + \dots`, so its own weight stiffens it by :math:`\beta/12` near
        straight. All zeros on a table."""
        n = self.n
        out = [[0.0] * n for _ in range(n)]
        gx, gy = self.gravity
        g = math.hypot(gx, gy)
        if g == 0.0:
            return out
        ux, uy = gx / g, gy / g
        for i, row in enumerate(self.jacobians(q, [0.0] * n).j):
            for k in range(i + 1):
                out[k][i] = -(row[k][0] * ux + row[k][1] * uy)
        return out

    def mass_regressor(
        self,
        q: Sequence[float],
        qd: Sequence[float],
        qd_r: Sequence[float],
        qdd_r: Sequence[float],
    ) -> list[list[float]]:
        r"""The columns of :math:`Y` that multiply :math:`m_iL_i^2`: ``w[k][i]`` (row k, mass
        i), so that :math:`\sum_i w_{ki}\,m_iL_i^2 = (M\ddot q_r + C\dot q_r + G)_k`."""
        n = self.n
        jac = self.jacobians(q, qd)
        w = [[0.0] * n for _ in range(n)]
        for i in range(n):  # the single-segment f(q)q̈_r + ½f′(q)q̇q̇_r
            w[i][i] = jac.f[i] * qdd_r[i] + 0.5 * jac.fp[i] * qd[i] * qd_r[i]
        gx, gy = self.gravity
        for i, (row, row_d) in enumerate(zip(jac.j, jac.jd, strict=True)):
            L = self.lengths_m[i]
            ax, ay = -gx / L, -gy / L  # â_i without its self part, minus g/L_i
            for col in range(i):
                ax += row[col][0] * qdd_r[col] + row_d[col][0] * qd_r[col]
                ay += row[col][1] * qdd_r[col] + row_d[col][1] * qd_r[col]
            own = row[i]
            w[i][i] += own[0] * ax + own[1] * ay
            # Rows k < i see the whole â_i, its self part included.
            ax += own[0] * qdd_r[i] + row_d[i][0] * qd_r[i]
            ay += own[1] * qdd_r[i] + row_d[i][1] * qd_r[i]
            for k in range(i):
                w[k][i] = row[k][0] * ax + row[k][1] * ay
        return w

    def energy(
        self,
        m_l2: Sequence[float],
        stiffness: Sequence[float],
        q: Sequence[float],
        qd: Sequence[float],
    ) -> float:
        """Kinetic + elastic + gravitational energy (J), zero gravitational energy at the
        base."""
        jac = self.jacobians(q, qd)
        m = self.mass_matrix(m_l2, jac)
        n = self.n
        kinetic = 0.5 * sum(qd[a] * m[a][b] * qd[b] for a in range(n) for b in range(n))
        elastic = 0.5 * sum(k * x * x for k, x in zip(stiffness, q, strict=True))
        gx, gy = self.gravity
        grav = -sum(
            m_l2[i] / self.lengths_m[i] ** 2 * (p[0] * gx + p[1] * gy)
            for i, p in enumerate(self._walk(q)[1])
        )
        return kinetic + elastic + grav

    def step(
        self,
        q: Sequence[float],
        qd: Sequence[float],
        tau: Sequence[float],
        dt: float,
        m_l2: Sequence[float],
        stiffness: Sequence[float],
        damping: Sequence[float],
        friction: Sequence[float],
    ) -> tuple[list[float], list[float]]:
        r"""Advance :math:`(q, \dot q)` by one linearly implicit Euler step of ``dt`` seconds.

        With :math:`M_n, C_n, G_n` at the current state, the step solves

        .. math::

            (M_n + \Delta t\,(D + C_n) + \Delta t^2 K)\,\dot q_{n+1}
                = M_n \dot q_n + \Delta t\,(\tau - K q_n - G_n) - \Delta t\,\tau_f,
            \qquad q_{n+1} = q_n + \Delta t\,\dot q_{n+1}

        where each segment's friction :math:`\tau_{f,i} \in [-F_i, F_i]` holds it still if the
        rest of its row cannot overcome :math:`\Delta t F_i`, else is :math:`\pm F_i`
        (sticking exactly, no regularisation). Damping, stiffness and Coriolis act at the new
        velocity: unconditionally stable for the stiff :math:`D/M`. The set-valued problem
        is solved by projected Gauss–Seidel (one pass is exact for n = 1: the
        single-segment step).

        Units: rad, rad/s, Nm, s; ``m_l2`` kg·m², ``stiffness`` Nm/rad, ``damping`` Nms/rad,
        ``friction`` Nm (≥ 0), all per segment.
        """
        n = self.n
        if not self.coupled:  # one segment on a table: the same arithmetic without the lists
            x, v0, ml2 = q[0], qd[0], m_l2[0]
            m0 = ml2 * inertia_shape(x)
            c0 = 0.5 * ml2 * inertia_shape_derivative(x) * v0
            a0 = m0 + dt * (damping[0] + c0) + dt * dt * stiffness[0]
            rhs = m0 * v0 + dt * (tau[0] - stiffness[0] * x)
            limit = dt * friction[0]
            v1 = 0.0 if abs(rhs) <= limit else (rhs - math.copysign(limit, rhs)) / a0
            return [x + dt * v1], [v1]
        jac = self.jacobians(q, qd)
        m = self.mass_matrix(m_l2, jac)
        c = self.coriolis(m_l2, jac, qd)
        g = self.gravity_torque(m_l2, jac)
        a = [[dt * c[r][s] + m[r][s] for s in range(n)] for r in range(n)]
        b = [0.0] * n
        for r in range(n):
            a[r][r] = m[r][r] + dt * (damping[r] + c[r][r]) + dt * dt * stiffness[r]
            mv = m[r][r] * qd[r]
            for s in range(n):
                if s != r:
                    mv += m[r][s] * qd[s]
            b[r] = mv + dt * (tau[r] - stiffness[r] * q[r] - g[r])
        v = list(qd)
        for _ in range(1 if n == 1 else 200):
            change = 0.0
            for r in range(n):
                rhs = b[r]
                for s in range(n):
                    if s != r:
                        rhs -= a[r][s] * v[s]
                limit = dt * friction[r]
                new = 0.0 if abs(rhs) <= limit else (rhs - math.copysign(limit, rhs)) / a[r][r]
                change = max(change, abs(new - v[r]))
                v[r] = new
            if change <= 1e-14 * (1.0 + max(abs(x) for x in v)):
                break
        return [q[r] + dt * v[r] for r in range(n)], v

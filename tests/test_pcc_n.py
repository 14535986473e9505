"""The n-segment PCC model and its regressor (sim/chain.py, control/pcc.py): identities that
hold for any state, checked at random states, and one segment on a table against the
single-segment model written out from sources §3."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from skinlearn.control import pcc
from skinlearn.control.adaptive import Reference, SlotineLi
from skinlearn.sim import segment
from skinlearn.sim.chain import Chain, arc_functions, gravity_in_base

MOUNTS = {
    "table": (0.0, 0.0),
    "hanging": gravity_in_base("hanging"),
    "tilt": gravity_in_base("tilt", 2.3),
}
LENGTHS = (0.124, 0.105, 0.09)
M_L2 = (0.13 * 0.124**2, 0.10 * 0.105**2, 0.07 * 0.09**2)


def _chain(n: int, mount: str) -> Chain:
    return Chain(LENGTHS[:n], MOUNTS[mount])


def _theta(n: int) -> tuple[float, ...]:
    return tuple(x for i in range(n) for x in (M_L2[i], 1.05 - 0.2 * i, 0.21 - 0.05 * i))


def _state(rng: np.random.Generator, n: int) -> tuple[list[float], ...]:
    # Curvatures from near straight (the series branch) to strongly bent (closed forms).
    q = list(rng.choice([1e-3, 0.3, 1.0, 2.0], n) * rng.uniform(-1, 1, n))
    return (q, *(list(rng.uniform(-3, 3, n)) for _ in range(3)))


def test_arc_functions_match_sympy_on_both_branches() -> None:
    """t, c and their first two derivatives against sympy's exact derivatives (40 digits),
    below and above the series switch."""
    x = sp.symbols("x")
    exprs = (sp.sin(x) / x, (1 - sp.cos(x)) / x, (1 - sp.cos(x)) / x**2, (x - sp.sin(x)) / x**2)
    for q in (1e-4, 0.07, 0.3, 0.4999, 0.5, 0.9, 2.5, -1.7):
        got = arc_functions(q)
        for d in range(3):
            for comp, e in enumerate(exprs):
                want = float(sp.diff(e, x, d).subs(x, sp.Rational(repr(q))).evalf(40))
                pair = got[d] if comp < 2 else got[3 + d]
                assert pair[comp % 2] == pytest.approx(want, rel=1e-11, abs=1e-14), (q, d, comp)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("mount", ["table", "hanging", "tilt"])
def test_regressor_identity(n: int, mount: str) -> None:
    """Y·Θ = M q̈_r + (C + D) q̇_r + K q + G at random states, with M, C, G evaluated apart."""
    chain, theta = _chain(n, mount), _theta(n)
    _, k, d = pcc.split(theta)
    rng = np.random.default_rng(n)
    for _ in range(40):
        q, qd, qd_r, qdd_r = _state(rng, n)
        y = np.array(pcc.regressor(chain, q, qd, qd_r, qdd_r))
        assert y.shape == (n, 3 * n)
        m = np.array(pcc.mass_matrix(chain, theta, q))
        c = np.array(pcc.coriolis(chain, theta, q, qd))
        g = np.array(pcc.gravity(chain, theta, q))
        want = m @ qdd_r + c @ qd_r + np.diag(d) @ qd_r + np.diag(k) @ q + g
        scale = np.abs(m).max() * 10 + np.abs(g).max() + 1.0
        assert y @ np.array(theta) == pytest.approx(want, abs=1e-13 * scale)
        # Linear in Θ: doubling Θ doubles the torque.
        assert pcc.dot(tuple(map(tuple, y)), [2 * t for t in theta]) == pytest.approx(2 * want)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_mass_matrix_is_symmetric_positive_and_mdot_minus_2c_is_skew(n: int) -> None:
    """M = Mᵀ ≻ 0; Ṁ − 2C skew-symmetric, Ṁ by central differences along q̇."""
    chain, theta = _chain(n, "hanging"), _theta(n)
    rng = np.random.default_rng(10 + n)
    h = 1e-4
    for _ in range(20):
        q, qd, _, _ = _state(rng, n)
        m = np.array(pcc.mass_matrix(chain, theta, q))
        assert np.allclose(m, m.T, rtol=0, atol=1e-18)
        assert np.linalg.eigvalsh(m).min() > 0
        qp = [a + h * b for a, b in zip(q, qd, strict=True)]
        qm = [a - h * b for a, b in zip(q, qd, strict=True)]
        m_dot = (
            np.array(pcc.mass_matrix(chain, theta, qp))
            - np.array(pcc.mass_matrix(chain, theta, qm))
        ) / (2 * h)
        skew = m_dot - 2 * np.array(pcc.coriolis(chain, theta, q, qd))
        # central differences: O(h²), and f's closed form (~1e-11 relative near the switch) / h
        tol = 1e-6 * np.abs(m_dot).max() + 1e-11 * np.abs(m).max() / h
        assert np.abs(skew + skew.T).max() <= tol
        # and not trivially: C is not ½Ṁ for n > 1
        assert n == 1 or np.abs(skew).max() > 1e-3 * np.abs(m_dot).max()


def test_gravity_is_the_gradient_of_the_potential() -> None:
    chain, theta = _chain(3, "tilt"), _theta(3)
    m_l2 = pcc.split(theta)[0]
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(10):
        q = list(rng.uniform(-1.5, 1.5, 3))

        def u(x: list[float]) -> float:
            return chain.energy(m_l2, [0.0] * 3, x, [0.0] * 3)

        grad = [
            (u([*q[:i], q[i] + h, *q[i + 1 :]]) - u([*q[:i], q[i] - h, *q[i + 1 :]])) / (2 * h)
            for i in range(3)
        ]
        assert pcc.gravity(chain, theta, q) == pytest.approx(grad, rel=1e-6, abs=1e-10)


def test_hanging_segment_under_its_own_weight() -> None:
    """A closed form: one hanging segment held bent at q by its stiffness alone; gravity pulls
    its centre of mass c(q)·L toward straight down, G = −m·g·L·c′ₓ(q) (base tangent along g)."""
    chain = Chain((0.124,), gravity_in_base("hanging"))
    m, L = 0.13, 0.124
    for q in (0.2, 0.8, -1.1):
        cpx = (q * math.sin(q) + 2 * math.cos(q) - 2) / q**3
        assert pcc.gravity(chain, (m * L * L, 1.0, 0.2), [q])[0] == pytest.approx(
            -m * 9.80665 * L * cpx, rel=1e-12
        )


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("mount", ["table", "hanging", "tilt"])
def test_gravity_is_linear_in_m_g_l(n: int, mount: str) -> None:
    """G(q) = Γ(q)·β with β_i = m_i·|g|·L_i (the calibration's gravity parameters), at random
    states; Γ is upper triangular (a segment's weight loads it and the ones below it)."""
    chain, theta = _chain(n, mount), _theta(n)
    m_l2 = pcc.split(theta)[0]
    g = math.hypot(*chain.gravity)
    beta = [m / L * g for m, L in zip(m_l2, LENGTHS, strict=False)]
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = _state(rng, n)[0]
        gam = np.array(chain.gravity_regressor(q))
        assert np.allclose(np.tril(gam, -1), 0.0)
        assert gam @ beta == pytest.approx(pcc.gravity(chain, theta, q), rel=1e-12, abs=1e-15)


def test_hanging_gravity_regressor_closed_form() -> None:
    """One hanging segment: Γ = −c′ₓ(q) = q/12 − q³/180 + …, its weight a stiffness β/12."""
    chain = Chain((0.2,), gravity_in_base("hanging"))
    for q in (1e-3, 0.05, 0.7, -1.3):
        (gam,) = chain.gravity_regressor([q])
        if abs(q) < 0.1:  # the closed form cancels here; its series
            assert gam[0] == pytest.approx(q / 12 - q**3 / 180, rel=1e-5)
        else:
            cpx = (q * math.sin(q) + 2 * math.cos(q) - 2) / q**3
            assert gam[0] == pytest.approx(-cpx, rel=1e-9)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("mount", ["table", "tilt"])
def test_energy_is_conserved_without_damping_or_torque(n: int, mount: str) -> None:
    """With D = 0 and τ = 0, M q̈ = −C q̇ − K q − G conserves kinetic + elastic + gravitational
    energy (a wrong C or G would not)."""
    chain = _chain(n, mount)
    m_l2 = [100 * x for x in M_L2[:n]]  # heavier: the same identity, a less stiff ODE
    k = [1.05, 0.6, 0.4][:n]

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        q, qd = list(x[:n]), list(x[n:])
        jac = chain.jacobians(q, qd)
        m = np.array(chain.mass_matrix(m_l2, jac))
        c = np.array(chain.coriolis(m_l2, jac, qd))
        g = np.array(chain.gravity_torque(m_l2, jac))
        qdd = np.linalg.solve(m, -c @ qd - np.array(k) * q - g)
        return np.concatenate([qd, qdd])

    x0 = np.array([0.6, -0.4, 0.9][:n] + [1.0, -2.0, 0.5][:n])
    e0 = chain.energy(m_l2, k, list(x0[:n]), list(x0[n:]))
    sol = solve_ivp(rhs, (0, 0.2), x0, method="DOP853", rtol=1e-11, atol=1e-13)
    assert sol.success
    energies = [chain.energy(m_l2, k, list(x[:n]), list(x[n:])) for x in sol.y.T]
    assert max(abs(e - e0) for e in energies) < 1e-8 * abs(e0)
    assert np.ptp(sol.y[0]) > 0.1  # it did move


def _today_step(q, qd, tau, dt, m_l2, stiffness, damping, friction):  # type: ignore[no-untyped-def]
    """The single-segment implicit step as it was before n segments (sources §3)."""
    m = m_l2 * segment.inertia_shape(q)
    c = 0.5 * m_l2 * segment.inertia_shape_derivative(q) * qd
    a = m + dt * (damping + c) + dt * dt * stiffness
    b = m * qd + dt * (tau - stiffness * q)
    limit = dt * friction
    qd_next = 0.0 if abs(b) <= limit else (b - math.copysign(limit, b)) / a
    return q + dt * qd_next, qd_next


def test_one_segment_on_a_table_is_todays_model_exactly() -> None:
    """Bit for bit: the regressor, the law's torque and update, and 2000 twin steps with
    friction, against the single-segment formulas."""
    chain = Chain((0.124,))
    m_l2, k, d, fr = 0.13 * 0.124**2, 1.05, 0.21, 0.004
    rng = np.random.default_rng(0)
    for _ in range(200):
        q, qd, qd_r, qdd_r = (float(x) for x in rng.uniform(-2, 2, 4))
        y = pcc.regressor(chain, [q], [qd], [qd_r], [qdd_r])
        want = (
            segment.inertia_shape(q) * qdd_r + 0.5 * segment.inertia_shape_derivative(q) * qd * qd_r
        )
        assert y == ((want, q, qd_r),)
    law = SlotineLi(chain=chain, sigma=0.05, theta_anchor=(0.002, 1.0, 0.2))
    st = law.initial_state((0.6, 0.1, 0.1))
    tau, st1 = law.step(st, [0.4], [0.1], Reference((0.3,), (0.2,), (-0.1,)), 1 / 85)
    q_err, qd_err = 0.4 - 0.3, 0.1 - 0.2
    qd_r, qdd_r, s = 0.2 - 3.2 * q_err, -0.1 - 3.2 * qd_err, qd_err + 3.2 * q_err
    y0 = (
        segment.inertia_shape(0.4) * qdd_r
        + 0.5 * segment.inertia_shape_derivative(0.4) * 0.1 * qd_r
    )
    assert tau == (y0 * 0.6 + 0.4 * 0.1 + qd_r * 0.1 - 0.8 * s,)
    assert st1.theta[1] == 0.1 - (1 / 85) * 1.2 * (0.4 * s + 0.05 * (0.1 - 1.0))
    # The twin's step.
    q1, qd1 = [0.0], [0.0]
    q0, qd0, peak = 0.0, 0.0, 0.0
    for i in range(2000):
        tau_i = 0.8 * math.sin(i * 0.01)
        q1, qd1 = chain.step(q1, qd1, [tau_i], 1e-3, [m_l2], [k], [d], [fr])
        q0, qd0 = _today_step(q0, qd0, tau_i, 1e-3, m_l2, k, d, fr)
        assert (q1[0], qd1[0]) == (q0, qd0)
        peak = max(peak, abs(q0))
    assert peak > 0.3


def test_two_segments_settle_where_statics_say() -> None:
    """The twin's step with friction off: constant torques settle at K q + G(q) = τ (a
    fixed point found by Newton on the model's own G), hanging."""
    chain = Chain(LENGTHS[:2], gravity_in_base("hanging"))
    m_l2, k, d = [M_L2[0], M_L2[1]], [1.05, 0.85], [0.21, 0.16]
    tau = [0.3, -0.2]
    q, qd = [0.0, 0.0], [0.0, 0.0]
    for _ in range(6000):
        q, qd = chain.step(q, qd, tau, 1e-3, m_l2, k, d, [0.0, 0.0])
    theta = (m_l2[0], k[0], d[0], m_l2[1], k[1], d[1])
    resid = np.array(k) * q + np.array(pcc.gravity(chain, theta, q)) - tau
    assert np.abs(resid).max() < 1e-6
    assert q[0] > 0.1 and q[1] < -0.1


def test_friction_holds_a_segment_that_cannot_overcome_it() -> None:
    """Two segments on a table, friction larger than the torques: nothing moves; friction
    off on segment 2: only the interaction moves both."""
    chain = Chain(LENGTHS[:2])
    args = ([M_L2[0], M_L2[1]], [1.0, 1.0], [0.2, 0.2])
    q, qd = [0.0, 0.0], [0.0, 0.0]
    for _ in range(200):
        q, qd = chain.step(q, qd, [0.003, -0.002], 1e-3, *args, [0.004, 0.004])
    assert q == [0.0, 0.0] and qd == [0.0, 0.0]
    for _ in range(200):
        q, qd = chain.step(q, qd, [0.0, 0.02], 1e-3, *args, [0.004, 0.0])
    assert q[1] > 0.005

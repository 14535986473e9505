"""The PCC regressor, the Slotine–Li law and its robustifications, and the q̇ filter:
closed-form checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from skinlearn.control import pcc
from skinlearn.control.adaptive import AdaptiveState, Reference, SlotineLi
from skinlearn.control.config import ControllerConfig
from skinlearn.control.filters import FilteredDerivative
from skinlearn.control.trajectory import PRESETS
from skinlearn.rig.sim import SimRig
from skinlearn.sim import segment
from skinlearn.sim.chain import Chain
from skinlearn.sim.config import SegmentConfig, TwinConfig

SEG = SegmentConfig()
TRUE_THETA = (SEG.mass_kg * SEG.length_m**2, SEG.stiffness_nm_per_rad, SEG.damping_nms_per_rad)

finite = st.floats(-3.0, 3.0, allow_nan=False)
ONE = Chain((SEG.length_m,))  # one segment on a table


def R(q: float, qd: float, qdd: float) -> Reference:
    """One segment's reference."""
    return Reference((q,), (qd,), (qdd,))


# -- the regressor -------------------------------------------------------------------------
@given(q=st.floats(-2.5, 2.5), qd=finite, qd_r=finite, qdd_r=st.floats(-50, 50))
def test_regressor_identity(q: float, qd: float, qd_r: float, qdd_r: float) -> None:
    """Y·Θ = M q̈_r + (C + D) q̇_r + K q with the segment's M = mL²f(q), C = ½mL²f′(q)q̇."""
    m_l2, k, d = TRUE_THETA
    m = m_l2 * segment.inertia_shape(q)
    c = 0.5 * m_l2 * segment.inertia_shape_derivative(q) * qd
    y = pcc.regressor(ONE, [q], [qd], [qd_r], [qdd_r])
    assert pcc.dot(y, TRUE_THETA)[0] == pytest.approx(
        m * qdd_r + (c + d) * qd_r + k * q, rel=1e-12, abs=1e-15
    )
    assert pcc.mass_matrix(ONE, TRUE_THETA, [q])[0][0] == pytest.approx(m, rel=1e-15)
    assert pcc.coriolis(ONE, TRUE_THETA, [q], [qd])[0][0] == pytest.approx(c, rel=1e-15, abs=1e-18)


@pytest.mark.parametrize("q", [-1.2, -0.3, 0.0, 0.05, 0.7, 1.1])
def test_regressor_matches_closed_forms_of_facts(q: float) -> None:
    """Y[0] with q̇ = 0 is f(q)q̈_r, f from sources §3: the closed form, or below |q| = 0.2
    (where the closed form cancels) the series 1/36 − q²/720 + q⁴/33600."""
    if abs(q) < 0.2:
        f = 1 / 36 - q**2 / 720 + q**4 / 33600
    else:
        c, s = math.cos(q), math.sin(q)
        f = 2 * (q * q * c + q * q - 4 * q * s - 4 * c + 4) / q**6
    (y,) = pcc.regressor(ONE, [q], [0.0], [0.0], [1.0])
    assert y[0] == pytest.approx(f, rel=1e-8)
    assert y[1:] == (q, 0.0)


def test_inverse_dynamics_drives_the_segment() -> None:
    """The torque Y(q, q̇, q̇, a)Θ makes the twin's own implicit step accelerate at a."""
    for q, qd, a in [(0.3, 0.5, 2.0), (-0.8, -1.0, -4.0), (0.0, 0.0, 1.0), (1.2, 0.2, -0.5)]:
        tau = pcc.inverse_dynamics(ONE, TRUE_THETA, [q], [qd], [a])
        dt = 1e-7
        _, (qd1,) = ONE.step([q], [qd], tau, dt, *([x] for x in TRUE_THETA), [0.0])
        assert (qd1 - qd) / dt == pytest.approx(a, rel=2e-3, abs=2e-3)


def test_m_dot_minus_two_c_vanishes() -> None:
    """Ṁ − 2C = 0 (skew symmetry), Ṁ by central differences along q̇."""
    for q, qd in [(0.2, 1.0), (-0.9, 0.4), (1.4, -2.0)]:
        h = 1e-6
        m_dot = (
            pcc.mass_matrix(ONE, TRUE_THETA, [q + h * qd])[0][0]
            - pcc.mass_matrix(ONE, TRUE_THETA, [q - h * qd])[0][0]
        ) / (2 * h)
        c = pcc.coriolis(ONE, TRUE_THETA, [q], [qd])[0][0]
        assert m_dot - 2 * c == pytest.approx(0.0, abs=1e-12)


# -- the law ---------------------------------------------------------------------------------
def test_sign_convention_and_terms() -> None:
    law = SlotineLi(lam=3.2, kd=0.8, gamma=(0.0, 0.0, 0.0))
    st0 = law.initial_state(TRUE_THETA)
    ref = R(0.5, 0.2, -0.1)
    (tau,), s1 = law.step(st0, [0.4], [0.1], ref, 0.01)
    assert s1.q_err == pytest.approx((-0.1,))
    assert s1.qd_r == pytest.approx((0.2 - 3.2 * -0.1,))
    assert s1.qdd_r == pytest.approx((-0.1 - 3.2 * (0.1 - 0.2),))
    assert s1.s == pytest.approx(((0.1 - 0.2) + 3.2 * -0.1,))  # s = dq̃/dt + λ q̃
    y = pcc.regressor(ONE, [0.4], [0.1], s1.qd_r, s1.qdd_r)
    assert tau == pytest.approx(pcc.dot(y, TRUE_THETA)[0] - 0.8 * s1.s[0])
    assert s1.theta == TRUE_THETA and not s1.adapting


def _closed_loop(
    law: SlotineLi, theta_hat: tuple[float, float, float], t_end: float, q0: float, qd0: float, ref
) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """The exact continuous-time plant (no friction) under the law, Γ = 0, stiff solver."""
    state = law.initial_state(theta_hat)

    def rhs(t: float, x: np.ndarray) -> list[float]:
        q, qd = float(x[0]), float(x[1])
        (tau,), _ = law.step(state, [q], [qd], ref(t), 0.0)
        m = pcc.mass_matrix(ONE, TRUE_THETA, [q])[0][0]
        c = pcc.coriolis(ONE, TRUE_THETA, [q], [qd])[0][0]
        return [qd, (tau - (c + TRUE_THETA[2]) * qd - TRUE_THETA[1] * q) / m]

    sol = solve_ivp(
        rhs, (0.0, t_end), [q0, qd0], method="Radau", rtol=1e-10, atol=1e-12, dense_output=True
    )
    t = np.linspace(0, t_end, 51)
    return t, sol.sol(t)


def test_on_s_zero_error_decays_as_exp_minus_lambda_t() -> None:
    """With Θ̂ = Θ and s(0) = 0, s stays 0 and q̃(t) = q̃(0)·e^{−λt} (the paper's minus sign
    would make it grow as e^{+λt})."""
    lam = 3.2
    law = SlotineLi(lam=lam, kd=0.8, gamma=(0.0, 0.0, 0.0))

    def ref(t: float) -> Reference:
        return R(0.3 * math.sin(t), 0.3 * math.cos(t), -0.3 * math.sin(t))

    e0 = 0.2
    t, x = _closed_loop(law, TRUE_THETA, 2.0, ref(0).q[0] + e0, ref(0).qd[0] - lam * e0, ref)
    q_err = x[0] - 0.3 * np.sin(t)
    np.testing.assert_allclose(q_err, e0 * np.exp(-lam * t), atol=1e-6)


def test_dq_starting_off_s_zero_converges_to_it() -> None:
    """Off s = 0, s decays with (K_D + D)/M, fast; then q̃ follows e^{−λt}."""
    law = SlotineLi(lam=3.2, kd=0.8, gamma=(0.0, 0.0, 0.0))
    _, x = _closed_loop(law, TRUE_THETA, 2.0, 0.1, 0.0, lambda t: R(0.0, 0.0, 0.0))
    assert abs(x[0][-1]) < 0.1 * math.exp(-3.2 * 2.0) * 1.5
    assert abs(x[0][-1]) > 0.1 * math.exp(-3.2 * 2.0) * 0.5


@pytest.mark.parametrize("gamma", [(0.0, 0.0, 0.0), (1.2, 1.2, 1.2)])
def test_tracks_the_twin_with_direct_torque(gamma: tuple[float, float, float]) -> None:
    """True Θ, no noise, no friction, torque straight into the twin's segment (no pneumatics):
    uni-high at 85 Hz is tracked to a few hundredths of a degree, adapting or not.

    q̇ comes the controller's way (default filter on q − q_d, plus q̇_d). The twin's measured
    rate would not do: the inertia's time constant M/(D + K_D) ≈ 50 µs is far below a tick, so
    the segment is quasi-static between ticks (q̇ ≈ (τ − Kq)/D) and sampled feedback −K_D q̇
    multiplies the rate by −K_D/D = −4 each tick: divergence at any practical rate."""
    cfg = ControllerConfig()
    rig = SimRig(TwinConfig(segment=SegmentConfig(friction_nm=0.0)))
    law = SlotineLi(lam=3.2, kd=0.8, gamma=gamma)
    state = law.initial_state(TRUE_THETA)
    rate = 85.0
    filt = FilteredDerivative(cfg.qdot_cutoff_hz, 1 / rate, cfg.qdot_filter_order)
    traj = PRESETS["uni-high"]
    errors = []
    with rig:
        for k in range(round(30 * rate)):
            rig.wait_until(round(k * 1e9 / rate))
            q = float(rig.ground_truth()["curvature_rad"])  # type: ignore[arg-type]
            ref = traj.at(k / rate)
            if k == 0:
                filt.reset(q - ref.q[0])
            qd = ref.qd[0] + filt.update(q - ref.q[0])
            (tau,), state = law.step(state, [q], [qd], ref, 1 / rate)
            rig.twin.set_torque(tau)
            errors.append(q - ref.q[0])
    err = np.degrees(np.asarray(errors[round(5 * rate) :]))  # after the start transient
    assert np.sqrt(np.mean(err**2)) < 0.04
    assert np.abs(err).max() < 0.07
    assert max(abs(a - b) / b for a, b in zip(state.theta[1:], TRUE_THETA[1:], strict=True)) < 0.05


# -- robustification -------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    seq=st.lists(
        st.tuples(
            st.floats(-1.5, 1.5),
            st.floats(-20, 20),
            st.floats(-1.5, 1.5),
            st.floats(-20, 20),
            st.floats(-500, 500),
        ),
        min_size=1,
        max_size=60,
    )
)
def test_projection_keeps_theta_in_bounds(seq: list[tuple[float, ...]]) -> None:
    cfg = ControllerConfig(gamma=(500.0, 500.0, 500.0), sigma=0.0)
    law = SlotineLi.from_config(cfg)
    state = law.initial_state(cfg.theta0)
    for q, qd, qr, qdr, qddr in seq:
        _, state = law.step(state, [q], [qd], R(qr, qdr, qddr), 0.05)
        for lo, x, hi in zip(cfg.theta_min, state.theta, cfg.theta_max, strict=True):
            assert lo <= x <= hi


def _noise_run(
    sigma: float,
    seconds: float,
    noise_rad: float = math.radians(1.0),
    rate: float = 85.0,
    seed: int = 1,
) -> np.ndarray:
    """The law fed a noisy estimate of a segment at rest on a constant reference: the
    adaptation sees nothing but noise. Returns D̂ over time."""
    rng = np.random.default_rng(seed)
    theta0 = (0.002, 1.0, 0.2)
    law = SlotineLi(lam=3.2, kd=0.8, gamma=(1.2, 1.2, 1.2), sigma=sigma, theta_anchor=theta0)
    state = law.initial_state(theta0)
    ref = R(0.3, 0.0, 0.0)
    out = []
    for _ in range(round(seconds * rate)):
        q = 0.3 + noise_rad * rng.standard_normal()
        qd = noise_rad * rate * rng.standard_normal() * 0.05
        _, state = law.step(state, [q], [qd], ref, 1 / rate)
        out.append(state.theta[2])
    return np.asarray(out)


def test_noise_drives_drift_and_sigma_modification_bounds_it() -> None:
    """Without σ, D̂ drifts at the closed-form rate Γλ²σ_n² (E[Y₃s] = −λ²σ_n² for white
    noise on q̃); with σ it settles at D₀ + λ²σ_n²/σ (plus the q̇-noise term)."""
    noise = math.radians(1.0)
    lam, gamma = 3.2, 1.2
    drift = _noise_run(0.0, 120.0, noise)
    rate = gamma * lam**2 * noise**2
    assert drift[-1] - 0.2 == pytest.approx(rate * 120.0, rel=0.15)
    bounded = _noise_run(0.05, 240.0, noise)
    tail = bounded[len(bounded) // 2 :]
    assert tail.mean() - 0.2 == pytest.approx(lam**2 * noise**2 / 0.05, rel=0.15)
    assert tail.max() - 0.2 < 2 * lam**2 * noise**2 / 0.05
    assert drift[-1] > 3 * tail.max() - 0.4  # unbounded vs settled


def test_dead_zone_freezes_adaptation_inside() -> None:
    law = SlotineLi(lam=3.2, kd=0.8, gamma=(1.2, 1.2, 1.2), dead_zone=0.05)
    st0 = law.initial_state((0.6, 0.1, 0.1))
    ref = R(0.3, 0.0, 0.0)
    # s = q̇ + λ q̃ = 0.0 + 3.2·0.01 = 0.032 < 0.05: frozen
    _, s1 = law.step(st0, [0.31], [0.0], ref, 0.1)
    assert s1.s[0] == pytest.approx(0.032) and s1.theta == st0.theta and not s1.adapting
    # s = 3.2·0.05 = 0.16: adapts with s − δ = 0.11
    _, s2 = law.step(st0, [0.35], [0.0], ref, 0.1)
    free = SlotineLi(lam=3.2, kd=0.8, gamma=(1.2, 1.2, 1.2))
    _, s3 = free.step(st0, [0.35], [0.0], ref, 0.1)
    step_dz = np.subtract(s2.theta, st0.theta)
    step_free = np.subtract(s3.theta, st0.theta)
    np.testing.assert_allclose(step_dz, step_free * (0.16 - 0.05) / 0.16, rtol=1e-9)
    assert s2.adapting


def test_freeze_when_saturated() -> None:
    law = SlotineLi(gamma=(1.2, 1.2, 1.2), freeze_when_saturated=True, tau_range=((-0.5, 0.5),))
    st0 = law.initial_state((0.6, 0.1, 0.1))
    (tau,), s1 = law.step(st0, [-0.5], [0.0], R(0.5, 0.0, 0.0), 0.1)  # far off: τ ≫ 0.5
    assert tau > 0.5 and s1.theta == st0.theta
    (tau,), s2 = law.step(st0, [0.45], [0.0], R(0.5, 0.0, 0.0), 0.1)
    assert -0.5 <= tau <= 0.5 and s2.theta != st0.theta


def test_paper_config_has_no_robustification() -> None:
    p = ControllerConfig.paper()
    assert (p.projection, p.sigma, p.dead_zone_rad_s, p.freeze_when_saturated) == (
        False,
        0.0,
        0.0,
        False,
    )
    assert (p.lambda_per_s, p.gamma, p.kd, p.theta0) == (3.2, (1.2,) * 3, 0.8, (0.6, 0.1, 0.1))
    law = SlotineLi.from_config(p)
    st0: AdaptiveState = law.initial_state(p.theta0)
    _, s1 = law.step(st0, [1.0], [0.0], R(-1.0, 0.0, 0.0), 10.0)
    assert s1.theta[1] < 0  # nothing keeps K̂ positive in the paper's law


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("curvature_limit_rad", math.pi),  # (0, π): a half turn is no limit
        ("curvature_limit_rad", 0.0),
        ("lambda_per_s", 0.0),
        ("kd", -0.1),
        ("kd", math.inf),
        ("qdot_cutoff_hz", math.nan),
        ("qdot_filter_order", 3),
        ("watchdog_ticks", 0),
        ("max_duty", 1.5),
        ("rate_hz", 0.5),
        ("warmup_interval_s", 0.0),
    ],
)
def test_controller_config_refuses_values_outside_their_declared_ranges(
    field: str, value: float
) -> None:
    with pytest.raises(ValueError, match=field):
        ControllerConfig(**{field: value})  # type: ignore[arg-type]


def test_controller_config_takes_values_inside_their_ranges() -> None:
    with pytest.raises(ValueError, match=r"in \(0, 3\.14159\) rad, got 3\.14159"):
        ControllerConfig(curvature_limit_rad=math.pi)  # the range says it is open at π
    c = ControllerConfig(curvature_limit_rad=3.1, kd=0.0, qdot_filter_order=1, rate_hz=60.0)
    assert (c.curvature_limit_rad, c.kd, c.qdot_filter_order, c.rate_hz) == (3.1, 0.0, 1, 60.0)


# -- the q̇ filter ---------------------------------------------------------------------------
@pytest.mark.parametrize("order", [1, 2])
def test_filtered_derivative_of_a_ramp_and_a_slow_sine(order: int) -> None:
    rate = 85.0
    f = FilteredDerivative(2.0, 1 / rate, order)
    out = [f.update(0.5 * k / rate) for k in range(400)]
    assert out[-1] == pytest.approx(0.5, rel=1e-9)  # a ramp's slope, exactly, once settled
    g = FilteredDerivative(2.0, 1 / rate, order)
    w = 0.5  # rad/s, far below the cutoff: gain ≈ 1, delay ≈ g.delay_s
    t = np.arange(3000) / rate
    y = np.array([g.update(math.sin(w * x)) for x in t])
    expect = w * np.cos(w * (t - g.delay_s))
    np.testing.assert_allclose(y[1500:], expect[1500:], atol=2e-3)


def test_filter_cutoff_attenuates_noise_and_checks_arguments() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal(20000) * 0.01
    raw = np.diff(x) * 85
    f = FilteredDerivative(0.5, 1 / 85, 2)
    y = np.array([f.update(v) for v in x])
    assert y[1000:].std() < raw.std() / 50
    with pytest.raises(ValueError, match="Nyquist"):
        FilteredDerivative(50.0, 1 / 85)
    with pytest.raises(ValueError):
        FilteredDerivative(1.0, 1 / 85, order=3)
    assert math.isnan(f.update(math.nan)) and math.isfinite(f.update(0.0))


def test_filter_shift_keeps_output_continuous() -> None:
    f = FilteredDerivative(0.5, 1 / 85, 2)
    g = FilteredDerivative(0.5, 1 / 85, 2)
    for k in range(200):
        x = 0.3 * math.sin(k / 85)
        a, b = f.update(x), g.update(x)
    f.shift(-0.4)
    for k in range(200, 260):
        x = 0.3 * math.sin(k / 85)
        a, b = f.update(x - 0.4), g.update(x)
        assert a == pytest.approx(b, abs=1e-12)

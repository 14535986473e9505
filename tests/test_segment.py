"""The PCC segment: closed forms vs series, statics, and the time constant of a torque step."""

import math

import numpy as np
import pytest

from skinlearn.sim import segment
from skinlearn.sim.chain import Chain
from skinlearn.sim.config import SegmentConfig, TwinConfig
from skinlearn.sim.twin import Twin


@pytest.mark.parametrize("q", [0.5 - 1e-12, 0.5, 0.5 + 1e-12, -0.5, 0.49, 0.51, -0.49])
def test_series_matches_closed_form_near_switch(q: float) -> None:
    assert abs(segment.inertia_shape(q) - segment.inertia_shape_closed(q)) < 1e-9 * (1 / 36)
    assert abs(
        segment.inertia_shape_derivative(q) - segment.inertia_shape_derivative_closed(q)
    ) < 1e-9 * abs(segment.inertia_shape_derivative_closed(q))


def test_series_limits() -> None:
    assert segment.inertia_shape(0.0) == pytest.approx(1 / 36, rel=1e-15)
    assert segment.inertia_shape_derivative(0.0) == 0.0
    # f' is the derivative of f (central differences on the switched function).
    for q in np.linspace(-2.0, 2.0, 41):
        h = 1e-5
        numeric = (segment.inertia_shape(q + h) - segment.inertia_shape(q - h)) / (2 * h)
        assert segment.inertia_shape_derivative(q) == pytest.approx(numeric, abs=1e-9)


def _torque_step(tau: float, seconds: float, cfg: SegmentConfig) -> tuple[np.ndarray, np.ndarray]:
    q, qd = 0.0, 0.0
    m_l2 = cfg.mass_kg * cfg.length_m**2
    n = int(seconds / cfg.step_s)
    qs = np.empty(n)
    chain = Chain((cfg.length_m,))
    for i in range(n):
        (q,), (qd,) = chain.step(
            [q],
            [qd],
            [tau],
            cfg.step_s,
            [m_l2],
            [cfg.stiffness_nm_per_rad],
            [cfg.damping_nms_per_rad],
            [cfg.friction_nm],
        )
        qs[i] = q
    return np.arange(1, n + 1) * cfg.step_s, qs


@pytest.mark.parametrize("tau", [0.2, 0.5, -0.4])
def test_constant_torque_settles_at_tau_over_k(tau: float) -> None:
    cfg = SegmentConfig(friction_nm=0.0)
    _, q = _torque_step(tau, 3.0, cfg)
    assert q[-1] == pytest.approx(tau / cfg.stiffness_nm_per_rad, rel=1e-6)


def test_friction_holds_within_its_band() -> None:
    cfg = SegmentConfig()
    _, q = _torque_step(0.5, 5.0, cfg)
    k, f = cfg.stiffness_nm_per_rad, cfg.friction_nm
    assert (0.5 - f) / k - 1e-9 <= q[-1] <= 0.5 / k
    # below the breakaway torque nothing moves at all
    _, q_small = _torque_step(0.9 * f, 1.0, cfg)
    assert np.all(q_small == 0.0)


@pytest.mark.parametrize("step_s", [0.001, 0.002])
def test_step_time_constant_is_d_over_k(step_s: float) -> None:
    cfg = SegmentConfig(friction_nm=0.0, step_s=step_s)
    t, q = _torque_step(0.5, 2.0, cfg)
    final = 0.5 / cfg.stiffness_nm_per_rad
    t63 = np.interp(1 - math.exp(-1), q / final, t)
    expected = cfg.damping_nms_per_rad / cfg.stiffness_nm_per_rad
    assert t63 == pytest.approx(expected, rel=0.05)
    assert t63 == pytest.approx(expected, rel=0.01)  # the integrator's own error is ~0.5 %


def test_implicit_step_is_stable_at_large_steps() -> None:
    """D/M ≈ 4000 1/s: explicit Euler diverges above 0.5 ms; this step does not at 20 ms."""
    cfg = SegmentConfig(friction_nm=0.0, step_s=0.02)
    _, q = _torque_step(1.0, 5.0, cfg)
    assert np.all(np.isfinite(q))
    assert q[-1] == pytest.approx(1.0 / cfg.stiffness_nm_per_rad, rel=1e-6)


def test_twin_torque_override_matches_segment() -> None:
    cfg = TwinConfig(segment=SegmentConfig(friction_nm=0.0))
    twin = Twin(cfg)
    twin.set_torque(0.3)
    twin.advance(3_000_000_000)
    assert twin.q == pytest.approx(0.3 / cfg.segment.stiffness_nm_per_rad, rel=1e-5)

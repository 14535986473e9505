"""Degree of curvature from two rigid-body poses, on exact synthetic poses."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from skinlearn.frames import MocapFrame, RigidBody
from skinlearn.kinematics import (
    curvature_from_poses,
    frame_segment_curvatures,
    pcc_tip_position,
    quat_from_axis_angle,
    quat_mul,
    quat_normalize,
    rotate,
)

unit = st.floats(-1, 1, allow_nan=False)


def _random_quat(rng: np.random.Generator) -> tuple[float, float, float, float]:
    v = rng.normal(size=4)
    return quat_normalize(tuple(v))  # type: ignore[arg-type]


@pytest.mark.parametrize("theta", np.linspace(-2.5, 2.5, 21))
def test_curvature_exact_for_tilted_offset_base(theta: float) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        base = _random_quat(rng)  # any mounting orientation of the base body
        normal_world = rotate(base, (0.0, 1.0, 0.0))
        tip = quat_mul(quat_from_axis_angle(normal_world, theta), base)
        assert curvature_from_poses(base, tip, (0.0, 1.0, 0.0)) == pytest.approx(theta, abs=1e-12)


def test_sign_follows_normal() -> None:
    base = quat_from_axis_angle((1, 2, 3), 0.7)
    tip = quat_mul(base, quat_from_axis_angle((0, 0, 1), 0.4))
    assert curvature_from_poses(base, tip, (0, 0, 1)) == pytest.approx(0.4)
    assert curvature_from_poses(base, tip, (0, 0, -1)) == pytest.approx(-0.4)


@given(st.floats(-2.0, 2.0), st.tuples(unit, unit, unit), st.floats(0.0, 0.01))
def test_insensitive_to_small_off_axis_rotation(theta: float, axis, angle: float) -> None:
    if math.hypot(*axis) < 1e-3:
        return
    base = quat_from_axis_angle((0.3, -0.2, 0.9), 1.1)
    tip = quat_mul(base, quat_from_axis_angle((0, 1, 0), theta))
    # perturb the tip about an axis orthogonal to the normal
    ax = (axis[0], 0.0, axis[2]) if math.hypot(axis[0], axis[2]) > 1e-3 else (1.0, 0.0, 0.0)
    noisy = quat_mul(tip, quat_from_axis_angle(ax, angle))
    assert abs(curvature_from_poses(base, noisy, (0, 1, 0)) - theta) <= angle**2 + 1e-12


def test_frame_segment_curvatures_bend_between_consecutive_rings() -> None:
    normal = (0.0, 0.0, 1.0)
    base = quat_from_axis_angle((1, 2, 3), 0.7)  # any mounting of the base ring
    mid = quat_mul(base, quat_from_axis_angle(normal, 0.3))  # segment 1 bends 0.3 rad
    tip = quat_mul(mid, quat_from_axis_angle(normal, -0.5))  # segment 2 bends −0.5 rad

    def frame(tip_valid: bool = True, names: tuple[str, ...] = ("r0", "r1", "r2")) -> MocapFrame:
        valid = (True, True, tip_valid)
        bodies = tuple(
            RigidBody(i, (0.0, 0.0, 0.0), q, v, name=n)
            for i, (q, v, n) in enumerate(zip((base, mid, tip), valid, names, strict=True))
        )
        return MocapFrame(1, 0.0, 0.0, bodies, 0)

    q = frame_segment_curvatures(frame(), ("r0", "r1", "r2"), normal)
    assert q == pytest.approx([0.3, -0.5], abs=1e-12)
    assert frame_segment_curvatures(frame(tip_valid=False), ("r0", "r1", "r2"), normal) is None
    missing = frame(names=("r0", "r1", "other"))
    assert frame_segment_curvatures(missing, ("r0", "r1", "r2"), normal) is None


def test_pcc_tip_position() -> None:
    length = 0.124
    assert pcc_tip_position(0.0, length) == (length, 0.0, 0.0)
    x, y, _ = pcc_tip_position(math.pi, length)
    assert x == pytest.approx(0.0, abs=1e-15)
    assert y == pytest.approx(2 * length / math.pi)
    # continuity across the series switch at 1e-4 rad
    a, b = pcc_tip_position(1e-4 - 1e-15, length), pcc_tip_position(1e-4 + 1e-15, length)
    assert a[0] == pytest.approx(b[0], abs=1e-15) and a[1] == pytest.approx(b[1], rel=1e-9)

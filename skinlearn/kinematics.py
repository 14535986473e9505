r"""Rotations, poses and the degree of curvature from two rigid-body poses.

Quaternions are ``(x, y, z, w)`` tuples (NatNet's order), unit length, Hamilton product.
Plain ``math`` on tuples: these run per mocap frame in real-time loops, where small numpy
arrays cost more than they save.

Degree of curvature (sources §7). For a constant-curvature segment the bending angle
:math:`\theta = \kappa\ell` equals the rotation of the tip frame relative to the base frame about
the bending-plane normal :math:`n`. With the relative rotation
:math:`r = q_{base}^{-1} q_{tip} = (\mathbf v, w)`, its twist about :math:`n` (the swing–twist
decomposition) is

.. math:: \theta = 2\,\mathrm{atan2}(\mathbf v \cdot n,\; w)

exact for a pure rotation about :math:`n`, and insensitive to first order to small rotations
about other axes (mocap noise). :math:`n` is expressed in the base body's frame; positive
:math:`\theta` is a right-handed rotation about it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from skinlearn.frames import MocapFrame, Quat, Vec3


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product :math:`a \\otimes b` (apply b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_conj(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], q[3])


def quat_from_axis_angle(axis: Vec3, angle_rad: float) -> Quat:
    """Rotation by ``angle_rad`` about ``axis`` (normalised here)."""
    n = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    s = math.sin(0.5 * angle_rad) / n
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle_rad))


def quat_from_rotvec(v: Vec3) -> Quat:
    """Rotation by the rotation vector ``v`` (axis × angle, rad)."""
    angle = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if angle < 1e-12:
        return (0.5 * v[0], 0.5 * v[1], 0.5 * v[2], 1.0)
    return quat_from_axis_angle(v, angle)


def quat_normalize(q: Quat) -> Quat:
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate vector ``v`` by unit quaternion ``q``: :math:`v' = q v q^{-1}`."""
    x, y, z, w = q
    # t = 2 q_vec × v ; v' = v + w t + q_vec × t
    tx = 2 * (y * v[2] - z * v[1])
    ty = 2 * (z * v[0] - x * v[2])
    tz = 2 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def twist_angle(q: Quat, axis: Vec3) -> float:
    """Signed rotation angle (rad, in (−π, π]) of ``q`` about unit ``axis`` (its twist)."""
    x, y, z, w = q
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return 2.0 * math.atan2(x * axis[0] + y * axis[1] + z * axis[2], w)


def curvature_from_poses(base: Quat, tip: Quat, normal_in_base: Vec3) -> float:
    """Degree of curvature θ (rad) from the base and tip rigid-body orientations.

    Args:
        base, tip: world orientations of the two rigid bodies, (qx, qy, qz, qw).
        normal_in_base: the bending-plane normal in the base body's frame, unit length.
    """
    return twist_angle(quat_mul(quat_conj(base), tip), normal_in_base)


def frame_curvature(
    frame: MocapFrame, base_body: str, tip_body: str, normal_in_base: Vec3, previous: float
) -> tuple[float, bool]:
    """(θ, valid) of one mocap frame: θ from the base and tip bodies' poses when both are
    tracked, else ``previous`` (the last valid value, NaN before the first) and False."""
    base, tip = frame.body(base_body), frame.body(tip_body)
    if base is None or tip is None or not (base.valid and tip.valid):
        return previous, False
    return curvature_from_poses(base.orientation, tip.orientation, normal_in_base), True


def frame_segment_curvatures(
    frame: MocapFrame, bodies: Sequence[str], normal_in_base: Vec3
) -> list[float] | None:
    """Each segment's curvature (rad) in one mocap frame, from the ring ``bodies`` (base →
    tip), or None unless every one of them is tracked in it."""
    rings = [frame.body(name) for name in bodies]
    if not all(b is not None and b.valid for b in rings):
        return None
    return segment_curvatures([b.orientation for b in rings if b is not None], normal_in_base)


def pcc_tip_position(q: float, length_m: float) -> Vec3:
    r"""Tip position of a constant-curvature arc in its base frame (x tangent, y bending).

    :math:`p(L) = \frac{L}{q}(\sin q,\ 1 - \cos q,\ 0)`, with the series
    :math:`L(1 - q^2/6,\ q/2 - q^3/24)` near :math:`q = 0`.
    """
    if abs(q) < 1e-4:
        return (length_m * (1 - q * q / 6), length_m * (q / 2 - q**3 / 24), 0.0)
    return (length_m * math.sin(q) / q, length_m * (1 - math.cos(q)) / q, 0.0)


def segment_curvatures(orientations: Sequence[Quat], normal_in_base: Vec3) -> list[float]:
    """The degree of curvature of each segment (rad) from the orientations of the rigid bodies
    on consecutive rings, base to tip: segment i bends between bodies i and i + 1.

    Every ring body was defined with the robot straight, so the plane normal is the same in
    each of their frames (``normal_in_base``)."""
    return [
        curvature_from_poses(orientations[i], orientations[i + 1], normal_in_base)
        for i in range(len(orientations) - 1)
    ]

r"""Motion capture of the robot's rings (base, ring 1, …, tip), as an OptiTrack system reports
them.

Geometry. The robot's base frame has x along the base tangent, y toward positive bending
and z the bending-plane normal. On a table its base frame sits in the mocap world (Motive's
y-up) at ``mount_position_m``, with the plane normal along world +y, turned by
``mount_yaw_rad`` about it and tilted by ``mount_tilt_rad``. Hanging or tilted, the plane is
vertical: the normal is horizontal, the base tangent turned by the tilt α from straight down
(world −y), then the whole turned by the yaw. The rigid bodies were defined in Motive while the
robot was straight, so all report the identity orientation at q = 0; the relative rotation of
consecutive rings is then a rotation by that segment's q about the plane normal, which in
every ring's body frame is :attr:`SimMocap.normal_in_base`. Ring positions and angles come
from :meth:`skinlearn.sim.chain.Chain.rings`.

Each frame: poses at mid-exposure with position noise (m) and a small random rotation
(rad, per axis); tracking losses as a renewal process (exponential gaps and durations) during
which a body keeps its last pose with tracking-valid false; Motive's latency (transmit −
mid-exposure) and the network delay to the host.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from skinlearn.frames import MocapFrame, Quat, RigidBody, Vec3
from skinlearn.kinematics import (
    quat_conj,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_mul,
    rotate,
)
from skinlearn.sim.chain import Chain
from skinlearn.sim.config import MocapConfig
from skinlearn.sim.noise import Stream


def mount_orientation(
    yaw_rad: float, tilt_rad: float, mounting: str = "table", base_tilt_rad: float = 0.0
) -> Quat:
    """World orientation of the robot's base frame. Table: plane normal → world +y, then yaw,
    then the table's tilt. Hanging / tilt: normal → world z, base tangent ``base_tilt_rad``
    from world −y (0 when hanging), then yaw about world y."""
    yaw = quat_from_axis_angle((0.0, 1.0, 0.0), yaw_rad)
    if mounting == "table":
        align = quat_from_axis_angle((1.0, 0.0, 0.0), -math.pi / 2)  # seg z → world y
        tilt = quat_from_axis_angle((1.0, 0.0, 0.0), tilt_rad)
        return quat_mul(tilt, quat_mul(yaw, align))
    alpha = base_tilt_rad if mounting == "tilt" else 0.0
    return quat_mul(yaw, quat_from_axis_angle((0.0, 0.0, 1.0), alpha - math.pi / 2))


def body_names(cfg: MocapConfig, segments: int) -> tuple[str, ...]:
    """The rigid bodies from base to tip: base, ring1 … ring{n-1}, tip."""
    rings = tuple(f"{cfg.ring_body}{i}" for i in range(1, segments))
    return (cfg.base_body, *rings, cfg.tip_body)


def body_ids(cfg: MocapConfig, segments: int) -> tuple[int, ...]:
    return (cfg.base_id, *(cfg.tip_id + i for i in range(1, segments)), cfg.tip_id)


class _Tracker:
    """Tracking state of one rigid body: when it is lost, and the pose it keeps meanwhile."""

    def __init__(self, cfg: MocapConfig, noise: Stream) -> None:
        self.cfg = cfg
        self.noise = noise
        self.lost_until_s = -1.0
        self.next_loss_s = noise.exponential(cfg.loss_interval_s)
        self.held: tuple[Vec3, Quat] | None = None

    def update(self, t_s: float, pose: tuple[Vec3, Quat]) -> tuple[Vec3, Quat, bool]:
        if t_s >= self.next_loss_s:
            self.lost_until_s = t_s + self.noise.exponential(self.cfg.loss_duration_s)
            self.next_loss_s = self.lost_until_s + self.noise.exponential(self.cfg.loss_interval_s)
        if t_s < self.lost_until_s and self.held is not None:
            return self.held[0], self.held[1], False
        self.held = pose
        return pose[0], pose[1], True


class SimMocap:
    """Produces :class:`MocapFrame` s of the rigid bodies on every ring (base … tip)."""

    def __init__(
        self,
        cfg: MocapConfig,
        chain: Chain,
        noise: Stream,
        start_frame: int,
        clock_offset_s: float,
        mounting: str = "table",
        tilt_rad: float = 0.0,
    ) -> None:
        self.clock_offset_s = clock_offset_s
        self.cfg = cfg
        self.chain = chain
        self.noise = noise
        self.mount = mount_orientation(cfg.mount_yaw_rad, cfg.mount_tilt_rad, mounting, tilt_rad)
        self._body_offset = quat_conj(self.mount)  # body frames read identity when straight
        self.normal_in_base: Vec3 = rotate(self.mount, (0.0, 0.0, 1.0))
        self.frame_number = start_frame
        self.names = body_names(cfg, chain.n)
        self.ids = body_ids(cfg, chain.n)
        self._trackers = tuple(_Tracker(cfg, noise) for _ in self.names)

    def _noisy(self, position: Vec3, orientation: Quat) -> tuple[Vec3, Quat]:
        n, sp, so = self.noise.normal, self.cfg.position_noise_m, self.cfg.orientation_noise_rad
        p = (position[0] + sp * n(), position[1] + sp * n(), position[2] + sp * n())
        dq = quat_from_rotvec((so * n(), so * n(), so * n()))
        return p, quat_mul(dq, orientation)

    def true_poses(
        self, q_rad: Sequence[float], ring_xy: Sequence[tuple[float, float]] | None = None
    ) -> list[tuple[Vec3, Quat]]:
        """Noise-free world poses (position, orientation) of the bodies, base to tip, with the
        segments bent to ``q_rad`` (ring k turned by :math:`q_1 + … + q_k`); rings 1 … n at
        ``ring_xy`` in the base frame (m) when given (the rod plant's, off the arcs), else on
        the arcs."""
        base_p = self.cfg.mount_position_m
        rings = list(self.chain.rings(q_rad))
        if ring_xy is not None:
            if len(ring_xy) != len(rings) - 1:
                raise ValueError(f"expected {len(rings) - 1} ring positions, got {len(ring_xy)}")
            rings[1:] = [(x, y, r[2]) for (x, y), r in zip(ring_xy, rings[1:], strict=True)]
        out = []
        for x, y, phi in rings:
            off = rotate(self.mount, (x, y, 0.0))
            bend = quat_from_axis_angle((0.0, 0.0, 1.0), phi)
            position = (base_p[0] + off[0], base_p[1] + off[1], base_p[2] + off[2])
            out.append((position, quat_mul(quat_mul(self.mount, bend), self._body_offset)))
        return out

    def frame(
        self,
        t_exposure_s: float,
        q_rad: Sequence[float],
        host_time_ns: int,
        latency_s: float,
        ring_xy: Sequence[tuple[float, float]] | None = None,
    ) -> MocapFrame:
        """The frame of mid-exposure time ``t_exposure_s`` with the segments bent to ``q_rad``
        (rings 1 … n at ``ring_xy`` in the base frame when given, else on the arcs).

        The frame's ``timestamp_s`` is the mocap system's own clock, which started
        ``clock_offset_s`` before the twin.
        """
        bodies = []
        poses = self.true_poses(q_rad, ring_xy)
        for tracker, (p, q), body_id, name in zip(
            self._trackers, poses, self.ids, self.names, strict=True
        ):
            pos, ori, valid = tracker.update(t_exposure_s, self._noisy(p, q))
            error = 0.0003 if valid else 0.0
            bodies.append(RigidBody(body_id, pos, ori, valid, mean_error_m=error, name=name))
        self.frame_number += 1
        return MocapFrame(
            frame_number=self.frame_number,
            timestamp_s=t_exposure_s + self.clock_offset_s,
            latency_s=latency_s,
            bodies=tuple(bodies),
            host_time_ns=host_time_ns,
        )

r"""Motion capture of the segment's base and tip rings, as an OptiTrack system reports them.

Geometry. The segment's base frame has x along the base tangent, y toward positive bending
and z the bending-plane normal. The robot lies on a table: its base frame sits in the mocap
world (Motive's y-up) at ``mount_position_m``, with the plane normal along world +y, turned by
``mount_yaw_rad`` about it and tilted by ``mount_tilt_rad``. The rigid bodies were defined in
Motive while the robot was straight, so both report the identity orientation at q = 0; their
relative rotation is then a rotation by q about the plane normal, which in the base body's
frame is :attr:`SimMocap.normal_in_base`.

Each frame: poses at mid-exposure with position noise (m) and a small random rotation
(rad, per axis); tracking losses as a renewal process (exponential gaps and durations) during
which a body keeps its last pose with tracking-valid false; Motive's latency (transmit −
mid-exposure) and the network delay to the host.
"""

from __future__ import annotations

import math

from skinlearn.frames import MocapFrame, Quat, RigidBody, Vec3
from skinlearn.kinematics import (
    pcc_tip_position,
    quat_conj,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_mul,
    rotate,
)
from skinlearn.sim.config import MocapConfig
from skinlearn.sim.noise import Stream


def mount_orientation(yaw_rad: float, tilt_rad: float) -> Quat:
    """World orientation of the segment's base frame (plane normal → world +y, then yaw, tilt)."""
    align = quat_from_axis_angle((1.0, 0.0, 0.0), -math.pi / 2)  # seg z → world y
    yaw = quat_from_axis_angle((0.0, 1.0, 0.0), yaw_rad)
    tilt = quat_from_axis_angle((1.0, 0.0, 0.0), tilt_rad)
    return quat_mul(tilt, quat_mul(yaw, align))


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
    """Produces :class:`MocapFrame` s of the base and tip rigid bodies."""

    def __init__(
        self,
        cfg: MocapConfig,
        length_m: float,
        noise: Stream,
        start_frame: int,
        clock_offset_s: float,
    ) -> None:
        self.clock_offset_s = clock_offset_s
        self.cfg = cfg
        self.length_m = length_m
        self.noise = noise
        self.mount = mount_orientation(cfg.mount_yaw_rad, cfg.mount_tilt_rad)
        self._body_offset = quat_conj(self.mount)  # body frames read identity when straight
        self.normal_in_base: Vec3 = rotate(self.mount, (0.0, 0.0, 1.0))
        self.frame_number = start_frame
        self._trackers = (_Tracker(cfg, noise), _Tracker(cfg, noise))

    def _noisy(self, position: Vec3, orientation: Quat) -> tuple[Vec3, Quat]:
        n, sp, so = self.noise.normal, self.cfg.position_noise_m, self.cfg.orientation_noise_rad
        p = (position[0] + sp * n(), position[1] + sp * n(), position[2] + sp * n())
        dq = quat_from_rotvec((so * n(), so * n(), so * n()))
        return p, quat_mul(dq, orientation)

    def true_poses(
        self, q_rad: float, tip_xy: tuple[float, float] | None = None
    ) -> tuple[tuple[Vec3, Quat], tuple[Vec3, Quat]]:
        """Noise-free world poses (position, orientation) of the base and tip bodies; the tip
        at ``tip_xy`` in the base frame (m), or on the arc of bend ``q_rad`` when None."""
        base_p = self.cfg.mount_position_m
        base_q = quat_mul(self.mount, self._body_offset)
        tip_local = (
            pcc_tip_position(q_rad, self.length_m)
            if tip_xy is None
            else (tip_xy[0], tip_xy[1], 0.0)
        )
        tip_offset = rotate(self.mount, tip_local)
        tip_p = (base_p[0] + tip_offset[0], base_p[1] + tip_offset[1], base_p[2] + tip_offset[2])
        bend = quat_from_axis_angle((0.0, 0.0, 1.0), q_rad)
        tip_q = quat_mul(quat_mul(self.mount, bend), self._body_offset)
        return (base_p, base_q), (tip_p, tip_q)

    def frame(
        self,
        t_exposure_s: float,
        q_rad: float,
        host_time_ns: int,
        latency_s: float,
        tip_xy: tuple[float, float] | None = None,
    ) -> MocapFrame:
        """The frame of mid-exposure time ``t_exposure_s`` with the segment bent to ``q_rad``
        (its tip at ``tip_xy`` in the base frame when given, else on the arc).

        The frame's ``timestamp_s`` is the mocap system's own clock, which started
        ``clock_offset_s`` before the twin.
        """
        cfg = self.cfg
        bodies = []
        poses = self.true_poses(q_rad, tip_xy)
        for tracker, (p, q), body_id, name in zip(
            self._trackers,
            poses,
            (cfg.base_id, cfg.tip_id),
            (cfg.base_body, cfg.tip_body),
            strict=False,
        ):
            pos, ori, valid = tracker.update(t_exposure_s, self._noisy(p, q))
            bodies.append(
                RigidBody(
                    id=body_id,
                    position_m=pos,
                    orientation=ori,
                    valid=valid,
                    mean_error_m=0.0003 if valid else 0.0,
                    name=name,
                )
            )
        self.frame_number += 1
        return MocapFrame(
            frame_number=self.frame_number,
            timestamp_s=t_exposure_s + self.clock_offset_s,
            latency_s=latency_s,
            bodies=tuple(bodies),
            host_time_ns=host_time_ns,
        )

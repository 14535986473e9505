"""What a rig delivers: skin ADC frames and motion-capture frames.

These are the records that every source produces (the twin, the serial and NatNet links) and
every consumer reads (the recorder, the controller). Times on the host are integer nanoseconds
on one monotonic clock (``host_time_ns``); device times keep the device's own units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (qx, qy, qz, qw), as NatNet sends it

U32 = 1 << 32
_U64_NS_LIMIT_S = 18e9  # a u64 holds 1.8e19 ns: timestamps from 18e9 s on do not fit


@dataclass(frozen=True, slots=True)
class SkinFrame:
    """One sample of the skin board.

    Attributes:
        seq: the board's frame counter (u16 on the wire; restarts when the board resets).
        device_time_us: the board's clock in microseconds, u32, wrapping every ~71.6 min.
        adc: raw 10-bit ADC counts (0–1023), one per channel, in the board's channel order.
        host_time_ns: when the host received the frame, on the host's monotonic clock.
    """

    seq: int
    device_time_us: int
    adc: tuple[int, ...]
    host_time_ns: int


@dataclass(frozen=True, slots=True)
class RigidBody:
    """One rigid body of a motion-capture frame, in the mocap system's world frame.

    ``valid`` is Motive's tracking-valid flag (params bit 0), and False as well when the
    position, orientation or mean error is not finite (NaN/inf as received: kept, not used). A
    body that lost tracking keeps its last pose with ``valid`` False, so the pose alone cannot
    tell a lost body: read ``valid`` before the pose.
    """

    id: int
    position_m: Vec3
    orientation: Quat
    valid: bool
    mean_error_m: float = 0.0
    name: str = ""


@dataclass(frozen=True, slots=True)
class Marker:
    """A labeled (or point-cloud-tracked) marker.

    Attributes:
        id: model id in the high 16 bits, marker id in the low 16 bits (for an unlabeled
            marker, its point-cloud id with model 0).
        position_m: position in the world frame, metres.
        size_m: marker diameter, metres.
        params: flags (0x01 occluded, 0x02 point-cloud solved, 0x04 model solved, 0x08 has
            model, 0x10 unlabeled, 0x20 active); 0 before NatNet 2.6.
        residual: the marker's residual as Motive reports it (metres); 0 before NatNet 3.0.
    """

    id: int
    position_m: Vec3
    size_m: float
    params: int = 0
    residual: float = 0.0

    @property
    def model_id(self) -> int:
        return (self.id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.id & 0xFFFF

    @property
    def occluded(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def point_cloud_solved(self) -> bool:
        return bool(self.params & 0x02)

    @property
    def model_solved(self) -> bool:
        return bool(self.params & 0x04)

    @property
    def unlabeled(self) -> bool:
        return bool(self.params & 0x10)


@dataclass(frozen=True, slots=True)
class MocapFrame:
    """One frame of motion capture as the host received it.

    Attributes:
        frame_number: the mocap system's frame counter.
        timestamp_s: the mocap system's own timestamp of the frame (seconds since it started);
            NaN where the source does not report a usable one (NatNet before 2.6 has no
            timestamp field; a non-finite value is not usable).
        latency_s: the mocap system's latency for this frame, transmit minus mid-exposure,
            seconds (NaN where the source does not report it, e.g. NatNet before 3.0); never
            infinite.
        bodies: the rigid bodies, tracked or not (see :attr:`RigidBody.valid`).
        host_time_ns: when the host received the frame, on the host's monotonic clock.
    """

    frame_number: int
    timestamp_s: float
    latency_s: float
    bodies: tuple[RigidBody, ...]
    host_time_ns: int
    markers: tuple[Marker, ...] = field(default=())

    @property
    def timestamp_ns(self) -> int | None:
        """``timestamp_s`` in integer nanoseconds, or None when the frame has no usable
        timestamp (NaN, negative, or beyond the u64 nanosecond range of ~584 years) — a log's
        publish time then falls back to its log time, as MCAP prescribes."""
        ts = self.timestamp_s
        if not 0.0 <= ts < _U64_NS_LIMIT_S:  # False for NaN too
            return None
        return round(ts * 1e9)

    def body(self, name_or_id: str | int) -> RigidBody | None:
        """The rigid body with this name (or id), or None if the frame has none."""
        for b in self.bodies:
            if b.name == name_or_id or b.id == name_or_id:
                return b
        return None

    def tracked(self, *names: str) -> bool:
        """Whether every one of these bodies is in the frame and tracked (``valid``)."""
        for name in names:
            b = self.body(name)
            if b is None or not b.valid:
                return False
        return True


def unwrap_u32(previous_unwrapped: int | None, raw: int) -> int:
    """Extend a wrapping u32 counter to an unbounded integer.

    ``previous_unwrapped`` is the last unwrapped value (None for the first sample). A step
    back of more than half the range counts as one wrap forward.

    >>> unwrap_u32(None, 5)
    5
    >>> unwrap_u32(U32 - 10, 3)
    4294967299
    """
    if previous_unwrapped is None:
        return raw
    delta = (raw - previous_unwrapped) % U32
    if delta >= U32 // 2:
        delta -= U32
    return previous_unwrapped + delta

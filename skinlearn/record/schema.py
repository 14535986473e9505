"""The session file: its MCAP channels, each defined once — fields, JSON Schema, encoder.

Each topic's message is a dataclass (:class:`SkinMsg`, :class:`TickMsg`, …); the topic's JSON
Schema is derived from its fields' types, its encoder writes exactly those fields, and readers
(the dataset build) take the field names from it, so the three cannot drift apart. Every
message is JSON (compact, UTF-8), which Foxglove plots as it is. JSON has no NaN or infinity:
a field typed ``float | None`` stores a non-finite value as null; a plain ``float`` must be
finite. Times: ``log_time`` is the host's receive time in ns on the recording's monotonic clock
(virtual on the twin); ``publish_time`` is the device's own time in ns where the device has one
(skin board µs clock, mocap timestamp), else the tick's scheduled time. See
``docs/recording.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import msgspec
import numpy as np

from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.base import RigInfo

PROFILE = "skinlearn"
FORMAT_VERSION = "1"


# -- the messages ------------------------------------------------------------------------------
@dataclass(slots=True)
class SkinMsg:
    """One skin-board frame: u16 sequence, u32 µs device clock, raw 10-bit ADC counts in the
    channel order given by the channel metadata key 'channels'."""

    seq: int
    device_time_us: int
    adc: list[int]


@dataclass(slots=True)
class PwmMsg:
    """PWM duty in [0, 1] per compartment (channel metadata 'compartments'): what the rig sent
    at a tick (after its clamp), or, with tick -1, the vent it confirmed at the end."""

    tick: int
    duty: list[float]


@dataclass(slots=True)
class RigidBodyMsg:
    """A rigid body: position (m), orientation (qx, qy, qz, qw), tracking-valid flag. A number
    the mocap system sent as NaN or infinity is null (and the body not valid)."""

    id: int
    name: str
    position_m: list[float | None]
    orientation: list[float | None]
    valid: bool
    mean_error_m: float | None


@dataclass(slots=True)
class MocapMsg:
    """One motion-capture frame as received, every rigid body with its tracking flag."""

    frame_number: int
    timestamp_s: float | None
    latency_s: float | None
    bodies: list[RigidBodyMsg]


@dataclass(slots=True)
class CurvatureMsg:
    """Degree of curvature from the base and tip poses of one mocap frame; valid only when
    both bodies are tracked (else the last valid value is repeated). latency_s is the mocap
    system's latency of the frame: the pose is from log_time - latency_s."""

    frame_number: int
    curvature_rad: float | None
    curvature_deg: float | None
    valid: bool
    latency_s: float | None


@dataclass(slots=True)
class TickMsg:
    """A tick: its scheduled time, how late it ran, the newest skin sequence and mocap frame
    it had read (-1 if none yet): the frames the train/deploy contract pairs with its duty."""

    tick: int
    scheduled_ns: int
    late_ns: int
    skin_seq: int
    mocap_frame: int


@dataclass(slots=True)
class EventMsg:
    """A session event: start, warmup_start, warmup_end, stop, interrupted, fault, and the
    calibration's calib_* events."""

    kind: str
    message: str
    device: str


@dataclass(slots=True)
class TruthMsg:
    """The digital twin's true state at a tick (only on the twin). The scalars are segment
    1's (the only one of a single-segment twin); the lists hold every segment's; the
    pressures are two per segment (A, B)."""

    curvature_rad: float
    rate_rad_s: float
    pressure_kpa: list[float]
    torque_nm: float
    curvatures_rad: list[float]
    rates_rad_s: list[float]
    torques_nm: list[float]


@dataclass(slots=True)
class TimeMsg:
    sec: int
    nsec: int


@dataclass(slots=True)
class Vector3Msg:
    x: float
    y: float
    z: float


@dataclass(slots=True)
class QuaternionMsg:
    x: float
    y: float
    z: float
    w: float


@dataclass(slots=True)
class PoseMsg:
    position: Vector3Msg
    orientation: QuaternionMsg


@dataclass(slots=True)
class PoseInFrameMsg:
    """A rigid body's pose in the mocap world frame (Foxglove well-known schema)."""

    timestamp: TimeMsg
    frame_id: str
    pose: PoseMsg


# -- topics: schema and encoder from the message's fields --------------------------------------
def _json_schema(t: Any) -> dict[str, Any]:
    """The JSON Schema of a field type (int, float, float | None, str, bool, list[...], a
    message dataclass)."""
    if dataclasses.is_dataclass(t):
        hints = typing.get_type_hints(t)
        props = {f.name: _json_schema(hints[f.name]) for f in dataclasses.fields(t)}
        return {"type": "object", "properties": props, "required": list(props)}
    if isinstance(t, types.UnionType) and set(typing.get_args(t)) == {float, type(None)}:
        return {"type": ["number", "null"]}
    if typing.get_origin(t) is list:
        return {"type": "array", "items": _json_schema(typing.get_args(t)[0])}
    names = {int: "integer", float: "number", str: "string", bool: "boolean"}
    return {"type": names[t]}


def _finite_check(t: Any) -> Callable[[Any], bool] | None:
    """A function that is True when every plain ``float`` in a value of type ``t`` is finite
    (a ``float | None`` may be anything: it is stored as null), or None where ``t`` holds no
    plain float."""
    if dataclasses.is_dataclass(t):
        hints = typing.get_type_hints(t)
        parts = [(f.name, _finite_check(hints[f.name])) for f in dataclasses.fields(t)]
        checks = [(name, fn) for name, fn in parts if fn is not None]
        if not checks:
            return None
        return lambda v: all(fn(getattr(v, name)) for name, fn in checks)
    if typing.get_origin(t) is list:
        item = _finite_check(typing.get_args(t)[0])
        return None if item is None else (lambda v: all(map(item, v)))
    return math.isfinite if t is float else None


@dataclass(frozen=True)
class Topic:
    """A channel of the session file: its topic name, schema name and message type."""

    name: str
    schema_name: str
    message: type

    @cached_property
    def fields(self) -> tuple[str, ...]:
        """The message's field names, in order (what readers look up)."""
        return tuple(f.name for f in dataclasses.fields(self.message))

    @cached_property
    def schema(self) -> dict[str, Any]:
        out = {
            "title": self.schema_name,
            "description": " ".join((self.message.__doc__ or "").split()),
        }
        return {**out, **_json_schema(self.message)}

    @cached_property
    def _check(self) -> Callable[[Any], bool] | None:
        return _finite_check(self.message)

    def encode(self, msg: Any) -> bytes:
        """``msg`` (an instance of :attr:`message`) as compact JSON (msgspec writes a
        non-finite float as null: right for a ``float | None``; a plain ``float`` that is
        not finite is refused with ValueError)."""
        if type(msg) is not self.message:
            raise TypeError(f"{self.name} encodes {self.message.__name__}, not {type(msg)}")
        check = self._check
        if check is not None and not check(msg):
            raise ValueError(f"{self.name}: a non-finite number in a field that must be finite")
        return _JSON.encode(msg)


def _numpy_scalar(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot store a {type(obj).__name__} in a session file")


_JSON = msgspec.json.Encoder(enc_hook=_numpy_scalar)

SKIN = Topic("/skin", "skinlearn.SkinFrame", SkinMsg)
PWM = Topic("/pwm", "skinlearn.PwmCommand", PwmMsg)
MOCAP = Topic("/mocap", "skinlearn.MocapFrame", MocapMsg)
CURVATURE = Topic("/curvature", "skinlearn.Curvature", CurvatureMsg)
TICK = Topic("/tick", "skinlearn.Tick", TickMsg)
EVENTS = Topic("/events", "skinlearn.Event", EventMsg)
TRUTH = Topic("/twin/truth", "skinlearn.TwinTruth", TruthMsg)
TOPICS = (SKIN, PWM, MOCAP, CURVATURE, TICK, EVENTS, TRUTH)


def channel_metadata(info: RigInfo) -> dict[str, dict[str, str]]:
    """Per-topic channel metadata of a session on a rig: what the skin channels, the PWM
    columns and the curvature's bodies are."""
    return {
        SKIN.name: {"channels": ",".join(info.skin_channels)},
        PWM.name: {"compartments": ",".join(info.compartments)},
        CURVATURE.name: {
            "base_body": info.base_body,
            "tip_body": info.tip_body,
            "normal_in_base": json.dumps(list(info.normal_in_base)),
        },
    }


def pose_topic(body: str) -> Topic:
    return Topic(f"/mocap/{body}", "foxglove.PoseInFrame", PoseInFrameMsg)


_POSE = pose_topic("")


# -- from skinlearn's records to messages --------------------------------------------------------
def encode_skin(f: SkinFrame) -> bytes:
    return SKIN.encode(SkinMsg(f.seq, f.device_time_us, list(f.adc)))


def encode_pwm(tick: int, duty: tuple[float, ...]) -> bytes:
    return PWM.encode(PwmMsg(tick, list(duty)))


def encode_mocap(f: MocapFrame) -> bytes:
    bodies = [
        RigidBodyMsg(b.id, b.name, list(b.position_m), list(b.orientation), b.valid, b.mean_error_m)
        for b in f.bodies
    ]
    return MOCAP.encode(MocapMsg(f.frame_number, f.timestamp_s, f.latency_s, bodies))


def encode_pose(
    t_ns: int, position: tuple[float, ...], orientation: tuple[float, ...], frame_id: str
) -> bytes:
    (x, y, z), (qx, qy, qz, qw) = position, orientation
    pose = PoseMsg(Vector3Msg(x, y, z), QuaternionMsg(qx, qy, qz, qw))
    return _POSE.encode(PoseInFrameMsg(TimeMsg(*divmod(t_ns, 1_000_000_000)), frame_id, pose))


def encode_curvature(
    frame_number: int, curvature_rad: float, valid: bool, latency_s: float
) -> bytes:
    msg = CurvatureMsg(frame_number, curvature_rad, math.degrees(curvature_rad), valid, latency_s)
    return CURVATURE.encode(msg)


def encode_tick(
    tick: int, scheduled_ns: int, late_ns: int, skin_seq: int, mocap_frame: int
) -> bytes:
    return TICK.encode(TickMsg(tick, scheduled_ns, late_ns, skin_seq, mocap_frame))


def encode_event(kind: str, message: str = "", device: str = "") -> bytes:
    return EVENTS.encode(EventMsg(kind, message, device))


def encode_truth(values: dict[str, Any]) -> bytes:
    return TRUTH.encode(TruthMsg(**values))

"""The session file: MCAP channels, their JSON Schemas, and the encoders for each message.

Pure functions from records to bytes; the writer (:mod:`skinlearn.record.writer`) owns the
file. Every message is JSON (compact, UTF-8) with a JSON Schema, which Foxglove plots as it is.
Times: ``log_time`` is the host's receive time in ns on the recording's monotonic clock (virtual
on the twin); ``publish_time`` is the device's own time in ns where the device has one (skin
board µs clock unwrapped, mocap timestamp), else the tick's scheduled time. See
``docs/recording.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.base import RigInfo

PROFILE = "skinlearn"
FORMAT_VERSION = "1"


@dataclass(frozen=True)
class Topic:
    name: str
    schema_name: str
    schema: dict[str, Any]


_num = {"type": "number"}
_num_or_null = {"type": ["number", "null"]}  # JSON has no NaN: a missing value is null
_int = {"type": "integer"}
_str = {"type": "string"}
_bool = {"type": "boolean"}
_vec = {"type": "array", "items": _num}
_time = {
    "type": "object",
    "properties": {"sec": _int, "nsec": _int},
    "required": ["sec", "nsec"],
}


def _object(title: str, props: dict[str, Any], description: str) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


SKIN = Topic(
    "/skin",
    "skinlearn.SkinFrame",
    _object(
        "skinlearn.SkinFrame",
        {"seq": _int, "device_time_us": _int, "adc": {"type": "array", "items": _int}},
        "One skin-board frame: u16 sequence, u32 µs device clock, raw 10-bit ADC counts in "
        "the channel order given by the channel metadata key 'channels'.",
    ),
)
PWM = Topic(
    "/pwm",
    "skinlearn.PwmCommand",
    _object(
        "skinlearn.PwmCommand",
        {"tick": _int, "duty": _vec},
        "PWM duty in [0, 1] commanded at a tick, per compartment (channel metadata "
        "'compartments'), after clamping.",
    ),
)
_vec_or_null = {"type": "array", "items": _num_or_null}
_body = _object(
    "RigidBody",
    {
        "id": _int,
        "name": _str,
        "position_m": _vec_or_null,
        "orientation": _vec_or_null,
        "valid": _bool,
        "mean_error_m": _num_or_null,
    },
    "A rigid body: position (m), orientation (qx, qy, qz, qw), tracking-valid flag. A "
    "number the mocap system sent as NaN or infinity is null (and the body not valid).",
)
MOCAP = Topic(
    "/mocap",
    "skinlearn.MocapFrame",
    _object(
        "skinlearn.MocapFrame",
        {
            "frame_number": _int,
            "timestamp_s": _num_or_null,
            "latency_s": _num_or_null,
            "bodies": {"type": "array", "items": _body},
        },
        "One motion-capture frame as received, every rigid body with its tracking flag.",
    ),
)
POSE_SCHEMA = _object(
    "foxglove.PoseInFrame",
    {
        "timestamp": _time,
        "frame_id": _str,
        "pose": {
            "type": "object",
            "properties": {
                "position": {
                    "type": "object",
                    "properties": {"x": _num, "y": _num, "z": _num},
                },
                "orientation": {
                    "type": "object",
                    "properties": {"x": _num, "y": _num, "z": _num, "w": _num},
                },
            },
        },
    },
    "A rigid body's pose in the mocap world frame (Foxglove well-known schema).",
)
CURVATURE = Topic(
    "/curvature",
    "skinlearn.Curvature",
    _object(
        "skinlearn.Curvature",
        {
            "frame_number": _int,
            "curvature_rad": _num_or_null,
            "curvature_deg": _num_or_null,
            "valid": _bool,
            "latency_s": _num_or_null,
        },
        "Degree of curvature from the base and tip poses of one mocap frame; valid only "
        "when both bodies are tracked (else the last valid value is repeated). latency_s is "
        "the mocap system's latency of the frame: the pose is from log_time - latency_s.",
    ),
)
TICK = Topic(
    "/tick",
    "skinlearn.Tick",
    _object(
        "skinlearn.Tick",
        {
            "tick": _int,
            "scheduled_ns": _int,
            "late_ns": _int,
            "skin_seq": _int,
            "mocap_frame": _int,
        },
        "A control tick: its scheduled time, how late it ran, the newest skin sequence and "
        "mocap frame at the tick (-1 if none yet).",
    ),
)
EVENTS = Topic(
    "/events",
    "skinlearn.Event",
    _object(
        "skinlearn.Event",
        {"kind": _str, "message": _str, "device": _str},
        "A session event: warmup_start, warmup_end, start, stop, interrupted, fault.",
    ),
)
TRUTH = Topic(
    "/twin/truth",
    "skinlearn.TwinTruth",
    _object(
        "skinlearn.TwinTruth",
        {"curvature_rad": _num, "rate_rad_s": _num, "pressure_kpa": _vec, "torque_nm": _num},
        "The digital twin's true state at a tick (only on the twin).",
    ),
)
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
    return Topic(f"/mocap/{body}", "foxglove.PoseInFrame", POSE_SCHEMA)


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _finite(x: float) -> float | None:
    """JSON has no NaN or infinity: store a missing value as null."""
    return x if math.isfinite(x) else None


def encode_skin(f: SkinFrame) -> bytes:
    return b'{"seq":%d,"device_time_us":%d,"adc":[%s]}' % (
        f.seq,
        f.device_time_us,
        b",".join(b"%d" % a for a in f.adc),
    )


def encode_pwm(tick: int, duty: tuple[float, ...]) -> bytes:
    return _dumps({"tick": tick, "duty": list(duty)})


def encode_mocap(f: MocapFrame) -> bytes:
    return _dumps(
        {
            "frame_number": f.frame_number,
            "timestamp_s": _finite(f.timestamp_s),
            "latency_s": _finite(f.latency_s),
            "bodies": [
                {
                    "id": b.id,
                    "name": b.name,
                    "position_m": [_finite(x) for x in b.position_m],
                    "orientation": [_finite(x) for x in b.orientation],
                    "valid": b.valid,
                    "mean_error_m": _finite(b.mean_error_m),
                }
                for b in f.bodies
            ],
        }
    )


def encode_pose(
    t_ns: int, position: tuple[float, ...], orientation: tuple[float, ...], frame_id: str
) -> bytes:
    x, y, z = position
    qx, qy, qz, qw = orientation
    return _dumps(
        {
            "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
            "frame_id": frame_id,
            "pose": {
                "position": {"x": x, "y": y, "z": z},
                "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
            },
        }
    )


def encode_curvature(
    frame_number: int, curvature_rad: float, valid: bool, latency_s: float
) -> bytes:
    return _dumps(
        {
            "frame_number": frame_number,
            "curvature_rad": _finite(curvature_rad),
            "curvature_deg": _finite(math.degrees(curvature_rad)),
            "valid": valid,
            "latency_s": _finite(latency_s),
        }
    )


def encode_tick(
    tick: int, scheduled_ns: int, late_ns: int, skin_seq: int, mocap_frame: int
) -> bytes:
    return b'{"tick":%d,"scheduled_ns":%d,"late_ns":%d,"skin_seq":%d,"mocap_frame":%d}' % (
        tick,
        scheduled_ns,
        late_ns,
        skin_seq,
        mocap_frame,
    )


def encode_event(kind: str, message: str = "", device: str = "") -> bytes:
    return _dumps({"kind": kind, "message": message, "device": device})


def encode_truth(values: dict[str, Any]) -> bytes:
    return _dumps(values)

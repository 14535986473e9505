"""Each topic is defined once: its schema, its encoder and its field names agree."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from skinlearn.control.schema import CONTROL, ControlMsg
from skinlearn.frames import MocapFrame, RigidBody, SkinFrame
from skinlearn.record import schema


def _conforms(value: Any, sch: dict[str, Any]) -> bool:
    """A small JSON Schema check for the subset the topics use."""
    kinds = sch["type"] if isinstance(sch["type"], list) else [sch["type"]]
    checks = {
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
        "null": lambda v: v is None,
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "array": lambda v: isinstance(v, list) and all(_conforms(x, sch["items"]) for x in v),
        "object": lambda v: (
            isinstance(v, dict)
            and list(v) == sch["required"]
            and all(_conforms(v[k], sch["properties"][k]) for k in v)
        ),
    }
    return any(checks[k](value) for k in kinds)


SAMPLES = {
    schema.SKIN.name: schema.encode_skin(SkinFrame(7, 123, (500, 612), 0)),
    schema.PWM.name: schema.encode_pwm(3, (0.25, 0.0)),
    schema.MOCAP.name: schema.encode_mocap(
        MocapFrame(
            5,
            math.nan,
            0.004,
            (RigidBody(1, (0.1, math.inf, 0.0), (0.0, 0.0, 0.0, 1.0), False, math.nan, "tip"),),
            0,
        )
    ),
    schema.CURVATURE.name: schema.encode_curvature(5, 0.3, True, math.nan),
    schema.TICK.name: schema.encode_tick(4, 100, 3, 7, -1),
    schema.EVENTS.name: schema.encode_event("fault", "port gone", "/dev/ttyACM0"),
    schema.TRUTH.name: schema.encode_truth(
        {
            "curvature_rad": 0.1,
            "rate_rad_s": 0.0,
            "pressure_kpa": [1.0, 0.0],
            "torque_nm": 0.2,
            "curvatures_rad": [0.1],
            "rates_rad_s": [0.0],
            "torques_nm": [0.2],
        }
    ),
    "/mocap/tip": schema.encode_pose(1_500_000_000, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), "m"),
}


@pytest.mark.parametrize(
    "topic", [*schema.TOPICS, schema.pose_topic("tip"), CONTROL], ids=lambda t: t.name
)
def test_every_message_has_exactly_the_fields_and_types_of_its_schema(
    topic: schema.Topic,
) -> None:
    if topic is CONTROL:
        data = CONTROL.encode(
            ControlMsg(
                1,
                "track",
                0.0,
                [0.1],
                [0.0],
                [0.0],
                [math.nan],
                [0.0],
                [None],
                [math.inf],
                [0.0],
                [0.0],
                [0.1],
                [0.1],
                False,
                [0.2, 0.0],
                [0.6, math.nan, 0.1],
                True,
                False,
                3.0,
                40.0,
                [None],
            )
        )
    else:
        data = SAMPLES[topic.name]
    msg = json.loads(data)
    assert tuple(msg) == topic.fields == tuple(topic.schema["required"])
    assert _conforms(msg, topic.schema), (msg, topic.schema)
    assert topic.schema["title"] == topic.schema_name and topic.schema["description"]


def test_non_finite_values_are_null_where_nullable_and_refused_elsewhere() -> None:
    mocap = json.loads(SAMPLES[schema.MOCAP.name])
    assert mocap["timestamp_s"] is None and mocap["bodies"][0]["position_m"][1] is None
    assert mocap["bodies"][0]["mean_error_m"] is None
    assert json.loads(SAMPLES[schema.CURVATURE.name])["latency_s"] is None
    with pytest.raises(ValueError, match="/pwm: a non-finite number"):
        schema.encode_pwm(0, (math.nan, 0.0))  # a duty is never NaN: the rig clamps first
    with pytest.raises(ValueError, match="non-finite"):
        schema.encode_pose(0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), "m")
    with pytest.raises(ValueError, match="/twin/truth: a non-finite"):
        schema.encode_truth(
            {"curvature_rad": 0.1, "rate_rad_s": 0.0, "pressure_kpa": [math.inf], "torque_nm": 0,
             "curvatures_rad": [0.1], "rates_rad_s": [0.0], "torques_nm": [0.0]}
        )  # fmt: skip


def test_messages_decode_to_the_values_encoded() -> None:
    """Against the standard library's JSON reader: exact values, numpy scalars as numbers,
    strings escaped."""
    skin = json.loads(schema.encode_skin(SkinFrame(7, 123, (np.int64(500), 1023), 0)))
    assert skin == {"seq": 7, "device_time_us": 123, "adc": [500, 1023]}
    pose = json.loads(schema.encode_pose(1_500_000_000, (1, 2.5, 3e-5), (0, 0, 0, 1), 'a "f"'))
    assert pose["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert pose["frame_id"] == 'a "f"' and pose["pose"]["position"] == {"x": 1, "y": 2.5, "z": 3e-5}
    third = 1 / 3
    assert json.loads(schema.encode_pwm(2, (third, np.float64(0.5)))) == {
        "tick": 2,
        "duty": [third, 0.5],
    }

"""The controller's MCAP channels, their JSON Schemas and encoders.

A control session also carries the recorder's channels (``/skin``, ``/mocap``, ``/curvature``,
``/pwm``, ``/tick``, ``/events``, ``/twin/truth``; :mod:`skinlearn.record.schema`), so it can be
inspected with ``skinlearn inspect`` and used as data. The controller adds one message per tick
on ``/control``; its final figures are in the file's ``summary`` metadata.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from skinlearn.record.schema import Topic

_num = {"type": "number"}
_num_or_null = {"type": ["number", "null"]}
_int = {"type": "integer"}
_bool = {"type": "boolean"}
_str = {"type": "string"}
_vec = {"type": "array", "items": _num}

_CONTROL_PROPS: dict[str, Any] = {
    "tick": _int,
    "phase": _str,
    "t_s": _num,
    "q_ref_rad": _num,
    "qd_ref_rad_s": _num,
    "qdd_ref_rad_s2": _num,
    "q_hat_rad": _num_or_null,
    "qd_hat_rad_s": _num_or_null,
    "q_mocap_rad": _num_or_null,
    "q_true_rad": _num_or_null,
    "q_err_rad": _num_or_null,
    "s_rad_s": _num_or_null,
    "tau_nm": _num_or_null,
    "tau_model_nm": _num_or_null,
    "saturated": _bool,
    "duty": _vec,
    "theta": _vec,
    "adapting": _bool,
    "projected": _bool,
    "late_us": _num,
    "command_us": _num,
}

CONTROL = Topic(
    "/control",
    "skinlearn.ControlTick",
    {
        "title": "skinlearn.ControlTick",
        "description": (
            "One control tick. phase: warmup (open-loop warm-up cycles) or track. t_s: time "
            "since tracking started (negative during the warm-up). q_ref/qd_ref/qdd_ref: the "
            "reference; q_hat: the estimate; qd_hat: its filtered derivative; q_mocap: the "
            "newest valid motion-capture curvature; q_true: the twin's truth (null on "
            "hardware); q_err = q_hat - q_ref; s = dq_err/dt + lambda q_err; tau: the "
            "commanded torque (calibration units), tau_model = Y theta; saturated: tau beyond "
            "the calibrated range; duty: the PWM sent (A, B); theta: [m L^2, K, D] used at "
            "this tick; adapting/projected: whether theta changed / was clipped; late_us: how "
            "late the tick started; command_us: compute time from the tick's start to the PWM "
            "command."
        ),
        "type": "object",
        "properties": _CONTROL_PROPS,
        "required": list(_CONTROL_PROPS),
    },
)
TOPICS = (CONTROL,)


def _f(x: float) -> float | None:
    return x if math.isfinite(x) else None


@dataclass(slots=True)
class ControlRecord:
    """The fields of one ``/control`` message."""

    tick: int
    phase: str
    t_s: float
    q_ref: float
    qd_ref: float
    qdd_ref: float
    q_hat: float
    qd_hat: float
    q_mocap: float
    q_true: float
    q_err: float
    s: float
    tau: float
    tau_model: float
    saturated: bool
    duty: tuple[float, ...]
    theta: tuple[float, float, float]
    adapting: bool
    projected: bool
    late_us: float
    command_us: float


def encode_control(r: ControlRecord) -> bytes:
    return json.dumps(
        {
            "tick": r.tick,
            "phase": r.phase,
            "t_s": r.t_s,
            "q_ref_rad": r.q_ref,
            "qd_ref_rad_s": r.qd_ref,
            "qdd_ref_rad_s2": r.qdd_ref,
            "q_hat_rad": _f(r.q_hat),
            "qd_hat_rad_s": _f(r.qd_hat),
            "q_mocap_rad": _f(r.q_mocap),
            "q_true_rad": _f(r.q_true),
            "q_err_rad": _f(r.q_err),
            "s_rad_s": _f(r.s),
            "tau_nm": _f(r.tau),
            "tau_model_nm": _f(r.tau_model),
            "saturated": r.saturated,
            "duty": list(r.duty),
            "theta": [x if math.isfinite(x) else None for x in r.theta],
            "adapting": r.adapting,
            "projected": r.projected,
            "late_us": r.late_us,
            "command_us": r.command_us,
        },
        separators=(",", ":"),
        allow_nan=False,
    ).encode()

"""The controller's MCAP channel, defined once (fields, JSON Schema, encoder).

A control session also carries the recorder's channels (``/skin``, ``/mocap``, ``/curvature``,
``/pwm``, ``/tick``, ``/events``, ``/twin/truth``; :mod:`skinlearn.record.schema`), so it can be
inspected with ``skinlearn inspect`` and used as data. The controller adds one message per tick
on ``/control``; its final figures are in the file's ``summary`` metadata.
"""

from __future__ import annotations

from dataclasses import dataclass

from skinlearn.record.schema import Topic


@dataclass(slots=True)
class ControlMsg:
    """One control tick; the per-segment values are lists, one entry per segment (null where
    there is no value: no valid mocap yet, q_err, s and tau_model in the warm-up). phase:
    warmup (open-loop warm-up cycles) or track. t_s: time since
    tracking started (negative during the warm-up). q_ref/qd_ref/qdd_ref: the reference;
    q_hat: the estimate; qd_hat: its filtered derivative; q_mocap: the newest valid
    motion-capture curvature; q_true: the twin's truth (null on hardware); q_err = q_hat -
    q_ref; s = dq_err/dt + lambda q_err; tau: the commanded torque (calibration units),
    tau_model = Y theta; saturated: a tau beyond its calibrated range; duty: the PWM sent (A, B
    of each segment); theta: [m L^2, K, D] of each segment used at this tick;
    adapting/projected: whether theta changed / was clipped; late_us: how late the tick
    started; command_us: compute time from the tick's start to the PWM command;
    sigma_hat_rad: the estimator's uncertainty σ̂ of each segment at this tick (a seed
    ensemble's calibrated spread; a single-target ensemble's one σ̂ stands for every segment;
    null for a single model)."""

    tick: int
    phase: str
    t_s: float
    q_ref_rad: list[float]
    qd_ref_rad_s: list[float]
    qdd_ref_rad_s2: list[float]
    q_hat_rad: list[float | None]
    qd_hat_rad_s: list[float | None]
    q_mocap_rad: list[float | None]
    q_true_rad: list[float | None]
    q_err_rad: list[float | None]
    s_rad_s: list[float | None]
    tau_nm: list[float | None]
    tau_model_nm: list[float | None]
    saturated: bool
    duty: list[float]
    theta: list[float | None]
    adapting: bool
    projected: bool
    late_us: float
    command_us: float
    sigma_hat_rad: list[float | None]


CONTROL = Topic("/control", "skinlearn.ControlTick", ControlMsg)

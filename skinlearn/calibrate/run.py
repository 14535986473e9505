"""Run the calibration on a rig: record the step experiment, then fit it from the file.

On a robot of n > 1 segments (2n compartments A1, B1, A2, B2, …) the experiment calibrates one
segment a session (:class:`SegmentSlot`): its duties go to that segment's two compartments,
every other compartment stays vented. On a table, with the other
segments vented, statics are K q = τ segment by segment (the PCC model's stiffness is
diagonal and there is no gravity in the plane), so the others stay straight and the base→tip
curvature the experiment reads is the calibrated segment's own at every steady level; the
inertial coupling during the identification step is what the K, D test bounds. Hanging or
tilted (``CalibrationConfig.mounting``), gravity loads every level: the fit reads every
segment's own curvature, identifies the gravity parameters m·g·L from the vented segments'
statics and takes G(q) out of the levels and the step (:mod:`skinlearn.calibrate.gravity`).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from skinlearn.calibrate.experiment import CalibrationConfig, StepExperiment
from skinlearn.calibrate.fit import FitReport, Level, fit_compartment, fit_session
from skinlearn.record.inspect import read_session
from skinlearn.record.session import SessionConfig, SessionStats, record
from skinlearn.rig.base import Rig

if TYPE_CHECKING:
    from skinlearn.record.live import LiveServer


class SegmentSlot:
    """The step experiment on segment ``segment`` (0-based) of ``segments``: its (A, B)
    duties at that segment's compartments (2i, 2i + 1), the others vented."""

    def __init__(self, experiment: StepExperiment, segment: int, segments: int) -> None:
        if not 0 <= segment < segments:
            raise ValueError(f"segment {segment + 1} of {segments}: no such segment")
        self.experiment, self.segment, self.segments = experiment, segment, segments
        self.duration_s = experiment.duration_s
        self.warmup_end_s = experiment.warmup_end_s

    def command(self, t_s: float, obs: Any) -> tuple[float, ...] | None:
        duty = self.experiment.command(t_s, obs)
        if duty is None:
            return None
        out = [0.0] * (2 * self.segments)
        out[2 * self.segment : 2 * self.segment + 2] = duty
        return tuple(out)


def calibrate(
    rig: Rig,
    cfg: CalibrationConfig,
    out_mcap: str | Path,
    rate_hz: float = SessionConfig.rate_hz,
    session_metadata: dict[str, Any] | None = None,
    on_progress: Callable[[SessionStats], None] | None = None,
    live: LiveServer | None = None,
    segment: int = 0,
) -> tuple[FitReport | None, SessionStats]:
    """Record the step experiment on ``rig`` into ``out_mcap`` and fit it (no report when a
    signal interrupted the experiment: ``stats.ended`` says so); ``live`` serves it as it
    happens (:mod:`skinlearn.record.live`). On a rig of n > 1 segments it calibrates
    ``segment`` (0-based; :class:`SegmentSlot`), recorded as ``calibration_segment`` (1-based)
    in the session metadata."""
    experiment = StepExperiment(  # an interim map from the live levels, for the step
        cfg, lambda name, lv: fit_compartment([Level(*x, True) for x in lv], cfg, name, [])[0]
    )
    segments = max(1, len(rig.info.compartments) // 2)
    actuation: StepExperiment | SegmentSlot = experiment
    meta = {"calibration_config": dataclasses.asdict(cfg), **(session_metadata or {})}
    if segments > 1:
        actuation = SegmentSlot(experiment, segment, segments)
        meta["calibration_segment"] = segment + 1
    session = SessionConfig(rate_hz=rate_hz)
    stats = record(rig, actuation, out_mcap, session, meta, on_progress=on_progress, live=live)
    if stats.ended != "completed":  # a signal stopped it: nothing complete to fit
        return None, stats
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = fit_session(read_session(out_mcap), cfg)
    return report, stats

"""Run the calibration on a rig: record the step experiment, then fit it from the file."""

from __future__ import annotations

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


def _interim_map(
    cfg: CalibrationConfig, name: str
) -> Callable[[list[tuple[float, float]]], Callable[[float], tuple[float, float]]]:
    """A map fitted to the live levels, to command the identification step."""

    def fit(levels: list[tuple[float, float]]) -> Callable[[float], tuple[float, float]]:
        m, _, _ = fit_compartment([Level(u, th, True) for u, th in levels], cfg, name, [])

        def to_duty(torque_nm: float) -> tuple[float, float]:
            u = m.duty(min(torque_nm, cfg.step_fraction * m.torque_max_nm))
            return (u, 0.0) if name == "A" else (0.0, u)

        return to_duty

    return fit


class _PerCompartment:
    """Dispatches the interim fit by the compartment whose levels it gets."""

    def __init__(self, cfg: CalibrationConfig) -> None:
        self.cfg = cfg
        self.experiment: StepExperiment | None = None

    def __call__(self, levels: list[tuple[float, float]]) -> Callable[[float], tuple[float, float]]:
        assert self.experiment is not None
        name = next(c for c, lv in self.experiment.levels.items() if lv is levels)
        return _interim_map(self.cfg, name)(levels)


def calibrate(
    rig: Rig,
    cfg: CalibrationConfig,
    out_mcap: str | Path,
    rate_hz: float = SessionConfig.rate_hz,
    session_metadata: dict[str, Any] | None = None,
    on_progress: Callable[[SessionStats], None] | None = None,
    live: LiveServer | None = None,
) -> tuple[FitReport | None, SessionStats]:
    """Record the step experiment on ``rig`` into ``out_mcap`` and fit it (no report when a
    signal interrupted the experiment: ``stats.ended`` says so); ``live`` serves it as it
    happens (:mod:`skinlearn.record.live`)."""
    dispatch = _PerCompartment(cfg)
    experiment = StepExperiment(cfg, dispatch)
    dispatch.experiment = experiment
    meta = {"calibration_config": _as_dict(cfg), **(session_metadata or {})}
    stats = record(
        rig,
        experiment,
        out_mcap,
        SessionConfig(rate_hz=rate_hz),
        meta,
        on_progress=on_progress,
        live=live,
    )
    if stats.ended != "completed":  # a signal stopped it: nothing complete to fit
        return None, stats
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = fit_session(read_session(out_mcap), cfg)
    return report, stats


def _as_dict(cfg: CalibrationConfig) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(cfg)

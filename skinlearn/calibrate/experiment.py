"""The calibration's step experiment, as an actuation the recorder drives tick by tick.

For each compartment: vent and wait for rest; then step through ``levels`` PWM duties from low
to high, holding each until the mocap curvature is steady (or ``settle_s`` passes); vent and
wait for rest again. Then, through a map fitted to those levels, a torque step on each
compartment: rest, ``step_torque_nm`` for ``step_hold_s``, vent for ``step_hold_s``. Every
phase boundary is logged as an event whose message is JSON, so the analysis
(:mod:`skinlearn.calibrate.fit`) works from the recorded file alone — live and ``--from``
give the same result.

Steady state is decided from the signal: over the last ``window_s`` of valid curvature samples
the standard deviation is below ``steady_std_rad`` and the fitted slope below
``steady_slope_rad_s``, after at least ``min_settle_s``.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from skinlearn.calibrate.pwm_map import CompartmentMap, compartment_duty
from skinlearn.config import bounded, check_ranges
from skinlearn.record.session import Tick
from skinlearn.sim.chain import gravity_in_base


@dataclass(frozen=True)
class CalibrationConfig:
    """Settings of the step experiment and the fit.

    Attributes:
        compartments: which to calibrate ("A", "B" or both).
        levels: PWM levels per compartment, evenly spaced on [duty_min, duty_max]; ≥ 4 are
            needed above the dead zone for a cubic.
        duty_min / duty_max: the level range.
        settle_s: the longest a level is held waiting for steady state.
        min_settle_s: the shortest hold (the segment's time constant is ~0.2 s).
        window_s / steady_std_rad / steady_slope_rad_s: the steady-state test (mocap noise is
            ~0.1°; 0.25° std and 0.5°/s slope).
        rest_rad: below this |curvature| a vented segment counts as at rest (the friction band
            is ~0.2°).
        dead_zone_rad: levels that bend less than this are in the valve's dead zone.
        saturation_gain_fraction: levels past the knee where a step adds less than this
            fraction of the largest step are saturated and left out of the fit.
        k_nominal_nm_per_rad: the paper's nominal stiffness that turns curvature into torque.
        step_torque_nm: the identification step (the paper: a unit torque), capped at
            ``step_fraction`` of each compartment's calibrated range.
        step_hold_s: how long the step (and the vent after it) lasts.
        mounting / tilt_rad: "table" (the default: no gravity in the bending plane), "hanging"
            or "tilt" (plane vertical, base tangent ``tilt_rad`` from straight down), as in
            the twin and the controller; off the table the fit identifies the segments'
            gravity parameters m·g·L where the data hold them and takes G(q) out of every
            level's torque (:mod:`skinlearn.calibrate.gravity`).
        lengths_m: the segments' lengths, base to tip (only their ratios enter G's shape);
            empty: all the same length.
    """

    compartments: tuple[str, ...] = ("A", "B")
    levels: int = bounded(12, 4, 1000)
    duty_min: float = bounded(0.05, 0.0, 1.0)
    duty_max: float = bounded(1.0, 0.0, 1.0)
    settle_s: float = bounded(6.0, 0.0, 600.0, "s", open_lo=True)
    min_settle_s: float = 0.8
    window_s: float = 0.5
    steady_std_rad: float = math.radians(0.25)
    steady_slope_rad_s: float = math.radians(0.5)
    rest_rad: float = math.radians(1.0)
    dead_zone_rad: float = math.radians(0.6)
    saturation_gain_fraction: float = 0.4
    k_nominal_nm_per_rad: float = 1.0
    step_torque_nm: float = bounded(1.0, 0.0, 100.0, "Nm", open_lo=True)
    step_fraction: float = 0.8
    step_hold_s: float = 3.0
    mounting: str = "table"
    tilt_rad: float = bounded(0.0, -2 * math.pi, 2 * math.pi, "rad")
    lengths_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        gravity_in_base(self.mounting, self.tilt_rad)  # names a bad mounting
        if any(not 0 < x <= 10 for x in self.lengths_m):
            raise ValueError(f"lengths_m must be lengths within (0, 10] m, got {self.lengths_m}")
        if self.levels < 4:
            raise ValueError(f"need at least 4 levels for a cubic fit, got {self.levels}")
        check_ranges(self)
        if not 0 <= self.duty_min < self.duty_max <= 1:
            raise ValueError("need 0 <= duty_min < duty_max <= 1")
        if not set(self.compartments) <= {"A", "B"} or not self.compartments:
            raise ValueError("compartments must be A and/or B")

    def level_duties(self) -> list[float]:
        return [float(u) for u in np.linspace(self.duty_min, self.duty_max, self.levels)]

    @property
    def max_duration_s(self) -> float:
        per_comp = (self.levels + 2) * self.settle_s + 2 * (self.settle_s + 2 * self.step_hold_s)
        return per_comp * len(self.compartments) + 1.0


class SteadyDetector:
    """Is a signal steady? std and least-squares slope over a sliding time window."""

    def __init__(self, window_s: float, std_limit: float, slope_limit: float) -> None:
        self.window_s, self.std_limit, self.slope_limit = window_s, std_limit, slope_limit
        self.samples: deque[tuple[float, float]] = deque()

    def reset(self) -> None:
        self.samples.clear()

    def add(self, t_s: float, value: float) -> None:
        self.samples.append((t_s, value))
        while self.samples and self.samples[0][0] < t_s - self.window_s:
            self.samples.popleft()

    def steady(self) -> bool:
        if len(self.samples) < 8 or self.samples[-1][0] - self.samples[0][0] < 0.9 * self.window_s:
            return False
        t, v = np.array(self.samples).T
        slope = np.polyfit(t - t[0], v, 1)[0]
        return bool(np.std(v) < self.std_limit and abs(slope) < self.slope_limit)

    def mean(self) -> float:
        return float(np.mean([v for _, v in self.samples])) if self.samples else math.nan


class StepExperiment:
    """The experiment as an :class:`~skinlearn.record.session.ActuationPolicy`.

    ``fit_levels(compartment, levels)`` fits the measured (duty, curvature) levels of one
    compartment into the map that commands its identification step (the analysis refits from
    the file at the end).
    """

    def __init__(
        self,
        cfg: CalibrationConfig,
        fit_levels: Callable[[str, list[tuple[float, float]]], CompartmentMap],
    ) -> None:
        self.cfg = cfg
        self.duration_s = cfg.max_duration_s
        self.warmup_end_s = 0.0
        self._fit_levels = fit_levels
        self._steps = self._plan()
        self._i = 0
        self._phase_start = 0.0
        self._detector = SteadyDetector(cfg.window_s, cfg.steady_std_rad, cfg.steady_slope_rad_s)
        self.levels: dict[str, list[tuple[float, float]]] = {c: [] for c in cfg.compartments}
        self._step_duty: dict[str, tuple[float, float]] = {}

    def _plan(self) -> list[tuple[str, str, float]]:
        """(kind, compartment, duty) phases in order."""
        plan: list[tuple[str, str, float]] = []
        for c in self.cfg.compartments:
            plan.append(("rest", c, 0.0))
            plan += [("level", c, u) for u in self.cfg.level_duties()]
            plan.append(("rest", c, 0.0))
        for c in self.cfg.compartments:
            plan += [("step_rest", c, 0.0), ("step", c, 0.0), ("step_vent", c, 0.0)]
        return plan

    def _log(self, obs: Tick, kind: str, **data: object) -> None:
        obs.events.append((kind, json.dumps(data)))

    def command(self, t_s: float, obs: Tick) -> tuple[float, float] | None:
        cfg = self.cfg
        if self._i >= len(self._steps):
            return None
        kind, comp, duty = self._steps[self._i]
        elapsed = t_s - self._phase_start
        if obs.curvature_valid:
            self._detector.add(t_s, obs.curvature_rad)
        if kind in ("rest", "step_rest"):
            # tilted, the vented robot sags under its weight: rest is steady, not straight
            straight = abs(self._detector.mean()) < cfg.rest_rad or cfg.mounting == "tilt"
            settled = self._detector.steady() and straight
            done = (elapsed >= cfg.min_settle_s and settled) or elapsed >= cfg.settle_s
        elif kind == "level":
            settled = elapsed >= cfg.min_settle_s and self._detector.steady()
            done = settled or elapsed >= cfg.settle_s
        else:  # step, step_vent: fixed holds
            done = elapsed >= cfg.step_hold_s
            settled = True
        if done:
            self._finish_phase(t_s, obs, kind, comp, duty, settled)
            self._i += 1
            self._phase_start = t_s
            self._detector.reset()
            if self._i >= len(self._steps):
                return None
            kind, comp, duty = self._steps[self._i]
            self._start_phase(t_s, obs, kind, comp)
        return self._current_duty()

    def _current_duty(self) -> tuple[float, float]:
        kind, comp, duty = self._steps[self._i]
        if kind == "level":
            return compartment_duty(comp, duty)
        if kind == "step":
            return self._step_duty[comp]
        return (0.0, 0.0)

    def _start_phase(self, t_s: float, obs: Tick, kind: str, comp: str) -> None:
        if kind == "step":
            m = self._fit_levels(comp, self.levels[comp])
            torque = min(self.cfg.step_torque_nm, self.cfg.step_fraction * m.torque_max_nm)
            self._step_duty[comp] = duty = compartment_duty(comp, m.duty(torque))
            self._log(obs, "calib_step_start", compartment=comp, t_s=t_s, duty=list(duty))

    def _finish_phase(
        self, t_s: float, obs: Tick, kind: str, comp: str, duty: float, settled: bool
    ) -> None:
        if kind == "level":
            theta = self._detector.mean()
            self.levels[comp].append((duty, theta))
            self._log(
                obs,
                "calib_level",
                compartment=comp,
                duty=duty,
                t_start_s=self._phase_start,
                t_end_s=t_s,
                window_s=self.cfg.window_s,
                settled=settled,
                theta_rad=theta,
            )
        elif kind == "step":
            self._log(obs, "calib_step_end", compartment=comp, t_s=t_s)
        elif kind == "step_vent":
            self._log(obs, "calib_vent_end", compartment=comp, t_s=t_s)
        elif not settled:
            self._log(
                obs,
                "calib_warning",
                compartment=comp,
                t_s=t_s,
                message="the segment did not come to rest after venting",
            )

"""Actuation patterns: piecewise-constant PWM schedules for compartments A and B.

The paper's training data (sources §1):

- ``uni``: compartment A only, a random level held for about a second (hold times uniform in
  ``[hold_min_s, hold_max_s]``);
- ``bi``: A or B (one compartment at a time, as the torque sign picks), switching at a rate
  that varies between ``rate_min_hz`` and ``rate_max_hz`` (each hold lasts 1/rate, the rate
  drawn per hold);
- ``steps``: a staircase of ``levels`` evenly spaced levels on one compartment, each held for
  ``hold_max_s``, with venting in between (for calibration);

each optionally preceded by the warm-up: two cycles of inflating and deflating each
compartment for ``warmup_interval_s`` (5 s in the paper), which removes the skins' first-cycle
effect. Every pattern is a pure function of its config and seed.

A robot of n segments (2n compartments A1, B1, A2, B2, …) gets one such schedule per segment,
side by side (:class:`SegmentSchedules`, :func:`generate_segments`): segment i's from seed
``seed + i·SEGMENT_SEED_STRIDE``, so that the segments move independently (an estimator must
tell their bending apart) and segment 1's is the single-segment schedule of the same seed.
"""

from __future__ import annotations

import bisect
import csv
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from skinlearn.config import ConfigError, bounded, check_ranges

PatternKind = Literal["uni", "bi", "steps"]

# The paper's tick rate for each pattern's sessions (sources §1): 85 Hz uni, 60 Hz bi.
PAPER_RATE_HZ: dict[str, float] = {"uni": 85.0, "bi": 60.0, "steps": 85.0}
# The paper's lengths of the random part: 110 s uni (150 s with the warm-up), 257 s bi
# (7 such sessions make the 30 min of bi data).
PAPER_DURATION_S: dict[str, float] = {"uni": 110.0, "bi": 257.0, "steps": 257.0}
MAX_DURATION_S = 24 * 3600.0  # a session is at most a day long
SEED_MAX = 2**32 - 1  # seeds are 32-bit, as numpy's legacy generators and torch accept


@dataclass(frozen=True)
class PatternConfig:
    """Parameters of a generated pattern (see the module docstring).

    Attributes:
        kind: "uni", "bi" or "steps".
        duration_s: length of the random part (after the warm-up).
        seed: seeds the random levels and hold times.
        level_min / level_max: PWM duty range of the random levels.
        hold_min_s / hold_max_s: hold-time range for ``uni`` (about 1 s in the paper).
        rate_min_hz / rate_max_hz: switching-rate range for ``bi`` (1–4 Hz in the paper).
        off_fraction: share of holds in which the active compartment vents (level 0).
        levels: number of staircase levels for ``steps``; compartment: "A" or "B" for
            ``steps``.
        warmup: whether to prepend the warm-up cycles; warmup_interval_s: 5 s in the paper;
            warmup_duty: the duty used to inflate.
    """

    kind: PatternKind = "uni"
    duration_s: float = bounded(150.0, 0.0, MAX_DURATION_S, "s", open_lo=True)
    seed: int = bounded(0, 0, SEED_MAX)
    level_min: float = bounded(0.0, 0.0, 1.0)
    level_max: float = bounded(1.0, 0.0, 1.0)
    hold_min_s: float = bounded(0.6, 0.05, 60.0, "s")
    hold_max_s: float = bounded(1.4, 0.05, 60.0, "s")
    rate_min_hz: float = bounded(1.0, 0.01, 20.0, "Hz")
    rate_max_hz: float = bounded(4.0, 0.01, 20.0, "Hz")
    off_fraction: float = bounded(0.15, 0.0, 1.0)
    levels: int = bounded(8, 1, 1000)
    compartment: Literal["A", "B"] = "A"
    warmup: bool = True
    warmup_interval_s: float = bounded(5.0, 0.0, 60.0, "s", open_lo=True)
    warmup_duty: float = bounded(1.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        if not 0 <= self.level_min <= self.level_max <= 1:
            raise ValueError("need 0 <= level_min <= level_max <= 1")
        if not 0 < self.hold_min_s <= self.hold_max_s:
            raise ValueError("need 0 < hold_min_s <= hold_max_s")
        if not 0 < self.rate_min_hz <= self.rate_max_hz:
            raise ValueError("need 0 < rate_min_hz <= rate_max_hz")


@dataclass(frozen=True)
class Schedule:
    """A piecewise-constant duty schedule: from ``times_s[i]`` the duties are ``duty[i]``.

    ``warmup_end_s`` is where the warm-up ends (0 without one); the schedule ends at
    ``duration_s`` with both compartments vented.
    """

    times_s: tuple[float, ...]
    duty: tuple[tuple[float, float], ...]
    duration_s: float
    warmup_end_s: float = 0.0
    description: dict[str, str] = field(default_factory=dict)

    def command(self, t_s: float, obs: object = None) -> tuple[float, float] | None:
        """The recorder's hook: the schedule's duties, None once it has ended."""
        return None if t_s >= self.duration_s else self.at(t_s)

    def at(self, t_s: float) -> tuple[float, float]:
        """Duties (A, B) commanded at time ``t_s`` (vented before 0 and after the end)."""
        if t_s < 0 or t_s >= self.duration_s:
            return (0.0, 0.0)
        i = bisect.bisect_right(self.times_s, t_s) - 1
        return self.duty[i]


def warmup_steps(interval_s: float, duty: float) -> list[tuple[float, float, float]]:
    """Two inflate/deflate cycles of A, then of B: (start time, duty A, duty B) steps."""
    steps: list[tuple[float, float, float]] = []
    t = 0.0
    for on in [(duty, 0.0)] * 2 + [(0.0, duty)] * 2:
        steps += [(t, *on), (t + interval_s, 0.0, 0.0)]
        t += 2 * interval_s
    return steps


def generate(cfg: PatternConfig) -> Schedule:
    """The schedule for ``cfg``: warm-up (optional) followed by ``duration_s`` of pattern."""
    rng = np.random.default_rng(cfg.seed)
    steps: list[tuple[float, float, float]] = []
    t0 = 0.0
    if cfg.warmup:
        steps = warmup_steps(cfg.warmup_interval_s, cfg.warmup_duty)
        t0 = 4 * 2 * cfg.warmup_interval_s
    t = 0.0
    if cfg.kind == "steps":
        hold = cfg.hold_max_s
        levels = np.linspace(cfg.level_min, cfg.level_max, cfg.levels)
        i = 0
        while t < cfg.duration_s:
            level = float(levels[i % len(levels)])
            duty = (level, 0.0) if cfg.compartment == "A" else (0.0, level)
            steps.append((t0 + t, *duty))
            steps.append((t0 + t + hold, 0.0, 0.0))
            t += 2 * hold
            i += 1
    else:
        while t < cfg.duration_s:
            if cfg.kind == "uni":
                hold = float(rng.uniform(cfg.hold_min_s, cfg.hold_max_s))
                compartment = 0
            else:
                hold = 1.0 / float(rng.uniform(cfg.rate_min_hz, cfg.rate_max_hz))
                compartment = int(rng.integers(0, 2))
            level = float(rng.uniform(cfg.level_min, cfg.level_max))
            if rng.random() < cfg.off_fraction:
                level = 0.0
            duty = (level, 0.0) if compartment == 0 else (0.0, level)
            steps.append((t0 + t, *duty))
            t += hold
    return Schedule(
        times_s=tuple(s[0] for s in steps),
        duty=tuple((s[1], s[2]) for s in steps),
        duration_s=t0 + cfg.duration_s,
        warmup_end_s=t0,
        description={"kind": cfg.kind, "seed": str(cfg.seed)},
    )


#: segment i's pattern seed is ``seed + i · SEGMENT_SEED_STRIDE`` (mod 2³²)
SEGMENT_SEED_STRIDE = 1_000_003


@dataclass(frozen=True)
class SegmentSchedules:
    """One :class:`Schedule` per segment, side by side: the duties (A1, B1, A2, B2, …). Ends
    when the longest ends; each segment vents after its own end."""

    segments: tuple[Schedule, ...]

    @property
    def duration_s(self) -> float:
        return max(s.duration_s for s in self.segments)

    @property
    def warmup_end_s(self) -> float:
        return max(s.warmup_end_s for s in self.segments)

    @property
    def description(self) -> dict[str, str]:
        return {**self.segments[0].description, "segments": str(len(self.segments))}

    def command(self, t_s: float, obs: object = None) -> tuple[float, ...] | None:
        """The recorder's hook: every segment's duties, None once the last has ended."""
        return None if t_s >= self.duration_s else self.at(t_s)

    def at(self, t_s: float) -> tuple[float, ...]:
        return tuple(d for s in self.segments for d in s.at(t_s))


def generate_segments(cfg: PatternConfig, segments: int) -> Schedule | SegmentSchedules:
    """``cfg``'s pattern on each of ``segments`` segments (segment i from seed
    ``cfg.seed + i·SEGMENT_SEED_STRIDE``); one segment: :func:`generate` of ``cfg``."""
    if segments < 1:
        raise ValueError(f"segments must be >= 1, got {segments}")
    if segments == 1:
        return generate(cfg)
    return SegmentSchedules(
        tuple(
            generate(replace(cfg, seed=(cfg.seed + i * SEGMENT_SEED_STRIDE) % (SEED_MAX + 1)))
            for i in range(segments)
        )
    )


def from_csv(path: str | Path) -> Schedule:
    """A schedule from a CSV file with columns ``t_s``, ``duty_a``, ``duty_b`` (duty in
    [0, 1], times increasing from 0). The last row's time ends the schedule."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            missing = {"t_s", "duty_a", "duty_b"} - set(reader.fieldnames or [])
            if missing:
                raise ConfigError(f"{path}: missing column(s) {', '.join(sorted(missing))}")
            rows = []
            for line, row in enumerate(reader, start=2):
                try:
                    rows.append((float(row["t_s"]), float(row["duty_a"]), float(row["duty_b"])))
                except (TypeError, ValueError) as e:
                    raise ConfigError(f"{path}:{line}: not a number ({e})") from e
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: no such file") from e
    if len(rows) < 2:
        raise ConfigError(f"{path}: need at least two rows (the last one ends the schedule)")
    for (t_a, *_), (t_b, *_), line in zip(rows, rows[1:], range(3, len(rows) + 3), strict=False):
        if t_b <= t_a:
            raise ConfigError(f"{path}:{line}: t_s must increase")
    for line, (_, a, b) in enumerate(rows, start=2):
        if not (0 <= a <= 1 and 0 <= b <= 1):
            raise ConfigError(f"{path}:{line}: duty must be within [0, 1]")
    return Schedule(
        times_s=tuple(r[0] for r in rows[:-1]),
        duty=tuple((r[1], r[2]) for r in rows[:-1]),
        duration_s=rows[-1][0],
        description={"kind": "csv", "file": str(path)},
    )

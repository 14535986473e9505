"""A recorded twin session as arrays, for its figure (``skinlearn sim run``) and for tests."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from skinlearn.record.inspect import read_session
from skinlearn.sim.plot import SessionTrace


def session_trace(path: str | Path, warmup_end_s: float = 0.0) -> SessionTrace:
    """The arrays of a recorded twin session, times from its first tick."""
    src = read_session(path)
    ticks = src.decoded("/tick")
    t0 = ticks[0][2]["scheduled_ns"] if ticks else 0
    pwm = [m for _, _, m in src.decoded("/pwm") if m["tick"] >= 0]
    truth = [(t, m) for t, _, m in src.decoded("/twin/truth")]
    skin = src.decoded("/skin")
    curv = src.decoded("/curvature")
    skin_metadata = next(c.metadata for c in src.channels.values() if c.topic == "/skin")
    return SessionTrace(
        tick_t=np.array([(t - t0) * 1e-9 for t, _ in truth]),
        tick_duty=np.array([m["duty"] for m in pwm], dtype=float).reshape(-1, 2),
        tick_q=np.array([m["curvature_rad"] for _, m in truth], dtype=float),
        tick_pressure_kpa=np.array([m["pressure_kpa"] for _, m in truth]).reshape(-1, 2),
        skin_t=np.array([(t - t0) * 1e-9 for t, _, _ in skin]),
        skin_adc=np.array([m["adc"] for _, _, m in skin], dtype=int),
        skin_channels=tuple(skin_metadata["channels"].split(",")),
        mocap_t=np.array([(t - t0) * 1e-9 for t, _, _ in curv]),
        mocap_q=np.array(
            [c["curvature_rad"] if c["valid"] else math.nan for _, _, c in curv], dtype=float
        ),
        warmup_end_s=warmup_end_s,
    )

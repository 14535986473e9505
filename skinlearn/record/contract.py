"""The train/deploy contract: what the curvature estimator is given at a control tick.

A tick k reads the rig, then commands its duty. Its features are

- ``pwm_<compartment>``: the duty *in force* while the tick's sensors were read — tick k−1's
  command (the newest command of an earlier tick; 0 before any), duty in [0, 1];
- ``skin_<skin>``: the newest skin frame the tick read — the frame whose sequence number the
  tick logged as ``/tick``'s ``skin_seq`` — in raw ADC counts.

The controller calls :func:`features` once per tick; the dataset build states the same rule
over a whole session with :func:`duty_in_force`, :func:`skin_frame_of_tick` and
:func:`feature_matrix`, from what ``/tick`` and ``/pwm`` logged (nothing re-derived from
times). Both map feature names to sources with :func:`feature_sources`. numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from skinlearn.config import ConfigError

Source = tuple[Literal["pwm", "skin"], int]

#: A skin frame number is a u16: it recurs every 65,536 frames (4.4 min at 250 Hz). A frame
#: with the tick's number received this close to the tick is the one it read.
MATCH_WINDOW_NS = 10_000_000_000
_TIME_BITS = 46
_TIME_MASK = (1 << _TIME_BITS) - 1


class ContractError(ConfigError):
    """Features that the rig or the recording cannot provide."""


def feature_sources(
    features: Sequence[str], compartments: Sequence[str], skin_channels: Sequence[str]
) -> list[Source]:
    """Where each feature comes from: ``("pwm", i)`` — the duty in force of compartment i —
    or ``("skin", j)`` — ADC channel j of the newest skin frame.

    Names are ``pwm_<compartment>`` and ``skin_<skin>`` (case-insensitive), as in the dataset
    table (``skinlearn.data.schema``)."""
    comp = [c.lower() for c in compartments]
    skins = [c.lower() for c in skin_channels]
    out: list[Source] = []
    for f in features:
        kind, _, name = f.lower().partition("_")
        if kind == "pwm" and name in comp:
            out.append(("pwm", comp.index(name)))
        elif kind == "skin" and name in skins:
            out.append(("skin", skins.index(name)))
        else:
            raise ContractError(
                f"feature {f!r} is not one this rig provides (compartments "
                f"{', '.join(compartments)}; skin channels {', '.join(skin_channels)})"
            )
    return out


def features(
    previous_duty: Sequence[float], skin_adc: Sequence[int], sources: Sequence[Source]
) -> list[float]:
    """The feature vector of one tick: ``previous_duty`` is the previous tick's command (the
    duty in force), ``skin_adc`` the ADC counts of the newest skin frame the tick read."""
    return [float(previous_duty[i]) if kind == "pwm" else float(skin_adc[i]) for kind, i in sources]


def feature_matrix(duty: np.ndarray, skin_adc: np.ndarray, sources: Sequence[Source]) -> np.ndarray:
    """:func:`features` for many ticks: row k from ``duty[k]`` (the duty in force at tick k,
    from :func:`duty_in_force`) and ``skin_adc[k]`` (the frame tick k read). float64 (n, F)."""
    cols = [duty[:, i] if kind == "pwm" else skin_adc[:, i] for kind, i in sources]
    n = len(duty)
    return np.stack(cols, axis=1).astype(np.float64) if cols else np.zeros((n, 0))


def duty_in_force(
    ticks: np.ndarray, command_ticks: np.ndarray, command_duty: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The duty in force at each of ``ticks`` (tick numbers): the newest command sent by an
    earlier tick — tick k−1's — and whether that is known: tick k−1's command is among the
    commands, or k is tick 0 (vented before the session, duty 0). Where tick k−1's command is
    missing (lost with a damaged record) the newest earlier one is returned, flagged unknown.
    Commands of tick −1 (the vent on exit) are no tick's. Returns float64
    (len(ticks), compartments) and a bool mask."""
    ct = np.asarray(command_ticks, dtype=np.int64)
    cd = np.asarray(command_duty, dtype=np.float64)  # (commands, compartments)
    k = np.asarray(ticks, dtype=np.int64)
    own = ct >= 0
    ct, cd = ct[own], cd[own]
    order = np.argsort(ct, kind="stable")
    ct, cd = ct[order], cd[order]
    j = np.searchsorted(ct, k, side="left") - 1
    before = j >= 0
    known = np.where(before, ct[np.maximum(j, 0)] == k - 1, k == 0) if len(ct) else k == 0
    if len(ct) == 0:
        return np.zeros((len(k), cd.shape[1])), known
    return np.where(before[:, None], cd[np.maximum(j, 0)], 0.0), known


def skin_frame_of_tick(
    tick_skin_seq: np.ndarray,
    tick_log_ns: np.ndarray,
    frame_seq: np.ndarray,
    frame_log_ns: np.ndarray,
    window_ns: int = MATCH_WINDOW_NS,
) -> np.ndarray:
    """Index (into the frames) of the skin frame each tick read: the frame numbered as the
    tick's logged ``skin_seq`` received nearest the tick's log time, within ``window_ns``.
    −1 where the tick read none yet (``skin_seq`` −1) or that frame is not among ``frame_*``
    (lost with a damaged record)."""
    tseq = np.asarray(tick_skin_seq, dtype=np.int64)
    tlog = np.asarray(tick_log_ns, dtype=np.int64)
    fseq = np.asarray(frame_seq, dtype=np.int64)
    flog = np.asarray(frame_log_ns, dtype=np.int64)
    out = np.full(len(tseq), -1, dtype=np.int64)
    if len(fseq) == 0 or len(tseq) == 0:
        return out
    # one sorted key per frame: number in the high bits, receive time (from the earliest
    # time, < 2⁴⁶ ns = 19.5 h) in the low ones
    base = min(int(flog.min()), int(tlog.min()))
    if max(int(flog.max()), int(tlog.max())) - base >= 1 << _TIME_BITS:
        raise ContractError("a session longer than 19.5 hours: skin frames cannot be matched")
    keys = fseq << _TIME_BITS | (flog - base)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    k = np.searchsorted(keys, np.maximum(tseq, 0) << _TIME_BITS | (tlog - base))
    best_dt = np.full(len(tseq), window_ns + 1, dtype=np.int64)
    for cand in (k - 1, k):  # the frames of the tick's number received just before and after
        c = np.clip(cand, 0, len(keys) - 1)
        same = (cand >= 0) & (cand < len(keys)) & (keys[c] >> _TIME_BITS == tseq) & (tseq >= 0)
        dt = np.abs((keys[c] & _TIME_MASK) + base - tlog)
        better = same & (dt < best_dt)
        out[better] = order[c[better]]
        best_dt[better] = dt[better]
    return out

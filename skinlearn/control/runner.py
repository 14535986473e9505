"""The controller: estimate the curvature from the skins and track a reference.

:class:`ControlPolicy` is the adaptive controller as a policy of the session engine
(:mod:`skinlearn.record.session`), which owns the rest of the life cycle (connect, the
drift-free schedule, frame intake, the skin watchdog, logging, signals, the vent). A tick of
the policy, in this order:

0. *before its deadline* (``prewarm_lead_s``, 0.5 ms), after the engine has taken the frames
   that are already here: run the estimator, the law and the torque map once on the previous
   inputs and discard the results — the law is pure and the estimator's state is not
   advanced — so that the tick runs with warmer caches;
1. estimate: the model gets the features of the train/deploy contract
   (:func:`skinlearn.record.contract.features`: the newest skin frame's ADC counts and the duty
   *in force*, the command of the previous tick) → q̂; q̂̇ = q̇_d + the filtered derivative of
   q̂ − q_d (or of q̂ itself, ``qdot_of = "estimate"``);
2. safety: finite estimate, curvature limit (:class:`~skinlearn.control.safety.Watchdog`); a
   fault ends the session, and the engine vents at once;
3. the law: warm-up ticks play the open-loop warm-up cycles; tracking ticks run Slotine–Li on
   the tabulated reference → τ → (duty A, duty B) through the calibration (the sign picks the
   compartment, the other vents); the engine sends it through ``Rig.set_pwm`` (the one clamp);
4. after the command: one row of the history table and the tick's ``/control`` message, which
   the session log encodes off the tick.

:func:`run_trajectory` runs a session with it and computes tracking and estimation RMSE
against motion capture (and against the twin's truth on the twin) and the figure pair.

This module and everything it imports run without torch (numpy, onnxruntime, pyserial, mcap).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from skinlearn.calibrate.pwm_map import Calibration
from skinlearn.control import schema as cschema
from skinlearn.control.actuation import TorqueToDuty
from skinlearn.control.adaptive import AdaptiveState, Reference, SlotineLi
from skinlearn.control.bundle import calibration_file
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import Estimator, prewarm
from skinlearn.control.filters import FilteredDerivative
from skinlearn.control.safety import Watchdog, log
from skinlearn.control.trajectory import Segments, Trajectory, tabulate
from skinlearn.kinematics import segment_curvatures
from skinlearn.record.contract import Source, feature_sources, features
from skinlearn.record.patterns import warmup_steps
from skinlearn.record.session import (
    Message,
    Policy,
    Session,
    SessionConfig,
    SessionStats,
    Tick,
    run_session,
)
from skinlearn.rig.base import Rig

if TYPE_CHECKING:
    from skinlearn.record.live import LiveServer

FIRST_SKIN_TIMEOUT_S = 0.5

# Columns of the per-tick history table (float64), per segment: hist[tick, segment, column].
Q_REF, Q_HAT, QD_HAT, Q_TRUE, TAU, SAT, DUTY_A, DUTY_B, TH0, TH1, TH2, SIGMA = range(12)


@dataclass
class SegmentFigures:
    """One segment's figures (degrees; NaN where there was nothing to compare)."""

    rmse_tracking_mocap_deg: float = math.nan
    rmse_estimation_mocap_deg: float = math.nan
    rmse_tracking_truth_deg: float = math.nan
    rmse_estimation_truth_deg: float = math.nan
    max_abs_tracking_error_deg: float = math.nan


@dataclass
class RunResult:
    """Figures of a control session (RMSE in degrees, over every segment together; NaN where
    there was nothing to compare); ``segments`` holds each segment's, ``theta_*`` Θ̂ (three
    per segment); ``session`` holds the engine's (ticks, timing, streams, how it ended)."""

    session: SessionStats
    trajectory: str = ""
    rate_hz: float = 0.0
    duration_s: float = 0.0
    warmup_ticks: int = 0
    rmse_tracking_mocap_deg: float = math.nan
    rmse_estimation_mocap_deg: float = math.nan
    rmse_tracking_truth_deg: float = math.nan
    rmse_estimation_truth_deg: float = math.nan
    max_abs_tracking_error_deg: float = math.nan
    theta_final: tuple[float, ...] = (math.nan, math.nan, math.nan)
    theta_min: tuple[float, ...] = (math.nan, math.nan, math.nan)
    theta_max: tuple[float, ...] = (math.nan, math.nan, math.nan)
    saturated_fraction: float = 0.0
    segments: list[SegmentFigures] = field(default_factory=list)
    sigma_median_deg: float = math.nan  # the estimator's σ̂ over the ticks run (NaN: none)
    sigma_max_deg: float = math.nan
    figures: list[str] = field(default_factory=list)

    def control_figures(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("session")
        return d

    def as_dict(self) -> dict[str, Any]:
        return {**self.session.as_dict(), **self.control_figures()}


def _calibrations(calibration: Calibration | Sequence[Calibration], n: int) -> list[Calibration]:
    cals = [calibration] if isinstance(calibration, Calibration) else list(calibration)
    if len(cals) == 1:
        cals = cals * n
    if len(cals) != n:
        raise ValueError(f"need one calibration, or one per segment ({n}); got {len(cals)}")
    return cals


def initial_theta(cfg: ControllerConfig, cals: Sequence[Calibration]) -> tuple[float, ...]:
    """Θ̂(0), (m·L², K, D) per segment: ``cfg.theta0`` for every segment, except that off a
    table each segment's m·L² starts from the gravity parameter m·g·L a calibration
    identified for it (:class:`~skinlearn.calibrate.pwm_map.GravityFit`: β·L/|g|; the first
    calibration that holds it), so that the gravity column starts from it."""
    n = cfg.n_segments
    theta = list(cfg.theta0) * n
    gx, gy = cfg.chain().gravity
    g = math.hypot(gx, gy)
    if g == 0.0:
        return tuple(theta)
    for i in range(n):
        for cal in cals:
            grav = cal.gravity
            if grav is not None and grav.mounting == cfg.mounting:
                m_l2 = grav.mass_l2(i, cfg.lengths_m[i], g)
                if math.isfinite(m_l2):
                    theta[3 * i] = m_l2
                    break
    return tuple(theta)


def _per_segment_sigma(sigma: float | Sequence[float] | None, n: int) -> tuple[float, ...] | None:
    """The estimator's σ̂ (rad) as one value per segment: None without one; a single value (a
    single-target ensemble) stands for every segment."""
    if sigma is None:
        return None
    if isinstance(sigma, float | int):
        return (float(sigma),) * n
    out = tuple(float(x) for x in sigma)
    if len(out) != n:
        raise ValueError(f"the estimator gave {len(out)} σ̂ values for {n} segments")
    return out


class ControlPolicy(Policy):
    """The adaptive controller as a session policy, for n segments (``cfg.lengths_m``).

    Args:
        estimator: anything with ``features`` and ``step(x) -> q̂`` (rad: a float for one
            segment, else one per segment); an optional ``prewarm()`` that does not change its
            state; an optional ``observe(q, valid)`` that is given each mocap frame's
            per-segment curvatures (:class:`~skinlearn.control.estimator.MocapFeedback`).
        calibration: the torque → PWM map, one for every segment or one per segment.
        cfg: the controller's configuration.
        reference: ``(t, q, q̇, q̈)`` tabulated at the tick times (``trajectory.tabulate``:
            (time × segment) arrays).
        rate_hz: the tick rate.

    The history of every tick is in ``hist`` (tick × segment × the columns ``Q_REF`` …
    ``SIGMA``); ``h_*`` are views (tick × segment); motion capture by capture time in
    ``m_t_ns``, ``m_q`` (one tuple per frame), ``m_valid``.
    """

    topics = (cschema.CONTROL,)

    def __init__(
        self,
        estimator: Estimator,
        calibration: Calibration | Sequence[Calibration],
        cfg: ControllerConfig,
        reference: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        rate_hz: float,
    ) -> None:
        self.estimator, self.cfg = estimator, cfg
        self.n_seg = n_seg = cfg.n_segments
        self.calibrations = cals = _calibrations(calibration, n_seg)
        self.dt_s = 1.0 / rate_hz
        self.law = SlotineLi.from_config(cfg, [c.torque_range_nm for c in cals])
        self.state: AdaptiveState = self.law.initial_state(initial_theta(cfg, cals))
        self.duty_for_torque = [TorqueToDuty(c) for c in cals]
        self.filters = [
            FilteredDerivative(cfg.qdot_cutoff_hz, self.dt_s, cfg.qdot_filter_order)
            for _ in range(n_seg)
        ]
        self.differentiate_error = cfg.qdot_of == "error"
        self._observe = getattr(estimator, "observe", None)
        t, q, qd, qdd = reference
        q, qd, qdd = (np.asarray(x, dtype=float).reshape(len(t), -1) for x in (q, qd, qdd))
        if q.shape[1] != n_seg:
            raise ValueError(f"the reference has {q.shape[1]} segments, the model {n_seg}")
        # Plain tuples per tick: the tick reads them without numpy.
        self._refs = [
            Reference(tuple(a), tuple(b), tuple(c))
            for a, b, c in zip(q.tolist(), qd.tolist(), qdd.tolist(), strict=True)
        ]
        steps = warmup_steps(cfg.warmup_interval_s, 1.0) if cfg.warmup else []
        self._warm_times = [s[0] for s in steps]
        self._warm_duty = [(s[1], s[2]) * n_seg for s in steps]
        self.n_warm = round(8 * cfg.warmup_interval_s * rate_hz) if cfg.warmup else 0
        self.n_ticks = n = self.n_warm + len(t)
        self.duration_s = n / rate_hz
        self.warmup_end_s = self.n_warm / rate_hz
        self.safety = Watchdog(cfg.curvature_limit_rad, cfg.sigma_limit_rad)
        self.sources: list[Source] = []
        self._bodies: tuple[str, ...] = ()
        self._normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
        nan_seg = (math.nan,) * n_seg
        self._no_ref = Reference(nan_seg, (0.0,) * n_seg, (0.0,) * n_seg)
        self._last_ref = Reference((0.0,) * n_seg, (0.0,) * n_seg, (0.0,) * n_seg)
        self._last_q: tuple[tuple[float, ...], tuple[float, ...]] = ((0.0,) * n_seg,) * 2
        self.ticks_done = 0
        # This tick's values, from command() to after().
        self._q_hat: tuple[float, ...] = nan_seg
        self._sigma: tuple[float, ...] | None = None
        self._qd_hat: tuple[float, ...] = nan_seg
        self._tau: tuple[float, ...] = nan_seg
        self._saturated: tuple[bool, ...] = (False,) * n_seg
        self._ref = self._no_ref
        self._mocap_q_valid: tuple[float, ...] | None = None
        # History: one row per tick, written once per tick.
        self.h_t_ns = np.zeros(n, dtype=np.int64)
        self.hist = np.full((n, n_seg, 12), np.nan)
        h = self.hist
        self.h_q_ref, self.h_q_hat, self.h_qd_hat = h[:, :, Q_REF], h[:, :, Q_HAT], h[:, :, QD_HAT]
        self.h_q_true, self.h_tau, self.h_sat = h[:, :, Q_TRUE], h[:, :, TAU], h[:, :, SAT]
        self.h_duty, self.h_theta = h[:, :, DUTY_A : DUTY_B + 1], h[:, :, TH0 : TH2 + 1]
        self.h_sigma = h[:, :, SIGMA]  # σ̂ (rad), NaN without one
        # Motion capture, by capture time (receipt minus the system's latency).
        self.m_t_ns: list[int] = []
        self.m_q: list[tuple[float, ...]] = []
        self.m_valid: list[bool] = []

    def start(self, rig: Rig, cfg: SessionConfig) -> None:
        info = rig.info
        if len(info.compartments) != 2 * self.n_seg:
            raise ValueError(
                f"the controller drives {2 * self.n_seg} compartments ({self.n_seg} segments); "
                f"the rig has {len(info.compartments)}"
            )
        bodies = info.ring_bodies
        if len(bodies) != self.n_seg + 1:
            raise ValueError(
                f"the controller needs {self.n_seg + 1} mocap bodies (base … tip); the rig "
                f"names {len(bodies)}: {', '.join(bodies)}"
            )
        self._bodies, self._normal = bodies, info.normal_in_base
        self.sources = feature_sources(
            self.estimator.features, info.compartments, info.skin_channels
        )
        rig.limit_duty(min(self.cfg.max_duty, *(c.max_duty for c in self.calibrations)))

    def metadata(self) -> dict[str, Any]:
        return {
            "kind": "control",
            "controller_config": dataclasses.asdict(self.cfg),
            "features": list(self.estimator.features),
            "segments": self.n_seg,
        }

    def _mocap_segments(
        self, frame: Any, q_engine: float, valid: bool
    ) -> tuple[tuple[float, ...], bool]:
        """Each segment's curvature from one mocap frame: the engine's for one segment (base
        to tip), else from consecutive ring bodies (all must be tracked)."""
        if self.n_seg == 1:
            return (q_engine,), valid
        bodies = [frame.body(name) for name in self._bodies]
        if any(b is None for b in bodies):
            return (math.nan,) * self.n_seg, False
        q = segment_curvatures([b.orientation for b in bodies], self._normal)
        return tuple(q), all(b.valid for b in bodies)

    # -- the tick ------------------------------------------------------------------------------
    def command(self, tick: Tick) -> Sequence[float]:
        j = tick.k
        n_seg = self.n_seg
        for m, q_eng, valid_eng in tick.mocaps:
            latency = m.latency_s if math.isfinite(m.latency_s) else 0.0
            q, valid = self._mocap_segments(m, q_eng, valid_eng)
            self.m_t_ns.append(m.host_time_ns - round(latency * 1e9))
            self.m_q.append(q)
            self.m_valid.append(valid)
            self._mocap_q_valid = q if valid else None
            if self._observe is not None:
                self._observe(q, valid)
        assert tick.skin is not None  # the session waits for the first frame
        est = self.estimator.step(features(tick.duty_in_force, tick.skin.adc, self.sources))
        q_hat = (float(est),) if isinstance(est, float | int) else tuple(est)
        if len(q_hat) != n_seg:
            raise ValueError(f"the estimator gave {len(q_hat)} curvatures for {n_seg} segments")
        sigma = self._sigma = _per_segment_sigma(getattr(self.estimator, "sigma", None), n_seg)
        k = j - self.n_warm
        ref = self._refs[k] if k >= 0 else self._no_ref
        if k < 0 or not self.differentiate_error:
            qd_hat = tuple(f.update(x) for f, x in zip(self.filters, q_hat, strict=True))
        else:
            # q̂̇ = q̇_d + d/dt(q̂ − q_d), filtered: the filter's delay acts on the error only.
            if k == 0:
                for f, x in zip(self.filters, ref.q, strict=True):
                    f.shift(-x)
            qd_hat = tuple(
                ref.qd[i] + self.filters[i].update(q_hat[i] - ref.q[i]) for i in range(n_seg)
            )
        self._q_hat, self._qd_hat = q_hat, qd_hat
        self._tau, self._saturated = (math.nan,) * n_seg, (False,) * n_seg
        self._ref = self._no_ref  # until a tracking tick sets one
        mocap = self._mocap_q_valid
        try:
            for i in range(n_seg):
                self.safety.check(
                    j,
                    q_hat[i],
                    qd_hat[i],
                    None if mocap is None else mocap[i],
                    None if sigma is None else sigma[i],
                    segment=i if n_seg > 1 else None,
                )
            if k < 0:
                w = bisect.bisect_right(self._warm_times, j * self.dt_s) - 1
                return self._warm_duty[w] if w >= 0 else (0.0,) * (2 * n_seg)
            self._ref = ref
            tau, self.state = self.law.step(self.state, q_hat, qd_hat, ref, self.dt_s)
            self._tau = tau
            for x in tau:
                self.safety.check_torque(j, x)
        except Exception:
            self._record(tick, (0.0,) * (2 * n_seg))
            raise
        duty: list[float] = []
        sat = []
        for i in range(n_seg):
            d, s_i = self.duty_for_torque[i](tau[i])
            duty.extend(d)
            sat.append(s_i)
        self._saturated = tuple(sat)
        self._last_ref, self._last_q = ref, (q_hat, qd_hat)
        return duty

    def after(self, tick: Tick, sent: tuple[float, ...]) -> Callable[[], list[Message]]:
        """Record the tick; return the function that builds its ``/control`` message on the
        log's thread, from the tick's values as they are now (the state and the reference are
        immutable)."""
        q_true = self._record(tick, sent)
        j, k, now, scheduled = tick.k, tick.k - self.n_warm, tick.now_ns, tick.scheduled_ns
        late_ns, command_ns, st, ref = tick.late_ns, tick.command_ns, self.state, self._ref
        q_hat, qd_hat, q_mocap, tau = self._q_hat, self._qd_hat, self._mocap_q_valid, self._tau
        saturated, sigma, n_seg, dt = self._saturated, self._sigma, self.n_seg, self.dt_s

        def message() -> list[Message]:
            tracking = k >= 0
            none: list[float | None] = [math.nan] * n_seg
            msg = cschema.ControlMsg(
                tick=j,
                phase="track" if tracking else "warmup",
                t_s=k * dt,
                q_ref_rad=list(ref.q) if tracking else [0.0] * n_seg,
                qd_ref_rad_s=list(ref.qd),
                qdd_ref_rad_s2=list(ref.qdd),
                q_hat_rad=list(q_hat),
                qd_hat_rad_s=list(qd_hat),
                q_mocap_rad=list[float | None](q_mocap) if q_mocap is not None else none,
                q_true_rad=list(q_true),
                q_err_rad=list[float | None](st.q_err) if tracking else none,
                s_rad_s=list[float | None](st.s) if tracking else none,
                tau_nm=list(tau),
                tau_model_nm=list[float | None](st.tau_model) if tracking else none,
                saturated=any(saturated),
                duty=list(sent),
                theta=list(st.theta),
                adapting=st.adapting if tracking else False,
                projected=st.projected if tracking else False,
                late_us=late_ns * 1e-3,
                command_us=command_ns * 1e-3,
                sigma_hat_rad=list[float | None](sigma) if sigma is not None else none,
            )
            return [(cschema.CONTROL.name, now, cschema.CONTROL.encode(msg), scheduled)]

        return message

    def _record(self, tick: Tick, duty: tuple[float, ...]) -> tuple[float, ...]:
        truth = tick.truth
        n_seg = self.n_seg
        qt = truth.get("curvatures_rad") if truth is not None else None
        q_true = tuple(qt) if isinstance(qt, list) and len(qt) == n_seg else (math.nan,) * n_seg
        j = tick.k
        tracking = j >= self.n_warm
        theta = self.state.theta
        self.h_t_ns[j] = tick.scheduled_ns
        row = self.hist[j]
        sigma = (math.nan,) * n_seg if self._sigma is None else self._sigma
        for i in range(n_seg):
            row[i] = (
                self._ref.q[i] if tracking else math.nan,
                self._q_hat[i],
                self._qd_hat[i],
                q_true[i],
                self._tau[i],
                self._saturated[i],
                duty[2 * i],
                duty[2 * i + 1],
                *theta[3 * i : 3 * i + 3],
                sigma[i],
            )
        self.ticks_done = j + 1
        return q_true

    def prewarm(self) -> None:
        """Run the tick's computations on the previous inputs and discard the results (the
        law is pure; the estimator's state is not advanced): warm caches for the tick."""
        prewarm(self.estimator)
        q, qd = self._last_q
        tau, _ = self.law.step(self.state, q, qd, self._last_ref, self.dt_s)
        for i, x in enumerate(tau):
            self.duty_for_torque[i](x)

    # -- figures -------------------------------------------------------------------------------
    def mocap_at_ticks(self, max_gap_s: float = 0.05) -> np.ndarray:
        """Motion-capture curvature interpolated to the tick times (tick × segment; NaN where
        tracking was lost or the bracketing valid frames are more than ``max_gap_s`` apart)."""
        n = self.ticks_done
        out = np.full((self.n_ticks, self.n_seg), np.nan)
        if not self.m_t_ns or n == 0:
            return out
        t = np.asarray(self.m_t_ns, dtype=np.int64)
        q = np.asarray(self.m_q, dtype=float).reshape(len(t), self.n_seg)
        ok = np.asarray(self.m_valid, dtype=bool) & np.isfinite(q).all(axis=1)
        if ok.sum() < 2:
            return out
        t, q = t[ok], q[ok]
        tick_t = self.h_t_ns[:n]
        i = np.clip(np.searchsorted(t, tick_t), 1, len(t) - 1)
        gap = (t[i] - t[i - 1]) * 1e-9
        inside = (tick_t >= t[0]) & (tick_t <= t[-1]) & (gap <= max_gap_s)
        for s in range(self.n_seg):
            vals = np.interp(tick_t.astype(float), t.astype(float), q[:, s])
            out[:n, s] = np.where(inside, vals, np.nan)
        return out


def _rms_deg(err: np.ndarray) -> float:
    err = err[np.isfinite(err)]
    return float(np.degrees(np.sqrt(np.mean(err**2)))) if len(err) else math.nan


def _max_deg(err: np.ndarray) -> float:
    err = err[np.isfinite(err)]
    return float(np.degrees(np.abs(err).max())) if len(err) else math.nan


def summarise(policy: ControlPolicy, result: RunResult) -> np.ndarray:
    """Fill ``result``'s figures from the policy's history; return mocap at the ticks."""
    n = policy.ticks_done
    track = slice(policy.n_warm, max(policy.n_warm, n))
    q_mocap = policy.mocap_at_ticks()
    q_ref, q_hat, q_true = policy.h_q_ref[track], policy.h_q_hat[track], policy.h_q_true[track]
    qm = q_mocap[track]
    pairs = {
        "rmse_tracking_mocap_deg": qm - q_ref,
        "rmse_estimation_mocap_deg": q_hat - qm,
        "rmse_tracking_truth_deg": q_true - q_ref,
        "rmse_estimation_truth_deg": q_hat - q_true,
    }

    def figures(s: int | slice) -> SegmentFigures:  # one segment's, or all of them together
        rmse = {name: _rms_deg(err[:, s]) for name, err in pairs.items()}
        return SegmentFigures(**rmse, max_abs_tracking_error_deg=_max_deg(qm[:, s] - q_ref[:, s]))

    for name, value in dataclasses.asdict(figures(slice(None))).items():
        setattr(result, name, value)
    result.segments = [figures(i) for i in range(policy.n_seg)]
    theta = policy.h_theta[track].reshape(track.stop - track.start, 3 * policy.n_seg)
    theta = theta[np.isfinite(theta).all(axis=1)]
    if len(theta):
        result.theta_final = policy.state.theta
        result.theta_min = tuple(float(x) for x in theta.min(axis=0))
        result.theta_max = tuple(float(x) for x in theta.max(axis=0))
    if track.stop > track.start:
        result.saturated_fraction = float(np.nanmean(policy.h_sat[track]))
    sigma = policy.h_sigma[:n].ravel()
    sigma = sigma[np.isfinite(sigma)]
    if len(sigma):
        result.sigma_median_deg = float(np.degrees(np.median(sigma)))
        result.sigma_max_deg = float(np.degrees(sigma.max()))
    return q_mocap


def set_realtime_priority(priority: int) -> int | None:
    """Put the calling thread under SCHED_FIFO at ``priority`` (Linux); return the previous
    policy to restore, or None where it is not possible (then nothing changes)."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return None
    try:
        previous = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        log.warning("real-time priority %d not granted (%s); running without", priority, e)
        return None
    return previous


def session_config(
    cfg: ControllerConfig, rate_hz: float, skin_rate_hz: float, on_mocap: bool = False
) -> SessionConfig:
    """The engine's settings for a control session: wait for the first skin frame (and, for
    an estimator that reads motion capture, ``on_mocap``, the first valid mocap frame), vent
    when the skins fall silent for more than ``(watchdog_ticks − 1)·T_tick + T_frame`` (the
    ``watchdog_ticks``-th tick after the first missing frame was due, while a single late
    frame does not trip it), go on without mocap."""
    frame_s = 1.0 / skin_rate_hz if skin_rate_hz > 0 else 0.0
    return SessionConfig(
        rate_hz=rate_hz,
        skin_timeout_s=(cfg.watchdog_ticks - 1) / rate_hz + frame_s,
        mocap_timeout_s=None,
        first_skin_timeout_s=FIRST_SKIN_TIMEOUT_S,
        first_mocap_timeout_s=FIRST_SKIN_TIMEOUT_S if on_mocap else None,
        prewarm_lead_s=cfg.prewarm_lead_s,
        spin_s=cfg.spin_s,
    )


def run_trajectory(
    rig: Rig,
    estimator: Estimator,
    calibration: Calibration | Sequence[Calibration],
    trajectory: Trajectory | Segments,
    cfg: ControllerConfig | None = None,
    duration_s: float | None = None,
    rate_hz: float | None = None,
    out: str | Path | None = None,
    figures: str | Path | None = None,
    metadata: dict[str, Any] | None = None,
    on_progress: Callable[[ControlPolicy], None] | None = None,
    progress_interval_s: float = 0.25,
    rt_priority: int = 0,
    live: LiveServer | None = None,
) -> RunResult:
    """Track ``trajectory`` on ``rig`` and return the session's figures.

    Args:
        duration_s: seconds of tracking (default: the trajectory's own, else 60 s).
        rate_hz: tick rate (default: ``cfg.rate_hz``, else the estimator's ``rate_hz``, else
            85 Hz).
        out: the MCAP file (None: no file).
        figures: path prefix of the PNGs (None: no figures).
        rt_priority: > 0 runs the ticks under SCHED_FIFO at this priority (Linux, where
            permitted); the log's writer thread keeps the normal policy.
        live: serve the session as it happens (:mod:`skinlearn.record.live`).

    A signal ends the session cleanly (``session.ended = "interrupted"``). A fault (a safety
    check, a device, the log) vents, finishes the file and raises
    :class:`~skinlearn.record.session.SessionFault`, whose ``result`` holds these figures.
    """
    from skinlearn.record.session import SessionFault

    cfg = cfg or ControllerConfig()
    rate = rate_hz or cfg.rate_hz or float(getattr(estimator, "rate_hz", SessionConfig.rate_hz))
    if duration_s is None:
        duration_s = trajectory.default_duration_s or 60.0
    reference = tabulate(trajectory, rate, duration_s, cfg.curvature_limit_rad)
    policy = ControlPolicy(estimator, calibration, cfg, reference, rate)
    result = RunResult(
        session=SessionStats(),
        trajectory=trajectory.name,
        rate_hz=rate,
        duration_s=duration_s,
        warmup_ticks=policy.n_warm,
    )
    q_mocap = np.full((policy.n_ticks, policy.n_seg), np.nan)  # tick × segment, as summarise

    def on_end(session: Session) -> dict[str, Any]:
        nonlocal q_mocap
        q_mocap = summarise(policy, result)
        return result.control_figures()

    meta = {"trajectory": trajectory.name, **(metadata or {})}
    cals = policy.calibrations
    attachments = {
        calibration_file(i + 1): (
            "application/json",
            c.to_json().encode(),
        )
        for i, c in enumerate(cals if len({id(c) for c in cals}) > 1 else cals[:1])
    }
    show = (lambda s: on_progress(policy)) if on_progress is not None else None
    session_cfg = session_config(
        cfg, rate, rig.info.skin_rate_hz, on_mocap=hasattr(estimator, "observe")
    )
    previous = set_realtime_priority(rt_priority)
    try:
        result.session = run_session(rig, policy, out, session_cfg, meta, attachments, show,
                                     progress_interval_s, on_end, live)  # fmt: skip
    except SessionFault as e:
        result.session = e.stats
        e.result = result
        raise
    finally:
        if previous is not None:
            os.sched_setscheduler(0, previous, os.sched_param(0))
        if figures is not None and policy.ticks_done > policy.n_warm:
            result.figures = [str(p) for p in _figures(policy, q_mocap, figures, trajectory.name)]
    if result.session.ended == "interrupted":
        log.warning("interrupted at tick %d; vent %s", policy.ticks_done, result.session.vent)
    return result


def _figures(
    policy: ControlPolicy, q_mocap: np.ndarray, prefix: str | Path, title: str
) -> list[Path]:
    try:
        from skinlearn.control.plot import plot_session
    except ImportError:  # matplotlib is not on every lab PC
        log.warning("matplotlib is not installed: no figures")
        return []
    sl = slice(policy.n_warm, policy.ticks_done)
    t = (policy.h_t_ns[sl] - policy.h_t_ns[policy.n_warm]) * 1e-9
    paths: list[Path] = []
    for i in range(policy.n_seg):  # one figure set per segment
        one = policy.n_seg == 1
        paths += plot_session(
            prefix if one else f"{prefix}-seg{i + 1}",
            t,
            policy.h_q_ref[sl, i],
            policy.h_q_hat[sl, i],
            q_mocap[sl, i],
            policy.h_q_true[sl, i],  # NaN off the twin: not drawn
            policy.h_theta[sl, i],
            policy.h_tau[sl, i],
            policy.h_duty[sl, i],
            title=title if one else f"{title}, segment {i + 1}",
        )
    return paths

"""The controller: estimate the curvature from the skins and track a reference.

:class:`ControlPolicy` is the adaptive controller as a policy of the session engine
(:mod:`skinlearn.record.session`), which owns the rest of the life cycle (connect, the
drift-free schedule, frame intake, the skin watchdog, logging, signals, the vent). A tick of
the policy, in this order:

0. *before its deadline* (``prewarm_lead_s``, 0.5 ms): run the estimator, the law and the
   torque map once on the previous inputs and discard the results — the law is pure and the
   estimator's state is not advanced — so that the tick runs with warmer caches;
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
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import Estimator, prewarm
from skinlearn.control.filters import FilteredDerivative
from skinlearn.control.safety import Watchdog, log
from skinlearn.control.trajectory import Trajectory, tabulate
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

NO_REFERENCE = Reference(math.nan, 0.0, 0.0)  # warm-up ticks track nothing

# Columns of the per-tick history table (float64).
Q_REF, Q_HAT, QD_HAT, Q_TRUE, TAU, SAT, DUTY_A, DUTY_B, TH0, TH1, TH2, SIGMA = range(12)


@dataclass
class RunResult:
    """Figures of a control session (RMSE in degrees; NaN where there was nothing to
    compare); ``session`` holds the engine's (ticks, timing, streams, how it ended)."""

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
    theta_final: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    theta_min: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    theta_max: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    saturated_fraction: float = 0.0
    sigma_median_deg: float = math.nan  # the estimator's σ̂ over the ticks run (NaN: none)
    sigma_max_deg: float = math.nan
    figures: list[str] = field(default_factory=list)

    def control_figures(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("session")
        return d

    def as_dict(self) -> dict[str, Any]:
        return {**self.session.as_dict(), **self.control_figures()}


class ControlPolicy(Policy):
    """The adaptive controller as a session policy.

    Args:
        estimator: anything with ``features`` and ``step(x) -> q̂`` (rad); an optional
            ``prewarm()`` that does not change its state.
        calibration: the torque → PWM map.
        cfg: the controller's configuration.
        reference: ``(t, q, q̇, q̈)`` tabulated at the tick times (``trajectory.tabulate``).
        rate_hz: the tick rate.

    The history of every tick is in ``hist`` (float columns ``Q_REF`` … ``SIGMA``); ``h_*`` are
    views of its columns; motion capture by capture time in ``m_t_ns``, ``m_q``, ``m_valid``.
    """

    topics = (cschema.CONTROL,)

    def __init__(
        self,
        estimator: Estimator,
        calibration: Calibration,
        cfg: ControllerConfig,
        reference: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        rate_hz: float,
    ) -> None:
        self.estimator, self.calibration, self.cfg = estimator, calibration, cfg
        self.rate_hz = rate_hz
        self.dt_s = 1.0 / rate_hz
        self.law = SlotineLi.from_config(cfg, calibration.torque_range_nm)
        self.state: AdaptiveState = self.law.initial_state(cfg.theta0)
        self.duty_for_torque = TorqueToDuty(calibration)
        self.filter = FilteredDerivative(cfg.qdot_cutoff_hz, self.dt_s, cfg.qdot_filter_order)
        self.differentiate_error = cfg.qdot_of == "error"
        self.ref_t, self.ref_q, self.ref_qd, self.ref_qdd = reference
        self.n_track = len(self.ref_t)
        if cfg.warmup:
            steps = warmup_steps(cfg.warmup_interval_s, 1.0)
            self._warm_times = [s[0] for s in steps]
            self._warm_duty = [(s[1], s[2]) for s in steps]
            self.n_warm = round(8 * cfg.warmup_interval_s * rate_hz)
        else:
            self._warm_times, self._warm_duty, self.n_warm = [], [], 0
        self.n_ticks = n = self.n_warm + self.n_track
        self.duration_s = n / rate_hz
        self.warmup_end_s = self.n_warm / rate_hz
        self.safety = Watchdog(cfg.curvature_limit_rad, cfg.sigma_limit_rad)
        self.sources: list[Source] = []
        self._last_ref = Reference(0.0, 0.0, 0.0)
        self._last_q = (0.0, 0.0)
        self.ticks_done = 0
        # This tick's values, from command() to after().
        self._q_hat = self._qd_hat = self._tau = math.nan
        self._sigma: float | None = None
        self._saturated = False
        self._ref = Reference(0.0, 0.0, 0.0)
        self._mocap_q_valid: float | None = None
        # History: one row per tick, written once per tick.
        self.h_t_ns = np.zeros(n, dtype=np.int64)
        self.hist = np.full((n, 12), np.nan)
        h = self.hist
        self.h_q_ref, self.h_q_hat, self.h_qd_hat = h[:, Q_REF], h[:, Q_HAT], h[:, QD_HAT]
        self.h_q_true, self.h_tau, self.h_sat = h[:, Q_TRUE], h[:, TAU], h[:, SAT]
        self.h_duty, self.h_theta = h[:, DUTY_A : DUTY_B + 1], h[:, TH0 : TH2 + 1]
        self.h_sigma = h[:, SIGMA]  # σ̂ (rad), NaN without one
        # Motion capture, by capture time (receipt minus the system's latency).
        self.m_t_ns: list[int] = []
        self.m_q: list[float] = []
        self.m_valid: list[bool] = []

    def start(self, rig: Rig, cfg: SessionConfig) -> None:
        info = rig.info
        if len(info.compartments) != 2:
            raise ValueError(
                f"the controller drives two compartments; the rig has {len(info.compartments)}"
            )
        self.sources = feature_sources(self.estimator.features, info.compartments,
                                       info.skin_channels)  # fmt: skip
        rig.limit_duty(min(self.cfg.max_duty, self.calibration.max_duty))

    def metadata(self) -> dict[str, Any]:
        return {
            "kind": "control",
            "controller_config": dataclasses.asdict(self.cfg),
            "features": list(self.estimator.features),
        }

    # -- the tick ------------------------------------------------------------------------------
    def command(self, tick: Tick) -> Sequence[float]:
        j = tick.k
        for m, q, valid in tick.mocaps:
            latency = m.latency_s if math.isfinite(m.latency_s) else 0.0
            self.m_t_ns.append(m.host_time_ns - round(latency * 1e9))
            self.m_q.append(q)
            self.m_valid.append(valid)
            self._mocap_q_valid = q if valid else None
        assert tick.skin is not None  # the session waits for the first frame
        q_hat = self.estimator.step(features(tick.duty_in_force, tick.skin.adc, self.sources))
        sigma = self._sigma = getattr(self.estimator, "sigma", None)
        k = j - self.n_warm
        if k < 0 or not self.differentiate_error:
            qd_hat = self.filter.update(q_hat)
        else:
            # q̂̇ = q̇_d + d/dt(q̂ − q_d), filtered: the filter's delay acts on the error only.
            if k == 0:
                self.filter.shift(-float(self.ref_q[0]))
            qd_hat = float(self.ref_qd[k]) + self.filter.update(q_hat - float(self.ref_q[k]))
        self._q_hat, self._qd_hat, self._tau, self._saturated = q_hat, qd_hat, math.nan, False
        self._ref = NO_REFERENCE  # until a tracking tick sets one
        try:
            self.safety.check(j, q_hat, qd_hat, self._mocap_q_valid, sigma)
            if k < 0:
                i = bisect.bisect_right(self._warm_times, j * self.dt_s) - 1
                return self._warm_duty[i] if i >= 0 else (0.0, 0.0)
            ref = Reference(float(self.ref_q[k]), float(self.ref_qd[k]), float(self.ref_qdd[k]))
            self._ref = ref
            tau, self.state = self.law.step(self.state, q_hat, qd_hat, ref, self.dt_s)
            self._tau = tau
            self.safety.check_torque(j, tau)
        except Exception:
            self._record(tick, (0.0, 0.0))
            raise
        duty, self._saturated = self.duty_for_torque(tau)
        self._last_ref, self._last_q = ref, (q_hat, qd_hat)
        return duty

    def after(self, tick: Tick, sent: tuple[float, ...]) -> Callable[[], list[Message]]:
        q_true = self._record(tick, sent)
        # The tick's values, as they are now; the message is built and encoded on the log's
        # thread (the state and the reference are immutable).
        values = (tick.k, tick.k - self.n_warm, tick.now_ns, tick.scheduled_ns, tick.late_ns,
                  tick.command_ns, self.state, self._ref, self._q_hat, self._qd_hat,
                  self._mocap_q_valid, q_true, self._tau, self._saturated, sent,
                  self._sigma)  # fmt: skip
        return lambda: self._message(*values)

    def _message(
        self, j: int, k: int, now: int, scheduled: int, late_ns: int, command_ns: int,
        st: AdaptiveState, ref: Reference, q_hat: float, qd_hat: float, q_mocap: float | None,
        q_true: float, tau: float, saturated: bool, sent: tuple[float, ...],
        sigma: float | None,
    ) -> list[Message]:  # fmt: skip
        """The tick's ``/control`` message (on the log's thread)."""
        tracking = k >= 0
        msg = cschema.ControlMsg(
            tick=j,
            phase="track" if tracking else "warmup",
            t_s=k * self.dt_s,
            q_ref_rad=ref.q if tracking else 0.0,
            qd_ref_rad_s=ref.qd,
            qdd_ref_rad_s2=ref.qdd,
            q_hat_rad=q_hat,
            qd_hat_rad_s=qd_hat,
            q_mocap_rad=q_mocap,
            q_true_rad=q_true,
            q_err_rad=st.q_err if tracking else None,
            s_rad_s=st.s if tracking else None,
            tau_nm=tau,
            tau_model_nm=st.tau_model if tracking else None,
            saturated=saturated,
            duty=list(sent),
            theta=list(st.theta),
            adapting=st.adapting if tracking else False,
            projected=st.projected if tracking else False,
            late_us=late_ns * 1e-3,
            command_us=command_ns * 1e-3,
            sigma_hat_rad=sigma,
        )
        return [(cschema.CONTROL.name, now, cschema.CONTROL.encode(msg), scheduled)]

    def _record(self, tick: Tick, duty: tuple[float, ...]) -> float:
        truth = tick.truth
        qt = truth.get("curvature_rad") if truth is not None else None
        q_true = qt if isinstance(qt, float) else math.nan
        j = tick.k
        q_ref = self._ref.q if j >= self.n_warm else math.nan
        self.h_t_ns[j] = tick.scheduled_ns
        sigma = math.nan if self._sigma is None else self._sigma
        self.hist[j] = (q_ref, self._q_hat, self._qd_hat, q_true, self._tau, self._saturated,
                        duty[0], duty[1], *self.state.theta, sigma)  # fmt: skip
        self.ticks_done = j + 1
        return q_true

    def prewarm(self) -> None:
        """Run the tick's computations on the previous inputs and discard the results (the
        law is pure; the estimator's state is not advanced): warm caches for the tick."""
        prewarm(self.estimator)
        q, qd = self._last_q
        tau, _ = self.law.step(self.state, q, qd, self._last_ref, self.dt_s)
        self.duty_for_torque(tau)

    # -- figures -------------------------------------------------------------------------------
    def mocap_at_ticks(self, max_gap_s: float = 0.05) -> np.ndarray:
        """Motion-capture curvature interpolated to the tick times (NaN where tracking was
        lost or the bracketing valid frames are more than ``max_gap_s`` apart)."""
        n = self.ticks_done
        out = np.full(self.n_ticks, np.nan)
        if not self.m_t_ns or n == 0:
            return out
        t = np.asarray(self.m_t_ns, dtype=np.int64)
        q = np.asarray(self.m_q, dtype=float)
        ok = np.asarray(self.m_valid, dtype=bool) & np.isfinite(q)
        if ok.sum() < 2:
            return out
        t, q = t[ok], q[ok]
        tick_t = self.h_t_ns[:n]
        i = np.clip(np.searchsorted(t, tick_t), 1, len(t) - 1)
        gap = (t[i] - t[i - 1]) * 1e-9
        inside = (tick_t >= t[0]) & (tick_t <= t[-1]) & (gap <= max_gap_s)
        vals = np.interp(tick_t.astype(float), t.astype(float), q)
        out[:n] = np.where(inside, vals, np.nan)
        return out


def _rms_deg(err: np.ndarray) -> float:
    err = err[np.isfinite(err)]
    return float(np.degrees(np.sqrt(np.mean(err**2)))) if len(err) else math.nan


def summarise(policy: ControlPolicy, result: RunResult) -> np.ndarray:
    """Fill ``result``'s figures from the policy's history; return mocap at the ticks."""
    n = policy.ticks_done
    track = slice(policy.n_warm, max(policy.n_warm, n))
    q_mocap = policy.mocap_at_ticks()
    q_ref, q_hat, q_true = policy.h_q_ref[track], policy.h_q_hat[track], policy.h_q_true[track]
    result.rmse_tracking_mocap_deg = _rms_deg(q_mocap[track] - q_ref)
    result.rmse_estimation_mocap_deg = _rms_deg(q_hat - q_mocap[track])
    result.rmse_tracking_truth_deg = _rms_deg(q_true - q_ref)
    result.rmse_estimation_truth_deg = _rms_deg(q_hat - q_true)
    err = q_mocap[track] - q_ref
    err = err[np.isfinite(err)]
    if len(err):
        result.max_abs_tracking_error_deg = float(np.degrees(np.abs(err).max()))
    theta = policy.h_theta[track]
    theta = theta[np.isfinite(theta).all(axis=1)]
    if len(theta):
        result.theta_final = policy.state.theta
        result.theta_min = tuple(float(x) for x in theta.min(axis=0))  # type: ignore[assignment]
        result.theta_max = tuple(float(x) for x in theta.max(axis=0))  # type: ignore[assignment]
    if track.stop > track.start:
        result.saturated_fraction = float(np.nanmean(policy.h_sat[track]))
    sigma = policy.h_sigma[:n]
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


def session_config(cfg: ControllerConfig, rate_hz: float, skin_rate_hz: float) -> SessionConfig:
    """The engine's settings for a control session: wait for the first skin frame, vent when
    the skins fall silent for more than ``(watchdog_ticks − 1)·T_tick + T_frame`` (the
    ``watchdog_ticks``-th tick after the first missing frame was due, while a single late
    frame does not trip it), go on without mocap."""
    frame_s = 1.0 / skin_rate_hz if skin_rate_hz > 0 else 0.0
    return SessionConfig(
        rate_hz=rate_hz,
        skin_timeout_s=(cfg.watchdog_ticks - 1) / rate_hz + frame_s,
        mocap_timeout_s=None,
        first_skin_timeout_s=FIRST_SKIN_TIMEOUT_S,
        prewarm_lead_s=cfg.prewarm_lead_s,
        spin_s=cfg.spin_s,
    )


def run_trajectory(
    rig: Rig,
    estimator: Estimator,
    calibration: Calibration,
    trajectory: Trajectory,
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
    result = RunResult(session=SessionStats(), trajectory=trajectory.name, rate_hz=rate,
                       duration_s=duration_s, warmup_ticks=policy.n_warm)  # fmt: skip
    q_mocap = np.full(policy.n_ticks, np.nan)

    def on_end(session: Session) -> dict[str, Any]:
        nonlocal q_mocap
        q_mocap = summarise(policy, result)
        return result.control_figures()

    meta = {"trajectory": trajectory.name, **(metadata or {})}
    attachments = {"calibration.json": ("application/json", calibration.to_json().encode())}
    show = (lambda s: on_progress(policy)) if on_progress is not None else None
    session_cfg = session_config(cfg, rate, rig.info.skin_rate_hz)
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
    n = policy.ticks_done
    sl = slice(policy.n_warm, n)
    t = (policy.h_t_ns[sl] - policy.h_t_ns[policy.n_warm]) * 1e-9
    q_true = policy.h_q_true[sl]
    return plot_session(
        prefix,
        t,
        policy.h_q_ref[sl],
        policy.h_q_hat[sl],
        q_mocap[sl],
        q_true if np.isfinite(q_true).any() else None,
        policy.h_theta[sl],
        policy.h_tau[sl],
        policy.h_duty[sl],
        title=title,
    )

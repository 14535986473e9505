"""The minimal controller: estimate the curvature from the skins and track a reference.

The tick (:meth:`ControlLoop.tick`) is separate from the session (:func:`run_session`). A tick,
in this order:

0. *before its deadline* (``prewarm_lead_s``, 0.5 ms): run the estimator, the law and the
   torque map once on the previous inputs and discard the results — the law is pure and the
   estimator's state is not advanced — so that the tick runs with warmer caches;
1. wait for its scheduled time t₀ + j/rate on the rig's clock (drift-free): asleep, or for
   the last ``spin_s`` busy (``Rig.spin_until``: the CPU does not idle, so the caches stay
   warm and a late wake-up from sleep has that lead to spare);
2. take every skin and mocap frame that arrived; the newest skin frame feeds the estimator and
   the watchdog, every valid mocap frame gives a curvature;
3. estimate: the model gets the newest skin ADC counts and the PWM duty *in force* (the command
   of the previous tick), as the training data were aligned → q̂; q̂̇ = q̇_d + the filtered
   derivative of q̂ − q_d (or of q̂ itself, ``qdot_of = "estimate"``);
4. safety: skin watchdog, finite estimate, curvature limit, a working log — a fault vents now
   and ends the session;
5. the law: warm-up ticks play the open-loop warm-up cycles; tracking ticks run Slotine–Li on
   the tabulated reference → τ → (duty A, duty B) through the calibration (the sign picks the
   compartment, the other vents) → PWM clamp → **send**;
6. bookkeeping after the command: one row of the history table, and one entry on the log's
   queue — a writer thread encodes it (raw frames, ``/pwm``, ``/tick``, ``/control``, the
   twin's truth) and writes the MCAP file, off the tick.

The session connects the rig, waits for the first skin frame, runs the warm-up and the
trajectory, and in ``finally`` vents, closes, writes the summary and finishes the file —
whether the trajectory ended, Ctrl-C stopped it, or a fault did. Then it computes tracking and
estimation RMSE against motion capture (and against the twin's truth on the twin) and writes
the figure pair.

This module and everything it imports run without torch (numpy, onnxruntime, pyserial, mcap).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skinlearn import __version__
from skinlearn.calibrate.pwm_map import Calibration
from skinlearn.control import schema as cschema
from skinlearn.control.actuation import TorqueToDuty
from skinlearn.control.adaptive import AdaptiveState, Reference, SlotineLi
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import Estimator, feature_sources, prewarm
from skinlearn.control.filters import FilteredDerivative
from skinlearn.control.logger import Message, SessionLog
from skinlearn.control.safety import ControlFault, Fault, Watchdog, clamp_pwm, log
from skinlearn.control.trajectory import Trajectory, tabulate
from skinlearn.kinematics import curvature_from_poses
from skinlearn.realtime import frozen_heap
from skinlearn.record import schema
from skinlearn.record.patterns import warmup_steps
from skinlearn.rig.base import Rig, RigError
from skinlearn.rig.frames import MocapFrame, SkinFrame

DEFAULT_RATE_HZ = 85.0
FIRST_SKIN_TIMEOUT_S = 0.5
LATE_THRESHOLD_NS = 2_000_000  # a tick that starts more than 2 ms late has missed its deadline

# Columns of the per-tick history table (float64).
Q_REF, Q_HAT, QD_HAT, Q_TRUE, TAU, SAT, DUTY_A, DUTY_B, TH0, TH1, TH2 = range(11)
# Columns of the per-tick timing table (int64 ns).
LATE, COMPUTE, COMMAND, CPU = range(4)


class SessionFault(RigError):
    """A fault ended a control session; the compartments were vented and the file finished.

    ``result`` holds the figures of what ran; ``fault`` the watchdog's finding (None for a
    device error)."""

    def __init__(self, device: str, message: str, result: RunResult, fault: Fault | None) -> None:
        where = f" ({result.ticks} ticks kept in {result.path})" if result.path else ""
        super().__init__(device, f"{message}; vented{where}")
        self.result = result
        self.fault = fault


@dataclass
class RunResult:
    """Figures of a control session (RMSE in degrees; NaN where there was nothing to compare).

    Timing: ``compute`` is a tick's wall time from its deadline to the end of its bookkeeping
    (everything but the wait), ``command`` the part up to the PWM command, ``cpu`` the
    thread's CPU time for the same span as ``compute`` (what the code costs without
    preemption)."""

    trajectory: str = ""
    rate_hz: float = 0.0
    duration_s: float = 0.0
    ticks: int = 0
    planned_ticks: int = 0
    warmup_ticks: int = 0
    ended: str = "running"  # completed | interrupted | fault | error
    fault: str = ""
    fault_kind: str = ""
    vent_tick: int = -1
    rmse_tracking_mocap_deg: float = math.nan
    rmse_estimation_mocap_deg: float = math.nan
    rmse_tracking_truth_deg: float = math.nan
    rmse_estimation_truth_deg: float = math.nan
    max_abs_tracking_error_deg: float = math.nan
    theta_final: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    theta_min: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    theta_max: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    saturated_fraction: float = 0.0
    late_ticks: int = 0
    late_p99_ms: float = 0.0
    late_max_ms: float = 0.0
    compute_p50_ms: float = 0.0
    compute_p99_ms: float = 0.0
    compute_max_ms: float = 0.0
    command_p99_ms: float = 0.0
    cpu_p99_ms: float = 0.0
    max_skin_silence_ms: float = 0.0
    skin_frames: int = 0
    mocap_frames: int = 0
    messages: int = 0
    wall_s: float = 0.0
    path: str = ""
    figures: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class ControlLoop:
    """The ticks of one control session on ``rig``.

    Args:
        rig: any :class:`~skinlearn.rig.base.Rig` with compartments A and B.
        estimator: anything with ``features`` and ``step(x) -> q̂`` (rad); an optional
            ``prewarm()`` that does not change its state.
        calibration: the torque → PWM map.
        cfg: the controller's configuration.
        reference: ``(t, q, q̇, q̈)`` tabulated at the tick times (``trajectory.tabulate``).
        rate_hz: the tick rate.
        log: where to log (None: keep the figures in memory only).

    The history of every tick is in ``hist`` (float columns ``Q_REF`` … ``TH2``) and ``timing``
    (int64 ns columns ``LATE`` … ``CPU``); ``h_*`` are views of their columns.
    """

    def __init__(
        self,
        rig: Rig,
        estimator: Estimator,
        calibration: Calibration,
        cfg: ControllerConfig,
        reference: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        rate_hz: float,
        log: SessionLog | None = None,
    ) -> None:
        info = rig.info
        if len(info.compartments) != 2:
            raise ValueError(
                f"the controller drives two compartments; the rig has {len(info.compartments)}"
            )
        self.rig, self.estimator, self.calibration, self.cfg = rig, estimator, calibration, cfg
        self.log = log
        self.rate_hz = rate_hz
        self.period_ns = 1e9 / rate_hz
        self.dt_s = 1.0 / rate_hz
        self.sources = feature_sources(estimator.features, info.compartments, info.skin_channels)
        self.max_duty = min(cfg.max_duty, calibration.max_duty, info.max_duty)
        self.law = SlotineLi.from_config(cfg, calibration.torque_range_nm)
        self.state: AdaptiveState = self.law.initial_state(cfg.theta0)
        self.duty_for_torque = TorqueToDuty(calibration)
        self.filter = FilteredDerivative(cfg.qdot_cutoff_hz, self.dt_s, cfg.qdot_filter_order)
        self.differentiate_error = cfg.qdot_of == "error"
        self.prewarm_ns = round(cfg.prewarm_lead_s * 1e9)
        self.spin_ns = round(cfg.spin_s * 1e9)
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
        frame_ns = round(1e9 / info.skin_rate_hz) if info.skin_rate_hz > 0 else 0
        self.watchdog = Watchdog(
            round(self.period_ns), cfg.watchdog_ticks, cfg.curvature_limit_rad, frame_ns
        )
        self._base, self._tip, self._normal = info.base_body, info.tip_body, info.normal_in_base
        self.t0_ns = 0
        self.duty_in_force: tuple[float, ...] = (0.0, 0.0)
        self.newest_skin: SkinFrame | None = None
        self.mocap_q_valid: float | None = None  # the newest mocap curvature if its frame is valid
        self._mocap_q_last = math.nan
        self._mocap_frame = -1
        self._last_ref = Reference(0.0, 0.0, 0.0)
        self._last_q = (0.0, 0.0)
        self.ticks_done = 0
        self.skin_frames = 0
        self.mocap_frames = 0
        self.vent_tick = -1
        # History: one row per tick, written once per tick.
        self.h_t_ns = np.zeros(n, dtype=np.int64)
        self.hist = np.full((n, 11), np.nan)
        self.timing = np.zeros((n, 4), dtype=np.int64)
        h = self.hist
        self.h_q_ref, self.h_q_hat, self.h_qd_hat = h[:, Q_REF], h[:, Q_HAT], h[:, QD_HAT]
        self.h_q_true, self.h_tau, self.h_sat = h[:, Q_TRUE], h[:, TAU], h[:, SAT]
        self.h_duty, self.h_theta = h[:, DUTY_A : DUTY_B + 1], h[:, TH0 : TH2 + 1]
        # Motion capture, by capture time (receipt minus the system's latency).
        self.m_t_ns: list[int] = []
        self.m_q: list[float] = []
        self.m_valid: list[bool] = []

    # -- session steps ---------------------------------------------------------------------
    def start(self) -> None:
        """Wait (on the rig's clock) for the first skin frame; tick 0 is then."""
        rig = self.rig
        t = rig.now_ns()
        deadline = t + round(FIRST_SKIN_TIMEOUT_S * 1e9)
        while True:
            skins, mocaps = rig.read_skin(), rig.read_mocap()
            curvatures = self._take(skins, mocaps)
            if self.log is not None and (skins or mocaps):
                self.log.put_batch(_expand_frames, (skins, curvatures, self._base, self._tip))
            if self.newest_skin is not None:
                break
            if t >= deadline:
                raise ControlFault(Fault(
                    "skin_timeout", "skin board",
                    f"no skin frame within {FIRST_SKIN_TIMEOUT_S:g} s of starting", -1, t,
                ))  # fmt: skip
            t += round(self.period_ns / 4)
            rig.wait_until(t)
        self.t0_ns = rig.now_ns()
        self.watchdog.last_skin_ns = max(self.watchdog.last_skin_ns, self.t0_ns)
        self.event(
            self.t0_ns,
            "start",
            f"{self.n_warm} warm-up + {self.n_track} ticks at {self.rate_hz:g} Hz",
        )

    def event(self, t_ns: int, kind: str, message: str = "", device: str = "") -> None:
        if kind == "fault":
            log.error("%s: %s", device, message)
        if self.log is not None:
            self.log.put(schema.EVENTS.name, t_ns, schema.encode_event(kind, message, device))

    def tick(self, j: int) -> None:
        """Tick ``j`` (warm-up ticks first, then tracking tick ``j - n_warm``)."""
        rig = self.rig
        scheduled = self.t0_ns + round(j * self.period_ns)
        if self.prewarm_ns and rig.now_ns() < scheduled - self.prewarm_ns:
            self._wait(scheduled - self.prewarm_ns, scheduled)
            if rig.now_ns() <= scheduled - self.prewarm_ns // 2:  # never into the deadline
                self._prewarm()
        self._wait(scheduled, scheduled)
        c0 = time.perf_counter_ns()
        cpu0 = time.thread_time_ns()
        now = rig.now_ns()
        late = now - scheduled
        if self.log is not None and self.log.error is not None:
            self.trip(
                Fault(
                    "log_failed",
                    "session log",
                    f"writing the session file failed ({self.log.error}) at tick {j}",
                    j,
                    now,
                )
            )
        skins, mocaps = rig.read_skin(), rig.read_mocap()
        curvatures = self._take(skins, mocaps)

        # Estimate from the newest skin frame and the duty in force.
        skin = self.newest_skin
        assert skin is not None  # start() waited for one
        x = [self.duty_in_force[i] if kind == "pwm" else float(skin.adc[i])
             for kind, i in self.sources]  # fmt: skip
        q_hat = self.estimator.step(x)
        k = j - self.n_warm
        if k < 0 or not self.differentiate_error:
            qd_hat = self.filter.update(q_hat)
        else:
            # q̂̇ = q̇_d + d/dt(q̂ − q_d), filtered: the filter's delay acts on the error only.
            if k == 0:
                self.filter.shift(-float(self.ref_q[0]))
            qd_hat = float(self.ref_qd[k]) + self.filter.update(q_hat - float(self.ref_q[k]))

        fault = self.watchdog.check(j, now, q_hat, qd_hat, self.mocap_q_valid)
        if fault is not None:
            self._record(j, scheduled, q_hat, qd_hat, math.nan, False, math.nan, None)
            self.trip(fault)

        tau, saturated = math.nan, False
        if k < 0:
            i = bisect.bisect_right(self._warm_times, j * self.dt_s) - 1
            duty: tuple[float, ...] = self._warm_duty[i] if i >= 0 else (0.0, 0.0)
            ref = Reference(0.0, 0.0, 0.0)
        else:
            ref = Reference(float(self.ref_q[k]), float(self.ref_qd[k]), float(self.ref_qdd[k]))
            tau, self.state = self.law.step(self.state, q_hat, qd_hat, ref, self.dt_s)
            if not math.isfinite(tau):
                self._record(j, scheduled, q_hat, qd_hat, tau, False, ref.q, None)
                self.trip(Watchdog.torque_fault(j, now, tau))
            duty, saturated = self.duty_for_torque(tau)
            self._last_ref, self._last_q = ref, (q_hat, qd_hat)
        duty = clamp_pwm(duty, self.max_duty)
        rig.set_pwm(duty)
        c1 = time.perf_counter_ns()
        self.duty_in_force = duty

        # Bookkeeping, after the command.
        truth = rig.ground_truth()
        qt = truth.get("curvature_rad") if truth is not None else None
        q_true = qt if isinstance(qt, float) else math.nan
        self._record(j, scheduled, q_hat, qd_hat, tau, saturated,
                     ref.q if k >= 0 else math.nan, duty, q_true)  # fmt: skip
        if self.log is not None:
            self.log.put_batch(self._expand_tick, (
                j, k, scheduled, now, late, skins, curvatures, q_hat, qd_hat, tau, saturated,
                ref, (c1 - c0) * 1e-3, truth, q_true, self.state, duty,
                skin.seq, self._mocap_frame, self.mocap_q_valid,
            ))  # fmt: skip
            self.log.kick()
        self.ticks_done = j + 1
        self.timing[j] = (late, time.perf_counter_ns() - c0, c1 - c0, time.thread_time_ns() - cpu0)

    def _wait(self, t_ns: int, deadline_ns: int) -> None:
        """Until ``t_ns``: asleep, and busy for whatever part lies within ``spin_s`` of the
        deadline."""
        spin_from = deadline_ns - self.spin_ns
        if self.spin_ns and t_ns > spin_from:
            if self.rig.now_ns() < spin_from:
                self.rig.wait_until(spin_from)
            self.rig.spin_until(t_ns)
        else:
            self.rig.wait_until(t_ns)

    def _prewarm(self) -> None:
        """Run the tick's computations on the previous inputs and discard the results (the
        law is pure; the estimator's state is not advanced): warm caches for the tick."""
        prewarm(self.estimator)
        q, qd = self._last_q
        tau, _ = self.law.step(self.state, q, qd, self._last_ref, self.dt_s)
        self.duty_for_torque(tau)

    def trip(self, fault: Fault) -> None:
        """Vent now, log the fault, and end the session."""
        zero = (0.0, 0.0)
        detail = ""
        try:
            self.rig.vent()
        except RigError as e:  # the device at fault may not take the command
            detail = f"; venting failed: {e}"
        self.duty_in_force = zero
        self.vent_tick = fault.tick
        t = self.rig.now_ns()
        if self.log is not None:
            self.log.put(schema.PWM.name, t, schema.encode_pwm(fault.tick, zero), publish_time_ns=t)
        self.event(t, "fault", fault.message + detail, fault.device)
        raise ControlFault(fault, detail)

    # -- bookkeeping -----------------------------------------------------------------------
    def _record(
        self,
        j: int,
        scheduled: int,
        q_hat: float,
        qd_hat: float,
        tau: float,
        saturated: bool,
        q_ref: float,
        duty: tuple[float, ...] | None,
        q_true: float = math.nan,
    ) -> None:
        d = duty if duty is not None else (0.0, 0.0)
        th = self.state.theta
        self.h_t_ns[j] = scheduled
        self.hist[j] = (q_ref, q_hat, qd_hat, q_true, tau, saturated, d[0], d[1], *th)

    def _take(
        self, skins: list[SkinFrame], mocaps: list[MocapFrame]
    ) -> list[tuple[MocapFrame, float, bool]]:
        """Take the frames that arrived; return each mocap frame with its curvature."""
        if skins:
            self.skin_frames += len(skins)
            self.newest_skin = skins[-1]
            self.watchdog.skin_arrived(skins[-1].host_time_ns)
        out = []
        for m in mocaps:
            self.mocap_frames += 1
            base, tip = m.body(self._base), m.body(self._tip)
            if base is not None and tip is not None and base.valid and tip.valid:
                self._mocap_q_last = curvature_from_poses(
                    base.orientation, tip.orientation, self._normal
                )
                self.mocap_q_valid = self._mocap_q_last
            else:
                self.mocap_q_valid = None
            valid = self.mocap_q_valid is not None
            latency = m.latency_s if math.isfinite(m.latency_s) else 0.0
            self.m_t_ns.append(m.host_time_ns - round(latency * 1e9))
            self.m_q.append(self._mocap_q_last)
            self.m_valid.append(valid)
            self._mocap_frame = m.frame_number
            out.append((m, self._mocap_q_last, valid))
        return out

    def _expand_tick(self, p: tuple[Any, ...]) -> list[Message]:
        """The messages of one tick (runs on the log's writer thread)."""
        (j, k, scheduled, now, late, skins, curvatures, q_hat, qd_hat, tau, saturated, ref,
         command_us, truth, q_true, st, duty, skin_seq, mocap_frame, q_mocap) = p  # fmt: skip
        out = _expand_frames((skins, curvatures, self._base, self._tip))
        out.append((schema.PWM.name, now, schema.encode_pwm(j, duty), scheduled))
        out.append(
            (
                schema.TICK.name,
                now,
                schema.encode_tick(j, scheduled, late, skin_seq, mocap_frame),
                scheduled,
            )
        )
        if truth is not None:
            out.append((schema.TRUTH.name, now, schema.encode_truth(truth), scheduled))
        tracking = k >= 0
        rec = cschema.ControlRecord(
            tick=j,
            phase="track" if tracking else "warmup",
            t_s=k * self.dt_s,
            q_ref=ref.q,
            qd_ref=ref.qd,
            qdd_ref=ref.qdd,
            q_hat=q_hat,
            qd_hat=qd_hat,
            q_mocap=q_mocap if q_mocap is not None else math.nan,
            q_true=q_true,
            q_err=st.q_err if tracking else math.nan,
            s=st.s if tracking else math.nan,
            tau=tau,
            tau_model=st.tau_model if tracking else math.nan,
            saturated=saturated,
            duty=duty,
            theta=st.theta,
            adapting=st.adapting if tracking else False,
            projected=st.projected if tracking else False,
            late_us=late * 1e-3,
            command_us=command_us,
        )
        out.append((cschema.CONTROL.name, now, cschema.encode_control(rec), scheduled))
        return out

    # -- figures ---------------------------------------------------------------------------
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


def _expand_frames(p: tuple[Any, ...]) -> list[Message]:
    """Messages for raw frames: skin, and per mocap frame the frame, the two bodies' poses and
    its curvature (the recorder's channels)."""
    skins, curvatures, base_name, tip_name = p
    out: list[Message] = [
        (schema.SKIN.name, f.host_time_ns, schema.encode_skin(f), f.device_time_us * 1000)
        for f in skins
    ]
    for m, q, valid in curvatures:
        publish = m.timestamp_ns  # None: no usable mocap timestamp, the log time stands in
        t = m.host_time_ns
        out.append((schema.MOCAP.name, t, schema.encode_mocap(m), publish))
        for b in m.bodies:
            if b.name in (base_name, tip_name):
                pose = schema.encode_pose(t, b.position_m, b.orientation, "mocap")
                out.append((f"/mocap/{b.name}", t, pose, publish))
        curv = schema.encode_curvature(m.frame_number, q, valid, m.latency_s)
        out.append((schema.CURVATURE.name, t, curv, publish))
    return out


def _rms_deg(err: np.ndarray) -> float:
    err = err[np.isfinite(err)]
    return float(np.degrees(np.sqrt(np.mean(err**2)))) if len(err) else math.nan


def _p(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q) * 1e-6) if len(values) else 0.0


def summarise(loop: ControlLoop, result: RunResult) -> np.ndarray:
    """Fill ``result``'s figures from the loop's history; return mocap at the ticks."""
    n = loop.ticks_done
    track = slice(loop.n_warm, max(loop.n_warm, n))
    q_mocap = loop.mocap_at_ticks()
    q_ref, q_hat, q_true = loop.h_q_ref[track], loop.h_q_hat[track], loop.h_q_true[track]
    result.ticks = n
    result.rmse_tracking_mocap_deg = _rms_deg(q_mocap[track] - q_ref)
    result.rmse_estimation_mocap_deg = _rms_deg(q_hat - q_mocap[track])
    result.rmse_tracking_truth_deg = _rms_deg(q_true - q_ref)
    result.rmse_estimation_truth_deg = _rms_deg(q_hat - q_true)
    err = q_mocap[track] - q_ref
    err = err[np.isfinite(err)]
    if len(err):
        result.max_abs_tracking_error_deg = float(np.degrees(np.abs(err).max()))
    theta = loop.h_theta[track]
    theta = theta[np.isfinite(theta).all(axis=1)]
    if len(theta):
        result.theta_final = loop.state.theta
        result.theta_min = tuple(float(x) for x in theta.min(axis=0))  # type: ignore[assignment]
        result.theta_max = tuple(float(x) for x in theta.max(axis=0))  # type: ignore[assignment]
    if track.stop > track.start:
        result.saturated_fraction = float(np.nanmean(loop.h_sat[track]))
    if n:
        tm = loop.timing[:n]
        late = tm[:, LATE]
        result.late_ticks = int((late > LATE_THRESHOLD_NS).sum())
        result.late_p99_ms = _p(late, 99)
        result.late_max_ms = float(late.max() * 1e-6)
        result.compute_p50_ms = _p(tm[:, COMPUTE], 50)
        result.compute_p99_ms = _p(tm[:, COMPUTE], 99)
        result.compute_max_ms = float(tm[:, COMPUTE].max() * 1e-6)
        result.command_p99_ms = _p(tm[:, COMMAND], 99)
        result.cpu_p99_ms = _p(tm[:, CPU], 99)
    result.max_skin_silence_ms = loop.watchdog.max_silence_ns * 1e-6
    result.skin_frames = loop.skin_frames
    result.mocap_frames = loop.mocap_frames
    result.vent_tick = loop.vent_tick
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


def run_session(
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
    on_progress: Callable[[ControlLoop], None] | None = None,
    progress_interval_s: float = 0.25,
    rt_priority: int = 0,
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

    Ctrl-C ends the session cleanly (``ended="interrupted"``). A fault (watchdog, curvature
    limit, a device, the log) vents, finishes the file and raises :class:`SessionFault`. A rig
    that fails to connect raises its :class:`RigError` and writes no file.
    """
    cfg = cfg or ControllerConfig()
    rate = rate_hz or cfg.rate_hz or float(getattr(estimator, "rate_hz", DEFAULT_RATE_HZ))
    if duration_s is None:
        duration_s = trajectory.default_duration_s or 60.0
    reference = tabulate(trajectory, rate, duration_s, cfg.curvature_limit_rad)
    result = RunResult(trajectory=trajectory.name, rate_hz=rate, duration_s=duration_s)
    wall0 = time.monotonic()
    # Connect first: a rig that cannot connect (a missing port, no NatNet server) raises its
    # RigError here and leaves no file behind.
    rig.connect()
    writer: cschema.ControlWriter | None = None
    session_log: SessionLog | None = None
    try:
        info = rig.info  # after connect: the hardware rig learns the mocap rate there
        loop = ControlLoop(rig, estimator, calibration, cfg, reference, rate)  # checks features
        if out is not None:
            channel_meta = schema.channel_metadata(info)
            writer = cschema.ControlWriter(
                out, channel_metadata=channel_meta, pose_bodies=(info.base_body, info.tip_body)
            )
            result.path = str(out)
            writer.metadata(
                "session",
                {
                    "software": f"skinlearn {__version__}",
                    "kind": "control",
                    "trajectory": trajectory.name,
                    "rate_hz": rate,
                    "duration_s": duration_s,
                    "rig": dataclasses.asdict(info),
                    "controller_config": dataclasses.asdict(cfg),
                    "features": list(estimator.features),
                    **(metadata or {}),
                },
            )
            writer.attachment(
                "calibration.json", "application/json", calibration.to_json().encode()
            )
            session_log = SessionLog(writer)  # its thread starts before any priority change
            loop.log = session_log
    except BaseException:
        rig.close()  # vents
        if writer is not None:
            writer.close()
        raise
    result.planned_ticks = loop.n_ticks
    result.warmup_ticks = loop.n_warm
    failure: RigError | None = None
    policy = set_realtime_priority(rt_priority)
    with frozen_heap():
        try:
            loop.start()
            last = 0.0
            for j in range(loop.n_ticks):
                loop.tick(j)
                if on_progress is not None and time.monotonic() - last >= progress_interval_s:
                    last = time.monotonic()
                    on_progress(loop)
            result.ended = "completed"
        except KeyboardInterrupt:
            result.ended = "interrupted"
        except ControlFault as e:
            failure = e
            result.ended, result.fault, result.fault_kind = "fault", str(e), e.fault.kind
        except RigError as e:
            failure = e
            result.ended, result.fault, result.fault_kind = "fault", str(e), "device"
        finally:
            if policy is not None:
                os.sched_setscheduler(0, policy, os.sched_param(0))
            if result.ended == "running":  # an unexpected exception is on its way out
                result.ended = "error"
            t_end = rig.now_ns()
            vent_error = ""
            try:
                rig.close()  # vents
            except RigError as e:
                vent_error = f"; venting failed: {e}"
            if result.ended == "interrupted":
                log.warning("interrupted at tick %d; vented%s", loop.ticks_done, vent_error)
            if session_log is not None:
                if not vent_error:
                    zero = (0.0,) * len(info.compartments)
                    session_log.put(schema.PWM.name, t_end, schema.encode_pwm(-1, zero),
                                    publish_time_ns=t_end)  # fmt: skip
                if result.ended == "fault" and not isinstance(failure, ControlFault):
                    loop.event(t_end, "fault", result.fault, getattr(failure, "device", ""))
                kind = {"completed": "stop", "interrupted": "interrupted"}.get(
                    result.ended, "fault"
                )
                message = (result.fault or result.ended) + vent_error
                session_log.put(schema.EVENTS.name, t_end, schema.encode_event(kind, message))
                session_log.close()  # writes what is still queued, on this thread
                if session_log.error is not None and failure is None:
                    failure = RigError("session log", f"writing the session file failed "
                                       f"({session_log.error})")  # fmt: skip
                    result.ended, result.fault = "fault", str(failure)
                    result.fault_kind = "log_failed"
            q_mocap = summarise(loop, result)
            result.wall_s = time.monotonic() - wall0
            if figures is not None and loop.ticks_done > loop.n_warm:
                result.figures = [str(p) for p in _figures(loop, q_mocap, figures, trajectory.name)]
            if writer is not None:
                result.messages = writer.messages + 1
                try:
                    if session_log is not None and session_log.error is not None:
                        raise session_log.error
                    writer.write(
                        cschema.SUMMARY.name, t_end, cschema.encode_summary(result.as_dict())
                    )
                    writer.metadata("summary", result.as_dict())
                    writer.close()
                except Exception as e:  # the robot is vented; a broken file must not hide that
                    log.error("session file %s could not be finished: %s", out, e)
    if failure is not None:
        fault = failure.fault if isinstance(failure, ControlFault) else None
        device = failure.device
        message = str(failure).removeprefix(f"{device}: ")
        raise SessionFault(device, message, result, fault) from failure
    return result


def _figures(loop: ControlLoop, q_mocap: np.ndarray, prefix: str | Path, title: str) -> list[Path]:
    try:
        from skinlearn.control.plot import plot_session
    except ImportError:  # matplotlib is not on every lab PC
        log.warning("matplotlib is not installed: no figures")
        return []
    n = loop.ticks_done
    sl = slice(loop.n_warm, n)
    t = (loop.h_t_ns[sl] - loop.h_t_ns[loop.n_warm]) * 1e-9
    q_true = loop.h_q_true[sl]
    return plot_session(
        prefix,
        t,
        loop.h_q_ref[sl],
        loop.h_q_hat[sl],
        q_mocap[sl],
        q_true if np.isfinite(q_true).any() else None,
        loop.h_theta[sl],
        loop.h_tau[sl],
        loop.h_duty[sl],
        title=title,
    )

"""Record one session: drive an actuation on a rig at a fixed rate and log every stream to MCAP.

The tick (:meth:`Recorder.tick`) is separate from the session (:func:`record`): a tick waits for
its scheduled time, takes every skin and mocap frame that arrived, logs them with their own
timestamps, derives the curvature of each mocap frame, and commands the actuation's PWM. An
actuation is a fixed :class:`~skinlearn.record.patterns.Schedule` or anything with the same
``command(t_s, observation)`` method that decides online (the calibration's step
experiment). The
session connects the rig (a rig that cannot connect raises before any file exists), opens the
file, runs the ticks on a drift-free schedule (tick k at t₀ + k/rate, never "sleep one
period"), and in ``finally`` vents, logs the end, stores the summary and finishes the file —
whether the schedule ended, Ctrl-C stopped it or a device failed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from skinlearn import __version__
from skinlearn.config import bounded, check_ranges
from skinlearn.kinematics import curvature_from_poses
from skinlearn.realtime import frozen_heap
from skinlearn.record import schema
from skinlearn.record.patterns import PAPER_RATE_HZ
from skinlearn.record.writer import SessionWriter
from skinlearn.rig.base import DeviceLost, Rig, RigError
from skinlearn.rig.frames import MocapFrame, SkinFrame


@dataclass(frozen=True)
class RecordConfig:
    """How to record.

    Attributes:
        rate_hz: tick rate (60–200 Hz; the paper: 85 uni, 60 bi).
        skin_timeout_s: no skin frame for this long is a fault of the skin board.
        mocap_timeout_s: no mocap frame for this long is a fault of the mocap stream.
        flush_interval_s: wall-time bound on what a crash can lose.
        notes: the operator's notes, stored in the file.
    """

    rate_hz: float = bounded(PAPER_RATE_HZ["uni"], 1.0, 1000.0, "Hz")
    skin_timeout_s: float = bounded(0.25, 0.0, 60.0, "s", open_lo=True)
    mocap_timeout_s: float = bounded(0.5, 0.0, 60.0, "s", open_lo=True)
    flush_interval_s: float = bounded(0.5, 0.0, 60.0, "s")
    notes: str = ""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass
class SessionStats:
    """Figures of a session, shown while it runs and stored in its summary metadata."""

    ticks: int = 0
    planned_ticks: int = 0
    late_ticks: int = 0
    late_p99_ms: float = 0.0
    late_max_ms: float = 0.0
    elapsed_s: float = 0.0
    planned_s: float = 0.0
    skin_frames: int = 0
    skin_lost: int = 0
    skin_resets: int = 0
    mocap_frames: int = 0
    mocap_tracking_lost: int = 0
    mocap_gaps: int = 0
    messages: int = 0
    wall_s: float = 0.0
    ended: str = "running"  # completed | interrupted | fault
    fault: str = ""

    @property
    def achieved_rate_hz(self) -> float:
        return (self.ticks - 1) / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["achieved_rate_hz"] = round(self.achieved_rate_hz, 4)
        return d


LATE_THRESHOLD_NS = 2_000_000  # a tick that starts more than 2 ms after its time is late


@dataclass
class _StreamState:
    last_seq: int | None = None
    last_device_us: int | None = None
    last_frame: int | None = None
    last_host_ns: int | None = None
    curvature: float = math.nan


@dataclass
class Observation:
    """What an actuation sees at a tick: the newest valid mocap curvature (NaN before the
    first), the newest skin ADC counts, the rig's ground truth where it has one. Events an
    actuation appends to ``events`` as (kind, message) are logged to ``/events``."""

    t_s: float = 0.0
    curvature_rad: float = math.nan
    curvature_valid: bool = False
    skin_adc: tuple[int, ...] = ()
    truth: dict[str, Any] | None = None
    events: list[tuple[str, str]] = field(default_factory=list)


class Actuation(Protocol):
    """Decides the PWM of each tick. ``duration_s`` bounds the session; ``command`` returns
    None to end it early."""

    @property
    def duration_s(self) -> float: ...

    @property
    def warmup_end_s(self) -> float: ...

    def command(self, t_s: float, obs: Observation) -> tuple[float, float] | None: ...


class Recorder:
    """Runs the ticks of one session against ``rig``, writing to ``writer``."""

    def __init__(
        self, rig: Rig, schedule: Actuation, cfg: RecordConfig, writer: SessionWriter
    ) -> None:
        self.rig, self.schedule, self.cfg, self.writer = rig, schedule, cfg, writer
        self.period_ns = 1e9 / cfg.rate_hz
        self.stats = SessionStats(
            planned_ticks=round(schedule.duration_s * cfg.rate_hz), planned_s=schedule.duration_s
        )
        self._late_ns: list[int] = []
        self._skin = _StreamState()
        self._mocap = _StreamState()
        self.obs = Observation()
        self.done = False
        self._warmup_started = False
        self._warmup_ended = schedule.warmup_end_s <= 0
        self.t0_ns = 0
        info = rig.info
        self._base, self._tip, self._normal = info.base_body, info.tip_body, info.normal_in_base
        self._skin_timeout_ns = round(cfg.skin_timeout_s * 1e9)
        self._mocap_timeout_ns = round(cfg.mocap_timeout_s * 1e9)

    def start(self) -> None:
        self.t0_ns = self.rig.now_ns()
        self._skin.last_host_ns = self._mocap.last_host_ns = self.t0_ns
        self.event(
            self.t0_ns, "start", f"{self.stats.planned_ticks} ticks at {self.cfg.rate_hz} Hz"
        )

    def event(self, t_ns: int, kind: str, message: str = "", device: str = "") -> None:
        self.writer.write(schema.EVENTS.name, t_ns, schema.encode_event(kind, message, device))

    def tick(self, k: int) -> None:
        """Tick ``k``: wait for t₀ + k·period, log what arrived, command the actuation.

        Sets :attr:`done` (and commands nothing) when the actuation has finished."""
        rig, w, st = self.rig, self.writer, self.stats
        scheduled = self.t0_ns + round(k * self.period_ns)
        rig.wait_until(scheduled)
        now = rig.now_ns()
        late = now - scheduled
        self._late_ns.append(late)
        if late > LATE_THRESHOLD_NS:
            st.late_ticks += 1
        for f in rig.read_skin():
            self._log_skin(f)
        for m in rig.read_mocap():
            self._log_mocap(m)
        self._check_streams(now)
        t_rel = (scheduled - self.t0_ns) * 1e-9
        if not self._warmup_started and self.schedule.warmup_end_s > 0:
            self._warmup_started = True
            self.event(now, "warmup_start")
        if not self._warmup_ended and t_rel >= self.schedule.warmup_end_s:
            self._warmup_ended = True
            self.event(now, "warmup_end")
        obs = self.obs
        obs.t_s = t_rel
        obs.truth = rig.ground_truth()
        command = self.schedule.command(t_rel, obs)
        for kind, message in obs.events:
            self.event(now, kind, message)
        obs.events.clear()
        if command is None:
            self.done = True
            return
        duty = command
        rig.set_pwm(duty)
        applied = tuple(min(max(d, 0.0), rig.info.max_duty) for d in duty)
        w.write(schema.PWM.name, now, schema.encode_pwm(k, applied), scheduled)
        w.write(
            schema.TICK.name,
            now,
            schema.encode_tick(
                k,
                scheduled,
                late,
                -1 if self._skin.last_seq is None else self._skin.last_seq,
                -1 if self._mocap.last_frame is None else self._mocap.last_frame,
            ),
            scheduled,
        )
        if obs.truth is not None:
            w.write(schema.TRUTH.name, now, schema.encode_truth(obs.truth), scheduled)
        st.ticks = k + 1
        st.elapsed_s = (now - self.t0_ns) * 1e-9
        w.maybe_flush()

    def _log_skin(self, f: SkinFrame) -> None:
        s, st = self._skin, self.stats
        if s.last_seq is not None and s.last_device_us is not None:
            back = (s.last_device_us - f.device_time_us) % (1 << 32)
            if 0 < back < (1 << 31):  # device time went backwards, not a wrap: a reset
                st.skin_resets += 1
            else:
                st.skin_lost += (f.seq - s.last_seq - 1) % (1 << 16)
        s.last_seq, s.last_device_us, s.last_host_ns = f.seq, f.device_time_us, f.host_time_ns
        st.skin_frames += 1
        self.obs.skin_adc = f.adc
        # publish_time: the board's clock (wraps every 71.6 min; the frame keeps the raw µs)
        self.writer.write(
            schema.SKIN.name, f.host_time_ns, schema.encode_skin(f), f.device_time_us * 1000
        )

    def _log_mocap(self, m: MocapFrame) -> None:
        s, st, w = self._mocap, self.stats, self.writer
        if s.last_frame is not None and m.frame_number != s.last_frame + 1:
            st.mocap_gaps += 1
        s.last_frame, s.last_host_ns = m.frame_number, m.host_time_ns
        st.mocap_frames += 1
        publish = round(m.timestamp_s * 1e9)
        w.write(schema.MOCAP.name, m.host_time_ns, schema.encode_mocap(m), publish)
        for b in m.bodies:
            if b.name in (self._base, self._tip):
                w.write(
                    f"/mocap/{b.name}",
                    m.host_time_ns,
                    schema.encode_pose(m.host_time_ns, b.position_m, b.orientation, "mocap"),
                    publish,
                )
        base, tip = m.body(self._base), m.body(self._tip)
        valid = base is not None and tip is not None and base.valid and tip.valid
        if not valid:
            st.mocap_tracking_lost += 1
        elif base is not None and tip is not None:
            s.curvature = curvature_from_poses(base.orientation, tip.orientation, self._normal)
        self.obs.curvature_rad, self.obs.curvature_valid = s.curvature, valid
        w.write(
            schema.CURVATURE.name,
            m.host_time_ns,
            schema.encode_curvature(m.frame_number, s.curvature, valid, m.latency_s),
            publish,
        )

    def _check_streams(self, now: int) -> None:
        info = self.rig.info
        if info.skin_channels and now - (self._skin.last_host_ns or now) > self._skin_timeout_ns:
            raise DeviceLost("skin board", f"no skin frame for {self.cfg.skin_timeout_s:g} s")
        if (
            info.mocap_rate_hz > 0
            and now - (self._mocap.last_host_ns or now) > self._mocap_timeout_ns
        ):
            raise DeviceLost("mocap", f"no mocap frame for {self.cfg.mocap_timeout_s:g} s")

    def finish_stats(self) -> SessionStats:
        st = self.stats
        if self._late_ns:
            late = np.asarray(self._late_ns, dtype=float)
            st.late_p99_ms = float(np.percentile(late, 99) * 1e-6)
            st.late_max_ms = float(late.max() * 1e-6)
        st.messages = self.writer.messages
        return st


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=2,
            cwd=Path(__file__).parent,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class RecordingFault(RigError):
    """A device failed during a recording; the file was finished and holds what came before.

    ``stats`` and ``path`` describe what was kept."""

    def __init__(self, device: str, message: str, stats: SessionStats, path: Path) -> None:
        super().__init__(
            device, f"{message} (recording stopped; {stats.ticks} ticks kept in {path})"
        )
        self.stats = stats
        self.path = path


def record(
    rig: Rig,
    schedule: Actuation,
    out: str | Path,
    cfg: RecordConfig | None = None,
    session_metadata: dict[str, Any] | None = None,
    attachments: dict[str, tuple[str, bytes]] | None = None,
    on_progress: Callable[[SessionStats], None] | None = None,
    progress_interval_s: float = 0.25,
) -> SessionStats:
    """Record ``schedule`` (a Schedule or any Actuation) on ``rig`` into the MCAP file ``out``.

    Returns the session's figures. Ctrl-C ends the session cleanly (``ended="interrupted"``);
    a device failure finishes the file and raises :class:`RecordingFault` naming the device.
    A rig that fails to connect raises its :class:`RigError` and writes no file.
    """
    cfg = cfg or RecordConfig()
    out = Path(out)
    wall0 = time.monotonic()
    commit = git_commit()
    # Connect first: a rig that cannot connect (a missing port, no NatNet server) raises its
    # RigError here and leaves no file behind, so no empty session lands among the data.
    rig.connect()
    writer: SessionWriter | None = None
    try:
        info = rig.info  # after connect: the hardware rig learns the mocap rate there
        channel_meta = schema.channel_metadata(info)
        writer = SessionWriter(
            out,
            channel_metadata=channel_meta,
            pose_bodies=(info.base_body, info.tip_body),
            flush_interval_s=cfg.flush_interval_s,
        )
        meta = {
            "software": f"skinlearn {__version__}",
            "git_commit": commit,
            "start_time_utc": datetime.now(UTC).isoformat(),
            "rate_hz": cfg.rate_hz,
            "duration_s": schedule.duration_s,
            "warmup_end_s": schedule.warmup_end_s,
            "notes": cfg.notes,
            "rig": dataclasses.asdict(info),
            "record_config": dataclasses.asdict(cfg),
            **(session_metadata or {}),
        }
        writer.metadata("session", meta)
        for name, (media_type, data) in (attachments or {}).items():
            writer.attachment(name, media_type, data)
        writer.flush()
        recorder = Recorder(rig, schedule, cfg, writer)
    except BaseException:
        with contextlib.suppress(RigError):
            rig.close()  # vents
        if writer is not None:  # nothing was recorded: leave no session-less file
            writer.close()
            out.unlink(missing_ok=True)
        raise
    fault: RigError | None = None
    with frozen_heap():
        try:
            recorder.start()
            last_progress = 0.0
            for k in range(recorder.stats.planned_ticks):
                recorder.tick(k)
                if recorder.done:
                    break
                if (
                    on_progress is not None
                    and time.monotonic() - last_progress >= progress_interval_s
                ):
                    last_progress = time.monotonic()
                    on_progress(recorder.stats)
            recorder.stats.ended = "completed"
        except KeyboardInterrupt:
            recorder.stats.ended = "interrupted"
        except RigError as e:
            fault = e
            recorder.stats.ended = "fault"
            recorder.stats.fault = str(e)
        finally:
            t_end = rig.now_ns()
            vent_error = ""
            try:
                rig.close()  # vents
            except RigError as e:  # the device that failed may not take the vent command
                vent_error = f"; venting failed: {e}"
            if not vent_error:
                zero = tuple(0.0 for _ in info.compartments)
                writer.write(schema.PWM.name, t_end, schema.encode_pwm(-1, zero), t_end)
            if recorder.stats.ended == "running":  # an unexpected exception is on its way out
                recorder.stats.ended = "error"
            kind = {"completed": "stop", "interrupted": "interrupted"}.get(
                recorder.stats.ended, "fault"
            )
            device = fault.device if fault is not None else ""
            recorder.event(
                t_end, kind, (recorder.stats.fault or recorder.stats.ended) + vent_error, device
            )
            stats = recorder.finish_stats()
            stats.wall_s = time.monotonic() - wall0
            writer.metadata("summary", stats.as_dict())
            writer.close()
        if on_progress is not None:
            on_progress(stats)
    if fault is not None:
        message = str(fault).removeprefix(f"{fault.device}: ")  # RigError names its device
        raise RecordingFault(fault.device, message, stats, out) from fault
    return stats

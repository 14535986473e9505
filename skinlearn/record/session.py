"""The session engine: one life cycle for every loop that drives a rig.

``record``, ``calibrate-pwm``, ``run`` and the twin's quick look all run through
:func:`run_session`. What differs between them is a :class:`Policy` — a random pattern, the
step experiment, the adaptive controller — that decides each tick's PWM and says what else it
wants logged. Everything else is here, once:

1. **connect** the rig (a rig that cannot connect raises before any file exists), open the
   session file, write the session metadata;
2. optionally wait for the first skin frame (``first_skin_timeout_s``); tick 0 is then;
3. **ticks** on a drift-free schedule, tick k at t₀ + k/rate (never "sleep one period"); a tick
   that starts more than ``late_threshold_s`` after its time is late. A tick takes every skin
   and mocap frame that arrived (the rig's :attr:`~skinlearn.rig.base.Rig.health` counts gaps,
   resets and silence; each mocap frame gives a curvature), checks the streams' silence,
   asks the policy for the duty, sends it — ``Rig.set_pwm`` clamps once and returns what was
   sent, and that is what the file logs — and then queues its messages;
4. **finally**, whatever ended the loop (the policy, a fault, a signal, a full disk): vent, and
   log the vent only when it happened; one closing event; the summary; finish the file.

SIGINT, SIGTERM and SIGHUP end a session the same way (``ended = "interrupted"``, the signal
named in the summary); :attr:`SessionStats.exit_code` is then 128 + the signal's number. A
fault — a device, a safety check of the policy (:class:`TickFault`), the session file —
finishes the file and raises :class:`SessionFault`.

The log runs inline on the twin (virtual time: as fast as the CPU allows) and on a writer
thread when the rig runs in real time, so that JSON encoding and compression stay off the tick
(:class:`SessionLog`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import subprocess
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from skinlearn import __version__
from skinlearn.config import bounded, check_ranges
from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.kinematics import frame_curvature
from skinlearn.realtime import collect_young, frozen_heap
from skinlearn.record import schema
from skinlearn.record.patterns import MAX_DURATION_S, PAPER_RATE_HZ
from skinlearn.record.writer import SessionWriter
from skinlearn.rig.base import DeviceLost, Rig, RigError

if TYPE_CHECKING:
    from skinlearn.record.live import LiveServer

Message = tuple[str, int, bytes, int | None]
"""(topic, log_time_ns, data, publish_time_ns)."""


@dataclass(frozen=True)
class SessionConfig:
    """How a session runs.

    Attributes:
        rate_hz: tick rate (1–1000 Hz; the paper: 85 uni, 60 bi).
        skin_timeout_s: no skin frame for this long is a fault of the skin board.
        mocap_timeout_s: no mocap frame for this long is a fault of the mocap stream
            (None: the session goes on without mocap, as the controller does).
        first_skin_timeout_s: wait up to this long for the first skin frame and start tick 0
            then (None: tick 0 is at once).
        first_mocap_timeout_s: as well, wait up to this long for the first valid mocap
            curvature (for a policy that closes its loop on motion capture; None: no wait).
        late_threshold_s: a tick that starts more than this after its time is late.
        flush_interval_s: wall-time bound on what a crash (kill -9) can lose.
        prewarm_lead_s: this long before each deadline, take the frames that have arrived
            (the tick's own, ahead of it) and call the policy's ``prewarm``.
        spin_s: busy-wait (``Rig.spin_until``) the last ``spin_s`` before each deadline.
        notes: the operator's notes, stored in the file.
    """

    rate_hz: float = bounded(PAPER_RATE_HZ["uni"], 1.0, 1000.0, "Hz")
    skin_timeout_s: float = bounded(0.25, 0.0, 60.0, "s", open_lo=True)
    mocap_timeout_s: float | None = bounded(0.5, 0.0, 60.0, "s", open_lo=True)
    first_skin_timeout_s: float | None = bounded(None, 0.0, 60.0, "s")
    first_mocap_timeout_s: float | None = bounded(None, 0.0, 60.0, "s")
    late_threshold_s: float = bounded(0.002, 0.0, 10.0, "s")
    flush_interval_s: float = bounded(0.25, 0.0, 60.0, "s")
    prewarm_lead_s: float = bounded(0.0, 0.0, 1.0, "s")
    spin_s: float = bounded(0.0, 0.0, 1.0, "s")
    notes: str = ""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass
class SessionStats:
    """Figures of a session, shown while it runs and stored in its summary metadata.

    ``ended`` is completed | interrupted | fault | error; ``vent`` says how the session's last
    vent went: "acknowledged" (the rig confirmed zero duty), "failed: …" (it could not be
    sent; the valve firmware vents on its own 200 ms after the last command), or "" while
    running."""

    ticks: int = 0
    planned_ticks: int = 0
    late_ticks: int = 0
    late_p99_ms: float = 0.0
    late_max_ms: float = 0.0
    compute_p50_ms: float = 0.0
    compute_p99_ms: float = 0.0
    compute_max_ms: float = 0.0
    command_p99_ms: float = 0.0
    cpu_p99_ms: float = 0.0
    elapsed_s: float = 0.0
    planned_s: float = 0.0
    skin_frames: int = 0
    skin_lost: int = 0
    skin_resets: int = 0
    max_skin_silence_ms: float = 0.0
    mocap_frames: int = 0
    mocap_tracking_lost: int = 0
    mocap_gaps: int = 0
    messages: int = 0
    wall_s: float = 0.0
    ended: str = "running"
    fault: str = ""
    fault_kind: str = ""
    fault_device: str = ""
    fault_tick: int = -1
    signal: str = ""
    vent: str = ""
    path: str = ""

    @property
    def achieved_rate_hz(self) -> float:
        return (self.ticks - 1) / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def exit_code(self) -> int:
        """What a command should exit with: 0, 128 + the signal's number, or 1."""
        if self.ended == "completed":
            return 0
        if self.ended == "interrupted" and self.signal:
            return 128 + int(signal.Signals[self.signal])
        return 1

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["achieved_rate_hz"] = round(self.achieved_rate_hz, 4)
        return d


# -- what a policy sees, and what it may raise -----------------------------------------------
@dataclass
class Tick:
    """One tick as the policy sees it (one object, updated in place every tick).

    Attributes:
        k: the tick's index; ``t_s`` = k / rate, its scheduled time since tick 0.
        scheduled_ns / now_ns / late_ns: when it was due, when it ran, and the difference.
        skins: the skin frames that arrived since the last tick (oldest first); ``skin`` the
            newest frame so far (None before the first).
        mocaps: the mocap frames since the last tick with their curvature and validity;
            ``curvature_rad`` / ``curvature_valid`` the newest (NaN before the first valid).
        duty_in_force: the duty sent at the previous tick — in force during this one.
        command_ns: from the deadline to the PWM sent (for ``Policy.after``).
        truth: the rig's ground truth where it knows it (the twin).
        events: (kind, message) pairs a policy appends; they are logged to ``/events``.
    """

    k: int = -1
    t_s: float = 0.0
    scheduled_ns: int = 0
    now_ns: int = 0
    late_ns: int = 0
    skins: list[SkinFrame] = field(default_factory=list)
    mocaps: list[tuple[MocapFrame, float, bool]] = field(default_factory=list)
    skin: SkinFrame | None = None
    command_ns: int = 0
    curvature_rad: float = math.nan
    curvature_valid: bool = False
    duty_in_force: tuple[float, ...] = ()
    truth: dict[str, Any] | None = None
    events: list[tuple[str, str]] = field(default_factory=list)


class TickFault(RigError):
    """A safety check found the session unsafe to continue (``kind``: 'skin_timeout',
    'mocap_timeout', 'non_finite', 'curvature_limit', 'log_failed', …; ``tick`` where)."""

    def __init__(self, kind: str, device: str, message: str, tick: int) -> None:
        super().__init__(device, message)
        self.kind, self.message, self.tick = kind, message, tick


class Policy:
    """What a session does each tick. Subclasses set ``duration_s`` (the planned length of
    the ticks; None ends at the policy's word) and override :meth:`command`.

    ``command`` runs on the critical path, before the PWM goes out: it returns the duties (one
    per compartment, clamped by the rig), or None to end the session. ``after`` runs once the
    command is out with the duties that were sent: bookkeeping, and a function that returns
    the extra messages the policy wants logged (called on the log's thread: encoding stays off
    the tick). ``topics`` are registered in the file for them. ``prewarm`` runs shortly before
    each deadline where the session asks for it, and must not change the policy's state.
    ``metadata`` goes into the session metadata; ``warmup_end_s`` marks the end of a warm-up
    (0: none)."""

    duration_s: float = 0.0
    warmup_end_s: float = 0.0
    topics: tuple[schema.Topic, ...] = ()

    def start(self, rig: Rig, cfg: SessionConfig) -> None:
        """Before tick 0 (after connecting)."""

    def command(self, tick: Tick) -> Sequence[float] | None:
        raise NotImplementedError

    def after(self, tick: Tick, sent: tuple[float, ...]) -> Callable[[], list[Message]] | None:
        return None

    def prewarm(self) -> None:
        """Warm the caches for the next tick without changing any state."""

    def metadata(self) -> dict[str, Any]:
        return {}


class ActuationPolicy(Policy):
    """An open-loop actuation as a policy: a :class:`~skinlearn.record.patterns.Schedule`, or
    anything with ``duration_s``, ``warmup_end_s`` and ``command(t_s, tick)`` (the
    calibration's step experiment, which decides online from the tick's curvature)."""

    def __init__(self, actuation: Any) -> None:
        self.actuation = actuation
        self.duration_s = float(actuation.duration_s)
        self.warmup_end_s = float(actuation.warmup_end_s)

    def command(self, tick: Tick) -> Sequence[float] | None:
        return self.actuation.command(tick.t_s, tick)


class SessionFault(RigError):
    """A fault ended a session; the rig was vented (see ``stats.vent``) and the file finished
    with everything before the fault. ``stats`` holds the figures, ``kind`` what failed."""

    def __init__(self, device: str, message: str, stats: SessionStats) -> None:
        kept = f" ({stats.ticks} ticks kept in {stats.path})" if stats.path else ""
        vent = "vented" if stats.vent == "acknowledged" else f"vent {stats.vent or 'not sent'}"
        super().__init__(device, f"{message}; {vent}{kept}")
        self.stats = stats
        self.kind = stats.fault_kind
        self.result: Any = None  # what the caller made of the session (the controller's figures)


# -- the session log ---------------------------------------------------------------------------
_HOLD_GIL_NS = 50_000
"""The log's thread encodes and writes for at most this long (ns) before it yields the GIL: a
tick that wakes meanwhile waits at most about this, and a handful of messages share a yield."""


class SessionLog:
    """Messages of the ticks into the session file, inline or through a writer thread.

    A tick hands over one payload and the function that turns it into messages
    (:meth:`put`). Inline, that happens at once. Threaded, the tick appends to a deque (a few
    hundred ns) and a daemon thread encodes, writes and flushes — so neither JSON encoding nor
    chunk compression lands in a real-time tick. A write that fails (disk full, a closed file)
    is kept in :attr:`error`; the engine checks it every tick and ends the session."""

    def __init__(self, writer: SessionWriter, threaded: bool, idle_wait_s: float = 0.05) -> None:
        self.writer = writer
        self.error: BaseException | None = None
        self._queue: deque[tuple[Callable[[Any], Iterable[Message]], Any]] = deque()
        self._wake = threading.Event()
        self._stop = False
        self._idle = idle_wait_s
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="skinlearn-log", daemon=True)
            self._thread.start()

    def put(self, expand: Callable[[Any], Iterable[Message]], payload: Any) -> None:
        if self.error is not None:
            return
        if self._thread is None:
            try:
                for message in expand(payload):
                    self.writer.write(*message)
                self.writer.maybe_flush()
            except Exception as e:
                self.error = e
        else:
            self._queue.append((expand, payload))
            self._wake.set()

    def _drain(self) -> None:
        """Write what is queued, then flush if it is time. The thread drains right after a
        tick has sent its command, so a flush (compressing and indexing a chunk: milliseconds
        of work that hold the GIL) lands there, never at an idle wake-up that could overlap the
        next tick."""
        q, write, clock = self._queue, self.writer.write, time.perf_counter_ns
        if not q:
            return
        held_since = clock()
        while q:
            expand, payload = q.popleft()
            for topic, t, data, pub in expand(payload):
                write(topic, t, data, pub)
                if clock() - held_since > _HOLD_GIL_NS:
                    time.sleep(0)  # hand the GIL over: the tick and the rig's readers first
                    held_since = clock()
        self.writer.maybe_flush()

    def _run(self) -> None:
        try:
            while not self._stop:
                self._wake.wait(self._idle)
                self._wake.clear()
                self._drain()
        except Exception as e:  # kept for the engine to raise as a fault
            self.error = e

    def close(self) -> None:
        """Write everything still queued (on the caller's thread) and stop the thread."""
        self._stop = True
        if self._thread is not None:
            self._wake.set()
            self._thread.join(timeout=10.0)
        if self.error is None:
            try:
                self._drain()
            except Exception as e:
                self.error = e


class TickLog(NamedTuple):
    """What a tick hands the log: its frames and events, and — where it sent a command — the
    duty sent, its schedule and the newest frames it had read (``sent`` None: frames taken
    without a command, before tick 0 or at a tick cut short)."""

    k: int
    now: int
    skins: list[SkinFrame]
    mocaps: list[tuple[MocapFrame, float, bool]]
    bodies: tuple[str, str]
    events: list[tuple[str, str]] | tuple[()] = ()
    sent: tuple[float, ...] | None = None
    scheduled: int = 0
    late: int = 0
    skin_seq: int = -1
    frame: int = -1
    truth: dict[str, Any] | None = None
    extra: Callable[[], list[Message]] | None = None


def _messages(p: TickLog) -> Iterator[Message]:
    """A tick's messages, one at a time: its raw frames, each mocap frame's poses and
    curvature, the duty it sent (/pwm), the tick itself (/tick), the twin's truth, its events,
    the policy's extras. A generator, so that the log's thread can yield the GIL between any
    two messages (:data:`_HOLD_GIL_NS`): a real-time tick never waits for a whole batch."""
    k, now, skins, mocaps, bodies, events, sent, scheduled, late, skin_seq, frame, truth, extra = p
    for f in skins:
        yield (schema.SKIN.name, f.host_time_ns, schema.encode_skin(f), f.device_time_us * 1000)
    for m, q, valid in mocaps:
        t = m.host_time_ns
        publish = m.timestamp_ns if m.timestamp_ns is not None else t
        yield (schema.MOCAP.name, t, schema.encode_mocap(m), publish)
        for b in m.bodies:
            if b.name in bodies and all(map(math.isfinite, (*b.position_m, *b.orientation))):
                pose = schema.encode_pose(t, b.position_m, b.orientation, "mocap")
                yield (f"/mocap/{b.name}", t, pose, publish)
        curv = schema.encode_curvature(m.frame_number, q, valid, m.latency_s)
        yield (schema.CURVATURE.name, t, curv, publish)
    for kind, message in events:
        yield (schema.EVENTS.name, now, schema.encode_event(kind, message), None)
    if sent is not None:
        yield (schema.PWM.name, now, schema.encode_pwm(k, sent), scheduled)
        tick = schema.encode_tick(k, scheduled, late, skin_seq, frame)
        yield (schema.TICK.name, now, tick, scheduled)
        if truth is not None:
            yield (schema.TRUTH.name, now, schema.encode_truth(truth), scheduled)
    if extra is not None:
        yield from extra()


# -- signals -----------------------------------------------------------------------------------
class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM, SIGHUP) asked the session to stop."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


STOP_SIGNALS = tuple(
    s
    for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
    if s is not None
)


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP as :class:`Interrupted` in the session's thread.

    A signal that lands while ``held`` (while frames are taken, and from a tick's command to
    the end of its bookkeeping: what was read or sent must reach the log) is raised once that
    is done; once ``shielded`` (the clean-up, which must finish) it is ignored."""

    def __init__(self) -> None:
        self.held = False
        self.shielded = False
        self.pending: int | None = None

    def handler(self, signum: int, frame: object) -> None:
        if self.shielded:
            return
        if self.held:
            self.pending = signum
            return
        raise Interrupted(signum)

    def raise_pending(self) -> None:
        if self.pending is not None and not self.shielded:
            signum, self.pending = self.pending, None
            raise Interrupted(signum)


@contextlib.contextmanager
def stop_signals() -> Iterator[StopSignals]:
    """Install :class:`StopSignals` for the block (main thread only: elsewhere nothing
    changes); the previous handlers come back at the end."""
    signals = StopSignals()
    if threading.current_thread() is not threading.main_thread():
        yield signals
        return
    previous = {s: signal.signal(s, signals.handler) for s in STOP_SIGNALS}
    try:
        yield signals
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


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


def _percentile_ms(values: array[int], q: float) -> float:
    return float(np.percentile(np.frombuffer(values, dtype=np.int64), q) * 1e-6) if values else 0.0


# -- the engine ------------------------------------------------------------------------------
class Session:
    """The ticks of one session of ``policy`` on ``rig``, logging to ``log`` (None: none).

    :func:`run_session` drives it; tests drive :meth:`start` and :meth:`tick` directly."""

    def __init__(
        self, rig: Rig, policy: Policy, cfg: SessionConfig, log: SessionLog | None = None
    ) -> None:
        self.rig, self.policy, self.cfg, self.log = rig, policy, cfg, log
        info = rig.info
        self.period_ns = 1e9 / cfg.rate_hz
        self.late_threshold_ns = round(cfg.late_threshold_s * 1e9)
        self.skin_timeout_ns = round(cfg.skin_timeout_s * 1e9)
        self.mocap_timeout_ns = (
            round(cfg.mocap_timeout_s * 1e9) if cfg.mocap_timeout_s is not None else None
        )
        self.prewarm_ns = round(cfg.prewarm_lead_s * 1e9)
        self.spin_ns = round(cfg.spin_s * 1e9)
        planned = policy.duration_s
        if not (math.isfinite(planned) and 0 < planned <= MAX_DURATION_S):
            raise ValueError(
                f"a session lasts (0, {MAX_DURATION_S:g}] s; the policy asks for {planned} s"
            )
        self.stats = SessionStats(
            planned_ticks=round(planned * cfg.rate_hz), planned_s=planned, path=""
        )
        self.signals = StopSignals()  # run_session installs them as handlers
        self.health = rig.reset_health()  # the rig counts what read_skin/read_mocap return
        self.tick_state = Tick(duty_in_force=(0.0,) * len(info.compartments))
        self.t0_ns = 0
        self._bodies = (info.base_body, info.tip_body)
        self._normal = info.normal_in_base
        self._curvature = math.nan
        self._warmup = "pending" if policy.warmup_end_s > 0 else "none"
        # Per-tick timing (int64 ns): lateness, compute (deadline → end of bookkeeping),
        # command (deadline → PWM sent), the thread's CPU time for the compute span.
        self.late, self.compute = array("q"), array("q")
        self.command, self.cpu = array("q"), array("q")

    # -- steps ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Tick 0's time: now, or once the first skin frame (and, if asked, the first valid
        mocap curvature) has arrived."""
        rig, cfg, tk = self.rig, self.cfg, self.tick_state
        self.health.start(rig.now_ns())
        if cfg.first_skin_timeout_s is not None and rig.info.skin_channels:
            self._await(lambda: tk.skin is not None, cfg.first_skin_timeout_s,
                        "skin_timeout", rig.info.skin_device, "skin frame")  # fmt: skip
            self.log_pending()
        if cfg.first_mocap_timeout_s is not None:
            self._await(lambda: tk.curvature_valid, cfg.first_mocap_timeout_s,
                        "mocap_timeout", rig.info.mocap_device, "valid mocap frame")  # fmt: skip
            # The frames of the wait stay for tick 0: its policy reads them (and logs them).
        self.t0_ns = rig.now_ns()
        self.health.start(self.t0_ns)
        self.event(self.t0_ns, "start", f"{self.stats.planned_ticks} ticks at {cfg.rate_hz:g} Hz")

    def _await(
        self, arrived: Callable[[], bool], timeout_s: float, kind: str, device: str, what: str
    ) -> None:
        """Take frames every quarter period until ``arrived()``; a fault after ``timeout_s``."""
        rig = self.rig
        t = rig.now_ns()
        deadline = t + round(timeout_s * 1e9)
        while True:
            self._intake()
            if arrived():
                return
            if rig.now_ns() >= deadline:
                raise TickFault(kind, device, f"no {what} within {timeout_s:g} s of starting", -1)
            t += round(self.period_ns / 4)
            rig.wait_until(t)

    def event(self, t_ns: int, kind: str, message: str = "", device: str = "") -> None:
        if self.log is not None:
            data = schema.encode_event(kind, message, device)
            self.log.put(list, [(schema.EVENTS.name, t_ns, data, None)])

    def tick(self, k: int) -> bool:
        """Tick ``k``; False when the policy has ended the session (nothing was sent)."""
        rig, tk, policy, log = self.rig, self.tick_state, self.policy, self.log
        scheduled = self.t0_ns + round(k * self.period_ns)
        if self.prewarm_ns and rig.now_ns() < scheduled - self.prewarm_ns:
            self._wait(scheduled - self.prewarm_ns, scheduled)
            if rig.now_ns() <= scheduled - self.prewarm_ns // 2:  # never into the deadline
                self._intake()  # the frames here by now are this tick's: taken ahead of it
                policy.prewarm()
        self._wait(scheduled, scheduled)
        c0, cpu0 = time.perf_counter_ns(), time.thread_time_ns()
        now = rig.now_ns()
        tk.k, tk.scheduled_ns, tk.now_ns, tk.late_ns = k, scheduled, now, now - scheduled
        tk.t_s = (scheduled - self.t0_ns) * 1e-9
        if log is not None and log.error is not None:
            raise TickFault(
                "log_failed",
                self.stats.path or "session file",
                f"writing the session file failed ({log.error}) at tick {k}",
                k,
            )
        self._intake()
        self._check_streams(k, now)
        if self._warmup == "pending":
            self._warmup = "running"
            tk.events.append(("warmup_start", ""))
        if self._warmup == "running" and tk.t_s >= policy.warmup_end_s:
            self._warmup = "ended"
            tk.events.append(("warmup_end", ""))
        tk.truth = rig.ground_truth()
        duty = policy.command(tk)
        if duty is None:
            self.log_pending()
            return False
        sig = self.signals
        sig.held = True  # from the command to the end of the tick: what is sent gets logged
        try:
            self._send_and_log(k, scheduled, now, duty, c0, cpu0)
        finally:
            sig.held = False
        sig.raise_pending()
        return True

    def _send_and_log(
        self, k: int, scheduled: int, now: int, duty: Sequence[float], c0: int, cpu0: int
    ) -> None:
        rig, tk, policy, log = self.rig, self.tick_state, self.policy, self.log
        sent = rig.set_pwm(duty)
        c1 = time.perf_counter_ns()
        tk.command_ns = c1 - c0
        extra = policy.after(tk, sent)
        tk.duty_in_force = sent
        if log is not None:
            h = self.health
            log.put(
                _messages,
                TickLog(k, now, tk.skins, tk.mocaps, self._bodies, tk.events, sent, scheduled,
                        tk.late_ns, h.last_skin_seq, h.last_mocap_frame, tk.truth, extra),
            )  # fmt: skip
            tk.skins, tk.mocaps, tk.events = [], [], []
        else:
            tk.skins.clear()
            tk.mocaps.clear()
            tk.events.clear()
        st = self.stats
        st.ticks, st.elapsed_s = k + 1, (now - self.t0_ns) * 1e-9
        if tk.late_ns > self.late_threshold_ns:
            st.late_ticks += 1
        self.late.append(tk.late_ns)
        self.command.append(c1 - c0)
        self.compute.append(time.perf_counter_ns() - c0)
        self.cpu.append(time.thread_time_ns() - cpu0)

    # -- parts of a tick -----------------------------------------------------------------------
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

    def _intake(self) -> None:
        """Take every frame that arrived; each mocap frame gets its curvature. A signal waits
        until they are the tick's (``held``): no frame is read and then dropped."""
        sig = self.signals
        sig.held = True
        try:
            self._take_frames()
        finally:
            sig.held = False
        sig.raise_pending()

    def _take_frames(self) -> None:
        tk, rig = self.tick_state, self.rig
        skins = rig.read_skin()
        if skins:
            tk.skins.extend(skins)
            tk.skin = skins[-1]
        (base, tip), normal = self._bodies, self._normal
        for m in rig.read_mocap():
            self._curvature, valid = frame_curvature(m, base, tip, normal, self._curvature)
            tk.mocaps.append((m, self._curvature, valid))
            tk.curvature_rad, tk.curvature_valid = self._curvature, valid

    def _check_streams(self, k: int, now: int) -> None:
        silent = self.health.skin_silence_ns(now)
        if self.rig.info.skin_channels and silent > self.skin_timeout_ns:
            raise TickFault(
                "skin_timeout",
                self.rig.info.skin_device,
                f"no skin frame for {silent * 1e-6:.1f} ms "
                f"(> {self.skin_timeout_ns * 1e-6:.1f} ms) at tick {k}",
                k,
            )
        if (
            self.mocap_timeout_ns is not None
            and self.rig.info.mocap_rate_hz > 0
            and self.health.mocap_silence_ns(now) > self.mocap_timeout_ns
        ):
            raise TickFault(
                "mocap_timeout",
                self.rig.info.mocap_device,
                f"no mocap frame for {self.health.mocap_silence_ns(now) * 1e-6:.0f} ms "
                f"(> {self.mocap_timeout_ns * 1e-6:.0f} ms) at tick {k}",
                k,
            )

    def log_pending(self) -> None:
        """Log the frames and events taken without a command: before tick 0, at the tick that
        ended the session, or the one a fault or a signal cut short."""
        tk = self.tick_state
        if self.log is not None and (tk.skins or tk.mocaps or tk.events):
            self.log.put(
                _messages, TickLog(tk.k, tk.now_ns, tk.skins, tk.mocaps, self._bodies, tk.events)
            )
            tk.skins, tk.mocaps, tk.events = [], [], []

    def vent(self) -> None:
        """Vent, and log the vent only if it happened (``stats.vent``)."""
        rig = self.rig
        try:
            sent = rig.vent()
        except RigError as e:
            lost = isinstance(e, DeviceLost)
            self.stats.vent = f"failed: {e}" + (" (the port is gone)" if lost else "")
            return
        self.stats.vent = "acknowledged"
        if self.log is not None:
            t = rig.now_ns()
            data = schema.encode_pwm(-1, sent)
            self.log.put(list, [(schema.PWM.name, t, data, t)])

    def finish_stats(self) -> SessionStats:
        st, h = self.stats, self.health
        if self.late:
            st.late_p99_ms = _percentile_ms(self.late, 99)
            st.late_max_ms = max(self.late) * 1e-6
            st.compute_p50_ms = _percentile_ms(self.compute, 50)
            st.compute_p99_ms = _percentile_ms(self.compute, 99)
            st.compute_max_ms = max(self.compute) * 1e-6
            st.command_p99_ms = _percentile_ms(self.command, 99)
            st.cpu_p99_ms = _percentile_ms(self.cpu, 99)
        st.skin_frames, st.skin_lost, st.skin_resets = h.skin_frames, h.skin_lost, h.skin_resets
        st.max_skin_silence_ms = h.max_skin_silence_ns * 1e-6
        st.mocap_frames, st.mocap_gaps = h.mocap_frames, h.mocap_gaps
        st.mocap_tracking_lost = h.mocap_tracking_lost
        return st


def run_session(
    rig: Rig,
    policy: Policy,
    out: str | Path | None,
    cfg: SessionConfig | None = None,
    session_metadata: dict[str, Any] | None = None,
    attachments: dict[str, tuple[str, bytes]] | None = None,
    on_progress: Callable[[Session], None] | None = None,
    progress_interval_s: float = 0.25,
    on_end: Callable[[Session], dict[str, Any]] | None = None,
    live: LiveServer | None = None,
) -> SessionStats:
    """Run ``policy`` on ``rig`` and log the session to the MCAP file ``out`` (None: no file).

    ``live`` serves every message the file gets, after the file got it, on the file's
    channels (:mod:`skinlearn.record.live`; a slow viewer drops live messages, never records).

    ``on_end`` runs after the vent, before the summary is written: what it returns is merged
    into the summary metadata (the controller's figures). Returns the session's figures; a
    fault finishes the file and raises :class:`SessionFault`; a signal ends the session with
    ``ended = "interrupted"``. A rig that fails to connect raises its :class:`RigError` and
    writes no file; so does a file that cannot be created.
    """
    cfg = cfg or SessionConfig()
    wall0 = time.monotonic()
    commit = git_commit()
    with stop_signals() as signals:  # the whole session, its set-up too
        rig.connect()
        writer: SessionWriter | None = None
        try:
            info = rig.info  # after connect: the hardware rig learns the mocap rate there
            policy.start(rig, cfg)
            session = Session(rig, policy, cfg)
            signals.held = True  # a signal now waits until the file has its header
            if out is not None:
                writer = SessionWriter(
                    out,
                    channel_metadata=schema.channel_metadata(info),
                    pose_bodies=(info.base_body, info.tip_body),
                    flush_interval_s=cfg.flush_interval_s,
                    extra_topics=policy.topics,
                )
                writer.metadata("session", {
                    "software": f"skinlearn {__version__}",
                    "git_commit": commit,
                    "start_time_utc": datetime.now(UTC).isoformat(),
                    "rate_hz": cfg.rate_hz,
                    "duration_s": policy.duration_s,
                    "warmup_end_s": policy.warmup_end_s,
                    "notes": cfg.notes,
                    "rig": dataclasses.asdict(info),
                    "session_config": dataclasses.asdict(cfg),
                    **policy.metadata(),
                    **(session_metadata or {}),
                })  # fmt: skip
                for name, (media_type, data) in (attachments or {}).items():
                    writer.attachment(name, media_type, data)
                writer.flush()
                if live is not None:
                    live.advertise(writer.topics, info)
                    writer.tap = live.put
                session.log = SessionLog(writer, threaded=rig.realtime)
                session.stats.path = str(out)
        except BaseException as e:
            with contextlib.suppress(RigError):
                rig.close()  # vents
            if writer is not None:  # nothing was recorded: leave no session-less file
                writer.abandon()
                if writer.path.is_file():  # never a device such as /dev/full
                    writer.path.unlink(missing_ok=True)
            if isinstance(e, OSError):  # the file cannot be created or written: say which
                raise RigError(
                    str(out), f"cannot write the session file ({e.strerror or e})"
                ) from e
            raise
        st = session.stats
        failure: RigError | None = None
        with frozen_heap(between_ticks=rig.realtime):
            session.signals = signals
            try:
                signals.held = False  # held since the file's creation: nothing ends it unfinished
                signals.raise_pending()  # one that came during the set-up
                session.start()
                last = 0.0
                for k in range(st.planned_ticks):
                    if not session.tick(k):
                        break
                    if rig.realtime:
                        collect_young()  # after the tick, not inside one
                    if on_progress is not None and time.monotonic() - last >= progress_interval_s:
                        last = time.monotonic()
                        on_progress(session)
                st.ended = "completed"
            except KeyboardInterrupt as e:  # Interrupted names its signal; a bare one is SIGINT
                signum = e.signum if isinstance(e, Interrupted) else signal.SIGINT
                st.ended, st.signal = "interrupted", signal.Signals(signum).name
            except RigError as e:
                failure = e
                st.ended, st.fault, st.fault_device = "fault", e.message, e.device
                st.fault_kind = e.kind if isinstance(e, TickFault) else "device"
                st.fault_tick = e.tick if isinstance(e, TickFault) else st.ticks
            finally:
                signals.shielded = True  # the clean-up must finish
                if st.ended == "running":  # an unexpected exception is on its way out
                    st.ended = "error"
                session.log_pending()  # the frames the last tick took: nothing recorded is lost
                session.vent()
                t_end = rig.now_ns()
                with contextlib.suppress(RigError):
                    rig.close()
                log = session.log
                if log is not None and st.ended == "fault" and st.fault_kind != "log_failed":
                    session.event(t_end, "fault", st.fault, st.fault_device)
                kind = {"completed": "stop", "interrupted": "interrupted"}.get(st.ended)
                if kind is not None:
                    message = st.ended + (f" by {st.signal}" if st.signal else "")
                    session.event(t_end, kind, message)
                if log is not None:
                    log.close()  # writes what is still queued, on this thread
                    if log.error is not None and st.fault_kind != "log_failed":
                        failure = failure or RigError(str(out), "")
                        st.ended, st.fault_kind, st.fault_device = "fault", "log_failed", str(out)
                        st.fault = f"writing the session file failed ({log.error})"
                session.finish_stats()
                extra = on_end(session) if on_end is not None else {}
                st.wall_s = time.monotonic() - wall0
                if writer is not None:
                    st.messages = writer.messages
                    _finish_file(writer, log, {**st.as_dict(), **extra})
            if on_progress is not None:
                on_progress(session)
        if failure is not None:
            raise SessionFault(st.fault_device, st.fault, st) from failure
        return st


def _finish_file(writer: SessionWriter, log: SessionLog | None, summary: dict[str, Any]) -> None:
    """The summary and the file's end; a file that cannot take them (a full disk) is closed
    as it is — the robot is vented, and ``inspect --repair`` recovers its complete chunks."""
    try:
        if log is None or log.error is None:
            writer.metadata("summary", summary)
        writer.close()
    except Exception:
        writer.abandon()


def record(
    rig: Rig,
    actuation: Any,
    out: str | Path,
    cfg: SessionConfig | None = None,
    session_metadata: dict[str, Any] | None = None,
    attachments: dict[str, tuple[str, bytes]] | None = None,
    on_progress: Callable[[SessionStats], None] | None = None,
    progress_interval_s: float = 0.25,
    live: LiveServer | None = None,
) -> SessionStats:
    """Record an open-loop ``actuation`` (a Schedule, the step experiment) into ``out``."""
    show = (lambda s: on_progress(s.stats)) if on_progress is not None else None
    return run_session(
        rig, ActuationPolicy(actuation), out, cfg, session_metadata, attachments, show,
        progress_interval_s, live=live,
    )  # fmt: skip

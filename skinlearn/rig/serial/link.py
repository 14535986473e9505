"""Host links to the two boards over pyserial: any ``serial_for_url`` URL or device path.

:class:`BoardPort` owns one port (a reader thread stamps every chunk with
``time.monotonic_ns()`` and decodes it); :class:`SkinLink` and :class:`ValveLink` listen to it.
A combined board (one board doing both) is one :class:`BoardPort` shared by a
:class:`SkinLink` and a :class:`ValveLink`::

    port = BoardPort("/dev/ttyACM0")
    skin, valves = SkinLink(port), ValveLink(port)

A port that vanishes (serial error, ``OSError``, end of file on a pty, a closed socket) makes
every later call raise :class:`~skinlearn.rig.base.DeviceLost` naming the port.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import serial

from skinlearn.frames import SkinFrame
from skinlearn.rig.base import Closing, DeviceLost, RigError
from skinlearn.rig.health import StreamHealth
from skinlearn.rig.serial.protocol import (
    BAUD,
    PROTOCOL_VERSION,
    DecoderStats,
    DutyAck,
    Identify,
    LineDecoder,
    Message,
    Nak,
    SetDuty,
    SetRate,
    SkinData,
    SkinIdentity,
    StartStream,
    StopStream,
    ValveIdentity,
    WatchdogTrip,
    duty_to_permille,
    encode,
    permille_to_duty,
)

log = logging.getLogger(__name__)

Listener = Callable[[Message, int], None]
"""Called from the reader thread with each message and its receipt time (host ns)."""


class BoardPort(Closing):
    """One serial port, owned by a reader thread.

    Args:
        port: a pyserial URL or device path (``/dev/ttyACM0``, ``COM3``, ``socket://h:p``,
            ``loop://``, a pty's ``/dev/pts/N``), or an open ``serial.SerialBase`` (then
            owned by this object).
        baudrate: line rate in baud.
        read_timeout_s: how long one read waits for a byte, in s (bounds :meth:`close`).
        write_timeout_s: how long a write may block before the port counts as lost, in s.

    Listeners run in the reader thread with :attr:`cond` held; they must be quick. Waiters
    hold :attr:`cond` and wait on it: it is notified after every chunk and when the port is
    lost.
    """

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = BAUD,
        read_timeout_s: float = 0.05,
        write_timeout_s: float = 0.5,
    ) -> None:
        if isinstance(port, str):
            self.name = port
            try:
                self._serial = serial.serial_for_url(
                    port, baudrate=baudrate, timeout=read_timeout_s, write_timeout=write_timeout_s
                )
            except (serial.SerialException, OSError, ValueError) as e:
                raise RigError(port, f"cannot open serial port: {e}") from e
        else:
            self.name = str(port.port) if port.port else repr(port)
            self._serial = port
            self._serial.timeout = read_timeout_s
            self._serial.write_timeout = write_timeout_s
        self.decoder = LineDecoder()
        self.cond = threading.Condition()
        self._listeners: list[Listener] = []
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self.lost: str | None = None  # why the port was lost, None while it works
        self._thread: threading.Thread | None = None

    # --- state -------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._stop.is_set()

    def check(self) -> None:
        """Raise :class:`DeviceLost` if the port is gone, :class:`RigError` if closed."""
        if self.lost is not None:
            raise DeviceLost(self.name, f"serial port lost: {self.lost}")
        if self._stop.is_set():
            raise RigError(self.name, "port is closed")

    def stats(self) -> DecoderStats:
        """A copy of the decoder's counters."""
        with self.cond:
            return dataclasses.replace(self.decoder.stats)

    # --- listeners and the reader thread -------------------------------------------------------

    def add_listener(self, listener: Listener) -> None:
        """Register ``listener`` and start the reader thread if it is not running."""
        with self.cond:
            self._listeners.append(listener)
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name=f"serial-reader {self.name}", daemon=True
                )
                self._thread.start()

    def remove_listener(self, listener: Listener) -> None:
        with self.cond:
            if listener in self._listeners:
                self._listeners.remove(listener)

    def _run(self) -> None:
        ser = self._serial
        while not self._stop.is_set():
            try:
                data = ser.read(max(1, ser.in_waiting))
            except Exception as e:  # serial.SerialException, OSError, a port closed under us
                if not self._stop.is_set():
                    self._set_lost(f"{type(e).__name__}: {e}")
                return
            if not data:
                continue
            now_ns = time.monotonic_ns()
            with self.cond:
                for msg in self.decoder.feed(data):
                    for listener in self._listeners:
                        try:
                            listener(msg, now_ns)
                        except Exception:
                            log.exception("%s: listener failed on %r", self.name, msg)
                self.cond.notify_all()

    def _set_lost(self, reason: str) -> None:
        with self.cond:
            if self.lost is None:
                self.lost = reason
                log.error("%s: serial port lost: %s", self.name, reason)
            self.cond.notify_all()

    # --- writing and waiting -------------------------------------------------------------------

    def write(self, data: bytes) -> None:
        """Send ``data``; raises :class:`DeviceLost` if the port is (or turns out to be) gone.

        On a POSIX port (pyserial opens it non-blocking) the line goes to the OS in one
        ``os.write``; pyserial's own write, with its timeout, sends whatever did not fit. That
        skips pyserial's wait-for-writable ``select`` after every write: ~18 µs of a tick."""
        self.check()
        with self._write_lock:
            try:
                fd, sent = getattr(self._serial, "fd", None), 0
                if isinstance(fd, int):
                    try:
                        sent = os.write(fd, data)
                    except BlockingIOError:
                        sent = 0
                if sent < len(data):
                    self._serial.write(data[sent:])
            except Exception as e:  # serial.SerialException (incl. write timeout), OSError
                self._set_lost(f"{type(e).__name__}: {e}")
        self.check()

    def request(
        self,
        line: bytes,
        done: Callable[[], bool],
        *,
        timeout_s: float,
        retry_s: float = 0.25,
        what: str = "request",
    ) -> None:
        """Send ``line`` and resend it every ``retry_s`` until ``done()`` (checked under
        :attr:`cond`) is true.

        Raises:
            DeviceLost: the port vanished meanwhile.
            RigError: no answer within ``timeout_s`` seconds.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            self.write(line)
            wait_s = min(retry_s, deadline - time.monotonic())
            with self.cond:
                self.cond.wait_for(lambda: done() or self.lost is not None, max(0.0, wait_s))
                if done():
                    return
            self.check()
            if time.monotonic() >= deadline:
                raise RigError(self.name, f"no answer to {what} within {timeout_s:g} s")

    def close(self) -> None:
        """Stop the reader thread and close the port. Safe to call twice."""
        if self._stop.is_set():
            return
        self._stop.set()
        cancel = getattr(self._serial, "cancel_read", None)
        if cancel is not None:
            with contextlib.suppress(Exception):
                cancel()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self._serial.close()
        with self.cond:
            self.cond.notify_all()


_Identity = TypeVar("_Identity", SkinIdentity, ValveIdentity)


class _BoardLink(Closing, Generic[_Identity]):
    """What both links share: a port (their own, or a shared :class:`BoardPort` they leave
    open), the board's last identity and its refusals of the commands a link sends."""

    def __init__(self, port: str | BoardPort | serial.SerialBase, baudrate: int) -> None:
        self._owns_port = not isinstance(port, BoardPort)
        self.port = BoardPort(port, baudrate=baudrate) if not isinstance(port, BoardPort) else port
        self.name = self.port.name
        self.identity: _Identity | None = None
        self._identities = 0
        self._naks: list[Nak] = []

    def _command(
        self, msg: Message, accept: Callable[[_Identity], bool], timeout_s: float, board: str
    ) -> _Identity:
        """Send ``msg`` until the board refuses it or answers with an identity ``accept``s;
        check that identity's protocol version and return it."""
        with self.port.cond:
            seen, naks = self._identities, len(self._naks)

        def done() -> bool:
            if any(n.msg_type == msg.TYPE for n in self._naks[naks:]):
                return True
            return self._identities > seen and self.identity is not None and accept(self.identity)

        self.port.request(encode(msg), done, timeout_s=timeout_s, what=f"{msg.TYPE} ({board})")
        with self.port.cond:
            refused = [n for n in self._naks[naks:] if n.msg_type == msg.TYPE]
            identity = self.identity
        if refused:
            raise RigError(self.name, f"{board} board refused {msg.TYPE}: {refused[0].reason}")
        assert identity is not None
        if identity.protocol != PROTOCOL_VERSION:
            raise RigError(
                self.name,
                f"board speaks protocol {identity.protocol}, this host speaks {PROTOCOL_VERSION}",
            )
        return identity

    _on_message: Listener  # each link's handler of its board's messages

    def close(self) -> None:
        """Stop listening; closes the port if this link opened it. Safe to call twice."""
        self.port.remove_listener(self._on_message)
        if self._owns_port:
            self.port.close()


# --- skin ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SkinLinkStats:
    """Counters of a :class:`SkinLink`.

    Attributes:
        frames: skin frames received.
        gaps: frames lost (sequence numbers skipped).
        resets: board resets detected (see :class:`~skinlearn.rig.health.StreamHealth`).
        dropped: frames thrown away because :meth:`SkinLink.read` was not called for too long.
        naks: refusals received.
        decoder: the port's line-decoder counters (garbage, bad checksums, ...).
    """

    frames: int
    gaps: int
    resets: int
    dropped: int
    naks: int
    decoder: DecoderStats

    @property
    def errors(self) -> int:
        """Lines thrown away by the decoder."""
        return self.decoder.errors


class SkinLink(_BoardLink[SkinIdentity]):
    """The skin board's stream as :class:`~skinlearn.frames.SkinFrame` s.

    Args:
        port: a URL or device path, an open ``serial.SerialBase``, or a shared
            :class:`BoardPort` (for a combined board; then :meth:`close` leaves it open).
        baudrate: line rate in baud.
        max_buffered: frames kept between two :meth:`read` calls (older ones are dropped
            and counted); 10 s at 250 Hz by default.

    The board streams from boot; the link only listens until asked for something.
    """

    def __init__(
        self,
        port: str | BoardPort | serial.SerialBase,
        *,
        baudrate: int = BAUD,
        max_buffered: int = 2500,
    ) -> None:
        super().__init__(port, baudrate)
        self.health = StreamHealth()  # of every frame received, read or dropped
        self._frames: deque[SkinFrame] = deque(maxlen=max_buffered)
        self._dropped = 0
        self.port.add_listener(self._on_message)

    def _on_message(self, msg: Message, host_time_ns: int) -> None:
        match msg:
            case SkinData():
                status = self.health.skin(msg.seq, msg.device_time_us, host_time_ns)
                if status == "reset":
                    log.warning("%s: skin board reset (seq %d)", self.name, msg.seq)
                if len(self._frames) == self._frames.maxlen:
                    self._dropped += 1  # the append below drops the oldest
                self._frames.append(SkinFrame(msg.seq, msg.device_time_us, msg.adc, host_time_ns))
            case SkinIdentity():
                self.identity = msg
                self._identities += 1
            case Nak(msg_type="I" | "R" | "G" | "H"):
                self._naks.append(msg)

    def read(self) -> list[SkinFrame]:
        """Every frame received since the last call, oldest first.

        Raises:
            DeviceLost: the port vanished and every frame received before has been returned.
        """
        with self.port.cond:
            frames = list(self._frames)
            self._frames.clear()
        if not frames:
            self.port.check()
        return frames

    @property
    def stats(self) -> SkinLinkStats:
        with self.port.cond:
            h = self.health
            return SkinLinkStats(
                h.skin_frames,
                h.skin_lost,
                h.skin_resets,
                self._dropped,
                len(self._naks),
                self.port.stats(),
            )

    def identify(self, timeout_s: float = 1.0) -> SkinIdentity:
        """Ask the board what it is (``I``); retries every 0.25 s within ``timeout_s`` s.

        Allow ~2 s after opening a real Arduino: opening the port resets it.
        """
        return self._command(Identify(), lambda ident: True, timeout_s, "skin")

    def set_rate(self, rate_hz: int, timeout_s: float = 1.0) -> SkinIdentity:
        """Set the frame rate in Hz (``R``). Raises :class:`RigError` if the board refuses."""
        return self._command(
            SetRate(rate_hz), lambda ident: ident.rate_hz == rate_hz, timeout_s, "skin"
        )

    def start(self, timeout_s: float = 1.0) -> SkinIdentity:
        """Start streaming (``G``)."""
        return self._command(StartStream(), lambda ident: ident.streaming, timeout_s, "skin")

    def stop(self, timeout_s: float = 1.0) -> SkinIdentity:
        """Stop streaming (``H``); frames already on the way still arrive."""
        return self._command(StopStream(), lambda ident: not ident.streaming, timeout_s, "skin")


# --- valves ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ValveLinkStats:
    """Counters of a :class:`ValveLink`.

    Attributes:
        commands: :meth:`ValveLink.set_duty` calls.
        sent: ``P`` lines sent, keep-alive resends included.
        acks: acknowledgements received.
        watchdog_trips: times the board vented on its own (its watchdog).
        naks: refusals received.
        decoder: the port's line-decoder counters.
    """

    commands: int
    sent: int
    acks: int
    watchdog_trips: int
    naks: int
    decoder: DecoderStats


class ValveLink(_BoardLink[ValveIdentity]):
    """PWM duties for the valve board, with acknowledgements and a keep-alive.

    Args:
        port, baudrate: as for :class:`SkinLink`.
        compartments: duties per command (A, B).
        max_duty: the host's duty ceiling as a fraction of the PWM period; :meth:`identify`
            lowers it to the board's own ceiling if that is lower.
        keepalive_s: the last command is resent when nothing was sent for this long, in s,
            so the board's 200 ms watchdog does not trip while the host is idle.
        ack_timeout_s: :meth:`set_duty` raises :class:`DeviceLost` when commands have gone
            unacknowledged for this long, in s.

    Call :meth:`identify` first: it learns the board's ceiling and waits for the board to
    boot (opening a real Arduino's port resets it).
    """

    def __init__(
        self,
        port: str | BoardPort | serial.SerialBase,
        *,
        compartments: int = 2,
        max_duty: float = 1.0,
        keepalive_s: float = 0.05,
        ack_timeout_s: float = 1.0,
        baudrate: int = BAUD,
    ) -> None:
        super().__init__(port, baudrate)
        self.compartments = compartments
        self.max_duty = max_duty
        self.keepalive_s = keepalive_s
        self.ack_timeout_s = ack_timeout_s
        self.applied: tuple[float, ...] | None = None  # what the board last applied, if known
        self._last_ack: DutyAck | None = None
        self._acks = 0
        self._trips = 0
        self._commands = 0
        self._sent = 0
        self._tag = 0
        self._line: bytes | None = None  # the last command, resent as the keep-alive
        self._last_sent_ns = 0
        self._unacked_since_ns: int | None = None
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._keepalive: threading.Thread | None = None
        self.expect_trips = False  # a watchdog trip is logged as a warning unless expected
        self.port.add_listener(self._on_message)

    def _on_message(self, msg: Message, host_time_ns: int) -> None:
        match msg:
            case DutyAck():
                self._acks += 1
                self._last_ack = msg
                self.applied = permille_to_duty(msg.duty_permille)
                if msg.tag == self._tag:
                    self._unacked_since_ns = None
            case WatchdogTrip():
                self._trips += 1
                self.applied = (0.0,) * self.compartments
                level = logging.DEBUG if self.expect_trips else logging.WARNING
                log.log(level, "%s: valve board watchdog vented (trip %d)", self.name, msg.count)
            case ValveIdentity():
                self.identity = msg
                self._identities += 1
            case Nak(msg_type="I" | "P"):
                self._naks.append(msg)

    @property
    def stats(self) -> ValveLinkStats:
        with self.port.cond:
            return ValveLinkStats(
                self._commands,
                self._sent,
                self._acks,
                self._trips,
                len(self._naks),
                self.port.stats(),
            )

    def identify(self, timeout_s: float = 1.0) -> ValveIdentity:
        """Ask the board what it is (``I``), retrying every 0.25 s within ``timeout_s`` s.

        Checks the protocol version and the compartment count, and lowers :attr:`max_duty`
        to the board's ceiling.
        """
        identity = self._command(Identify(), lambda ident: True, timeout_s, "valve")
        if identity.compartments != self.compartments:
            raise RigError(
                self.name,
                f"board drives {identity.compartments} compartments, expected {self.compartments}",
            )
        self.max_duty = min(self.max_duty, identity.max_duty_permille / 1000)
        return identity

    def set_duty(
        self, duty: Sequence[float], *, wait: bool = False, timeout_s: float = 0.2
    ) -> tuple[float, ...]:
        """Command a PWM duty per compartment, as fractions of the period in [0, :attr:`max_duty`].

        The link does not clamp (the rig does, once: ``Rig.set_pwm``): a duty outside
        [0, max_duty], or NaN, is refused with ValueError. Duties go out as per mille. With
        ``wait`` the call blocks until the acknowledgement and returns the duties the board
        applied (after its own clamping); else it returns the duties sent, at once.

        Raises:
            DeviceLost: the port vanished, or commands went unacknowledged for
                ``ack_timeout_s``.
            RigError: ``wait`` and no acknowledgement within ``timeout_s`` s, or the board
                refused the command.
            ValueError: not one duty per compartment.
        """
        if len(duty) != self.compartments or not all(0.0 <= d <= self.max_duty for d in duty):
            raise ValueError(
                f"{self.name}: duties must be {self.compartments} values in "
                f"[0, {self.max_duty:g}], got {list(duty)}"
            )
        permille = duty_to_permille(duty)
        self.port.check()
        since = self._unacked_since_ns
        if since is not None and time.monotonic_ns() - since > self.ack_timeout_s * 1e9:
            raise DeviceLost(
                self.name, f"valve board has not acknowledged for {self.ack_timeout_s:g} s"
            )
        with self._send_lock:
            self._tag = tag = (self._tag + 1) & 0xFFFF
            self._line = encode(SetDuty(tag, permille))
            self._commands += 1
            naks = self._send(self._line)
        if self._keepalive is None and self.keepalive_s > 0:
            self._keepalive = threading.Thread(
                target=self._keep_alive, name=f"valve-keepalive {self.name}", daemon=True
            )
            self._keepalive.start()
        if not wait:
            return permille_to_duty(permille)
        with self.port.cond:
            self.port.cond.wait_for(
                lambda: (
                    (self._last_ack is not None and self._last_ack.tag == tag)
                    or len(self._naks) > naks
                    or self.port.lost is not None
                ),
                timeout_s,
            )
            ack, refused = self._last_ack, self._naks[naks:]
        self.port.check()
        if refused:
            raise RigError(self.name, f"valve board refused the command: {refused[0].reason}")
        if ack is None or ack.tag != tag:
            raise RigError(self.name, f"no acknowledgement within {timeout_s:g} s")
        return permille_to_duty(ack.duty_permille)

    def vent(self, *, wait: bool = True, timeout_s: float = 0.2) -> tuple[float, ...]:
        """Command zero duty on every compartment (see :meth:`set_duty`)."""
        return self.set_duty([0.0] * self.compartments, wait=wait, timeout_s=timeout_s)

    def _send(self, line: bytes) -> int:
        """Write a command line (call with ``_send_lock`` held); returns the refusals so far."""
        now = time.monotonic_ns()
        with self.port.cond:
            if self._unacked_since_ns is None:
                self._unacked_since_ns = now
            self._sent += 1
            naks = len(self._naks)
        self._last_sent_ns = now
        self.port.write(line)
        return naks

    def _keep_alive(self) -> None:
        period_ns = int(self.keepalive_s * 1e9)
        while not self._stop.wait(self.keepalive_s / 2):
            with self._send_lock:
                if self._line is None or time.monotonic_ns() - self._last_sent_ns < period_ns:
                    continue
                try:
                    self._send(self._line)
                except RigError:
                    return  # the port is gone or closed; the caller hears it on its next call

    def close(self) -> None:
        """Vent (best effort), stop the keep-alive and release the port. Safe to call twice."""
        if not self._stop.is_set() and self.port.lost is None and not self.port.closed:
            try:
                self.vent(wait=True)
            except RigError as e:
                log.warning("%s: could not vent on close: %s", self.name, e)
        self._stop.set()
        if self._keepalive is not None:
            self._keepalive.join(timeout=1.0)
        super().close()

"""The emulated rig: the twin in real time behind the same I/O as the hardware.

Two pseudo-terminals behave as the two boards — the same line protocol, the same firmware
safety rules, via the board models of :mod:`skinlearn.rig.serial.boards` (clamp, vent at boot,
200 ms watchdog) — and a NatNet server on 127.0.0.1 streams the rigid bodies on every ring
(base, ring1 … tip) at the twin's mocap rate. A twin of n segments has 2n compartments on the
valve board and its skins on the skin board, and the rig TOML it writes names each segment's
(``[[segments]]``). A host connects to it with the hardware rig (:mod:`skinlearn.rig.hardware`)
exactly as to the real thing, so the hardware path runs without hardware.

One thread owns it all and runs every ``step_s``: feed the valve board what the host sent,
check its watchdog, apply its duties to the twin, advance the twin to now, and send what the
devices would have sent by now: one skin line per sample the twin's skin board took, stamped
with its sample time (so a stall of the emulator's thread delays lines, as a busy USB link
would, but never drops or re-times them), and each mocap frame once its modelled transmit time
has passed.

Faults can be injected (:class:`Fault`, ``skinlearn rig emulate --fault``): each one acts in
that loop from its time on, counted from the host's first connection (the first bytes a host
sends to the valve board), so a drill does not depend on how long the host took to start.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Self, get_args

from skinlearn.config import ConfigError, dumps_toml
from skinlearn.rig.base import Closing
from skinlearn.rig.config import (
    MocapLinkConfig,
    RigConfig,
    RigSegment,
    SkinPortConfig,
    ValvePortConfig,
)
from skinlearn.rig.natnet.packets import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    TRACKING_VALID,
    ModelDef,
    NatNetVersion,
    RigidBodyData,
    RigidBodyDescription,
)
from skinlearn.rig.natnet.server import NatNetServer, NatNetServerConfig
from skinlearn.rig.serial.boards import CombinedBoardModel, SkinBoardModel, ValveBoardModel
from skinlearn.rig.serial.protocol import max_rate_hz
from skinlearn.rig.sim import twin_truth
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.twin import make_twin

FaultKind = Literal[
    "mocap-stop", "mocap-nan", "skin-drop", "skin-vanish", "valve-vanish", "freeze", "slow-board"
]
FAULT_KINDS: tuple[FaultKind, ...] = get_args(FaultKind)
SLOW_BOARD_HZ = 25
"""slow-board's skin rate when the spec gives none (a tenth of the boot rate)."""
MAX_FAULT_S = 86_400.0
"""Fault times and durations are at most a day."""


@dataclass(frozen=True)
class Fault:
    """One injected fault, active for ``at_s <= t < at_s + duration_s`` where ``t`` is seconds
    since the host first connected (``duration_s`` None: until the emulator stops).

    Kinds: ``mocap-stop`` (no frames; the server still answers commands), ``mocap-nan`` (the
    base body's position and orientation are NaN, tracking flagged valid), ``skin-drop`` (drop
    the fraction ``value`` of skin lines, evenly spread; default 1 = all; the board's sequence
    numbers still advance, so the host sees gaps), ``skin-vanish`` / ``valve-vanish`` (the
    pseudo-terminal is closed: the host's port errors; permanent), ``freeze`` (the emulator's
    loop does nothing: no line, no frame, no valve command read; afterwards what queued up
    arrives in a burst), ``slow-board`` (the skin board samples at ``value`` Hz, default
    :data:`SLOW_BOARD_HZ`, still reporting its configured rate).
    """

    kind: FaultKind
    at_s: float
    duration_s: float | None = None
    value: float | None = None

    def active(self, t_s: float | None) -> bool:
        return (
            t_s is not None
            and t_s >= self.at_s
            and (self.duration_s is None or t_s < self.at_s + self.duration_s)
        )


def parse_fault(text: str) -> Fault:
    """``KIND[=VALUE]@T[:DURATION]`` (seconds), e.g. ``mocap-stop@1.5``, ``freeze@1:0.5``,
    ``skin-drop=0.5@1:2``, ``slow-board=10@2``. Raises :class:`ConfigError` naming the spec."""

    def fail(why: str) -> ConfigError:
        return ConfigError(f"--fault {text!r}: {why} (form: KIND[=VALUE]@T[:DURATION])")

    def seconds(part: str, what: str) -> float:
        try:
            v = float(part)
        except ValueError:
            raise fail(f"{what} {part!r} is not a number of seconds") from None
        if not 0 <= v <= MAX_FAULT_S:
            raise fail(f"{what} {part} must be in [0, {MAX_FAULT_S:g}] s")
        return v

    head, at, when = text.strip().partition("@")
    if not at:
        raise fail("no '@T'")
    kind, eq, raw_value = head.partition("=")
    if kind not in FAULT_KINDS:
        raise fail(f"unknown kind {kind!r} (kinds: {', '.join(FAULT_KINDS)})")
    start, colon, length = when.partition(":")
    at_s = seconds(start, "time")
    duration = seconds(length, "duration") if colon else None
    if duration == 0:
        raise fail("a duration must be > 0")
    if duration is not None and kind.endswith("vanish"):
        raise fail("a vanished port does not come back: drop ':DURATION'")
    value = {"skin-drop": 1.0, "slow-board": float(SLOW_BOARD_HZ)}.get(kind)  # the defaults
    if eq:
        if value is None:
            raise fail(f"{kind} takes no value")
        try:
            value = float(raw_value)
        except ValueError:
            raise fail(f"value {raw_value!r} is not a number") from None
        if kind == "skin-drop" and not 0 < value <= 1:
            raise fail(f"skin-drop's fraction {raw_value} must be in (0, 1]")
        if kind == "slow-board" and not (value.is_integer() and 1 <= value <= 1000):
            raise fail(f"slow-board's rate {raw_value} must be a whole number of Hz in [1, 1000]")
    return Fault(kind, at_s, duration, value)


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated rig presents itself.

    Attributes:
        twin: the simulated robot.
        combined: one pseudo-terminal for a board doing both (``-DSKINLEARN_COMBINED``).
        max_duty_permille: the valve firmware's clamp.
        natnet_version: the layout streamed (3.0 like Motive 2.x, or 4.1 like Motive 3.x).
        command_port / data_port: NatNet ports (0 for the command port picks a free one).
        multicast: also stream to the multicast group on 127.0.0.1.
        step_s: the emulator's loop period.
        faults: injected faults (:class:`Fault`).
    """

    twin: TwinConfig = field(default_factory=TwinConfig)
    combined: bool = False
    max_duty_permille: int = 900
    natnet_version: str = "3.0"
    command_port: int = DEFAULT_COMMAND_PORT
    data_port: int = DEFAULT_DATA_PORT
    multicast: bool = True
    multicast_group: str = DEFAULT_MULTICAST_GROUP
    step_s: float = 0.0005
    faults: tuple[Fault, ...] = ()


class _Pty:
    """The board's end of a pseudo-terminal; the host opens :attr:`path`."""

    def __init__(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave  # kept open so the line exists while no host has it open
        os.set_blocking(self.master, False)
        self.closed = False

    def read(self) -> bytes:
        if self.closed:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def write(self, data: bytes) -> None:
        if data and not self.closed:
            with contextlib.suppress(BlockingIOError, OSError):
                os.write(self.master, data)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            for fd in (self.master, self._slave):
                with contextlib.suppress(OSError):
                    os.close(fd)


@dataclass
class EmulatorStats:
    skin_frames_sent: int = 0
    mocap_frames_sent: int = 0
    watchdog_trips: int = 0
    skin_lines_dropped: int = 0


class EmulatedRig(Closing):
    """Runs the twin in real time behind two pseudo-terminals and a NatNet server."""

    def __init__(self, cfg: EmulatorConfig | None = None) -> None:
        self.cfg = cfg = cfg or EmulatorConfig()
        self.twin = make_twin(cfg.twin)
        board = cfg.twin.skin_board
        most = max_rate_hz(len(board.channels))
        if round(board.rate_hz) > most:
            raise ConfigError(
                f"twin skin_board.rate_hz = {board.rate_hz:g} Hz: a skin board of "
                f"{len(board.channels)} channels streams at most {most} Hz at 115200 baud "
                "(set [skin_board] rate_hz in the twin config)"
            )
        self.skin_board = SkinBoardModel(channels=len(board.channels), rate_hz=round(board.rate_hz))
        self.valve_board = ValveBoardModel(
            compartments=len(cfg.twin.compartments), max_duty_permille=cfg.max_duty_permille
        )
        self.combined = (
            CombinedBoardModel(self.skin_board, self.valve_board) if cfg.combined else None
        )
        self.skin_pty = _Pty()
        self.valve_pty = self.skin_pty if cfg.combined else _Pty()
        bodies = zip(self.twin.mocap.names, self.twin.mocap.ids, strict=True)
        self.server = NatNetServer(
            NatNetServerConfig(
                app_name="skinlearn emulator",
                natnet_version=NatNetVersion.parse(cfg.natnet_version),
                frame_rate_hz=cfg.twin.mocap.rate_hz,
                command_port=cfg.command_port,
                data_port=cfg.data_port,
                multicast=cfg.multicast,
                multicast_group=cfg.multicast_group,
                multicast_ttl=0,
            ),
            model=ModelDef(tuple(RigidBodyDescription(name, i) for name, i in bodies)),
        )
        for f in cfg.faults:
            if f.kind == "slow-board" and (f.value or 0) >= self.skin_board.rate_hz:
                raise ConfigError(
                    f"--fault slow-board={f.value:g}: the skin board runs at "
                    f"{self.skin_board.rate_hz} Hz; a slow board needs a lower rate"
                )
        self.stats = EmulatorStats()
        self._host_t0_ns: int | None = None  # when the host first sent the valve board a byte
        self._drop_credit = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mocap_on = True
        self._error: BaseException | None = None
        self._t0_ns = 0
        self.tap: Callable[[str, int, Any], None] | None = None
        """Told what the devices sent, on the emulator's thread, as (kind, time, what):
        ("skin", SkinFrame), ("mocap", MocapFrame), ("duty", the duties the valve board
        applies, on a change) and ("truth", the twin's state, at each mocap frame); the time is
        the twin's (ns since the emulator started). The live view sets it."""
        self._tapped_duty: tuple[float, ...] = ()

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> Self:
        # everything allocated so far (modules, the twin) is long-lived: keep the cyclic
        # garbage collector from re-scanning it (skinlearn.realtime), as frozen_heap does
        gc.collect()
        gc.freeze()
        self.server.start()
        self._t0_ns = time.monotonic_ns()  # the boards boot at 0 µs on their clocks
        if self.combined is not None:
            self.skin_pty.write(self.combined.boot(0))
        else:
            self.skin_pty.write(self.skin_board.boot(0))
            self.valve_pty.write(self.valve_board.boot(0))
        self._thread = threading.Thread(target=self._run, name="rig-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.server.close()
        self.skin_pty.close()
        self.valve_pty.close()

    def __enter__(self) -> Self:
        return self.start()

    def check(self) -> None:
        """Re-raise an error of the emulator's thread."""
        if self._error is not None:
            raise self._error

    # -- faults, for tests and demonstrations -------------------------------------------------
    def vanish_skin_port(self) -> None:
        """The skin board's cable is pulled: its pseudo-terminal disappears."""
        self.skin_pty.close()

    def stop_mocap(self) -> None:
        """The mocap stream stops (Motive paused); the server still answers commands."""
        self._mocap_on = False

    def fault_clock_s(self, t_ns: int | None = None) -> float | None:
        """Seconds since the host first connected (None before): the faults' time base."""
        if self._host_t0_ns is None:
            return None
        if t_ns is None:
            t_ns = time.monotonic_ns() - self._t0_ns
        return (t_ns - self._host_t0_ns) * 1e-9

    def active_faults(self, t_ns: int | None = None) -> list[Fault]:
        t_s = self.fault_clock_s(t_ns)
        return [f for f in self.cfg.faults if f.active(t_s)]

    # -- where to connect ---------------------------------------------------------------------
    def rig_config(self, max_duty: float = 1.0) -> RigConfig:
        """The hardware rig config that connects to this emulator (with n > 1 segments, one
        ``[[segments]]`` table each: its compartments, the skins on it, its ring bodies)."""
        tw = self.cfg.twin
        m = tw.mocap
        channels = tuple(tw.skin_board.channels)
        names = self.twin.mocap.names
        segments: tuple[RigSegment, ...] = ()
        if tw.segments > 1:
            on = tw.skin_chambers
            segments = tuple(
                RigSegment(
                    compartments=tw.compartments[2 * i : 2 * i + 2],
                    skins=tuple(c for c in channels if on[c][0] == i),
                    bodies=names[i : i + 2],
                )
                for i in range(tw.segments)
            )
        return RigConfig(
            kind="hardware",
            max_duty=max_duty,
            skin=SkinPortConfig(
                port=self.skin_pty.path,
                rate_hz=tw.skin_board.rate_hz,
                channels=channels,
            ),
            valves=ValvePortConfig(port=self.valve_pty.path, compartments=tw.compartments),
            segments=segments,
            mocap=MocapLinkConfig(
                server="127.0.0.1",
                local="127.0.0.1",
                multicast=False,
                command_port=self.server.command_port,
                data_port=self.cfg.data_port,
                base_body=m.base_body,
                tip_body=m.tip_body,
                ring_bodies=names if tw.segments > 1 else (),
                normal_in_base=self.twin.normal_in_base,
            ),
        )

    def write_rig_toml(self, path: str | Path) -> Path:
        path = Path(path)
        partial = path.with_name(path.name + ".partial")  # a reader never sees half a file
        partial.write_text(
            "# Connects to a running `skinlearn rig emulate`.\n"
            + dumps_toml(replace(self.rig_config(), twin=TwinConfig())).split("[twin]")[0]
        )
        partial.replace(path)
        return path

    # -- the loop -----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._step(time.monotonic_ns() - self._t0_ns)
                time.sleep(self.cfg.step_s)
        except BaseException as e:  # surfaced by check()
            self._error = e

    def _step(self, t_ns: int) -> None:
        now_us = t_ns // 1000
        active = {f.kind: f for f in self.active_faults(t_ns)}
        if "freeze" in active:
            return
        if "skin-vanish" in active:
            self.skin_pty.close()
        if "valve-vanish" in active:
            self.valve_pty.close()
        valve = self.combined if self.combined is not None else self.valve_board
        data = self.valve_pty.read()
        if data and self._host_t0_ns is None:
            self._host_t0_ns = t_ns
        self.valve_pty.write(valve.feed(data, now_us))  # no bytes: the watchdog check alone
        self.stats.watchdog_trips = self.valve_board.trips
        duty = self.valve_board.duty
        tap = self.tap
        if tap is not None and duty != self._tapped_duty:
            self._tapped_duty = duty
            tap("duty", t_ns, duty)
        self.twin.set_duty(*duty)
        self.twin.advance(t_ns)
        twin, board = self.twin, self.skin_board
        if self.combined is None:
            self.skin_pty.write(board.feed(self.skin_pty.read(), now_us))
        slow = active.get("slow-board")
        rate = round(slow.value or 0) if slow is not None else board.rate_hz
        if rate != round(twin.skin_rate_hz):
            twin.set_skin_rate(rate)
        drop = active.get("skin-drop")
        lines = []
        while twin.skin_out:
            sample = twin.skin_out.popleft()
            line = board.frame(sample.adc, sample.device_time_us)  # b"" while the host stopped it
            if line and drop is not None:
                self._drop_credit += drop.value or 0.0
                if self._drop_credit >= 1.0:
                    self._drop_credit -= 1.0
                    self.stats.skin_lines_dropped += 1
                    continue
            if line:
                lines.append(line)
                if tap is not None:
                    tap("skin", t_ns, sample)
        if lines:
            self.skin_pty.write(b"".join(lines))
            self.stats.skin_frames_sent += len(lines)
        while twin.mocap_out and twin.mocap_out[0].host_time_ns <= t_ns:
            f = twin.mocap_out.popleft()
            if not self._mocap_on or "mocap-stop" in active:
                continue
            nan_id = self.cfg.twin.mocap.base_id if "mocap-nan" in active else None
            bodies = [
                RigidBodyData(
                    b.id,
                    (math.nan,) * 3 if b.id == nan_id else b.position_m,
                    (math.nan,) * 4 if b.id == nan_id else b.orientation,
                    b.mean_error_m,
                    TRACKING_VALID if b.valid else 0,
                )
                for b in f.bodies
            ]
            self.server.send_frame(f.frame_number, bodies, latency_s=f.latency_s)
            self.stats.mocap_frames_sent += 1
            if tap is not None and nan_id is None:  # a NaN frame carries no pose to show
                tap("mocap", t_ns, f)
                tap("truth", t_ns, twin_truth(twin))

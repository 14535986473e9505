"""SkinLink and ValveLink over loop://, over a real pty pair talking to the board models, and
when the port vanishes."""

from __future__ import annotations

import itertools
import math
import os
import select
import socket
import statistics
import threading
import time
import tty
from collections.abc import Callable, Iterator, Sequence

import pytest
import serial

from skinlearn.frames import SkinFrame
from skinlearn.rig.base import DeviceLost, RigError
from skinlearn.rig.health import StreamHealth
from skinlearn.rig.serial.boards import CombinedBoardModel, SkinBoardModel, ValveBoardModel
from skinlearn.rig.serial.link import BoardPort, SkinLink, ValveLink
from skinlearn.rig.serial.protocol import (
    DutyAck,
    SkinData,
    SkinIdentity,
    ValveIdentity,
    WatchdogTrip,
    encode,
)

Model = SkinBoardModel | ValveBoardModel | CombinedBoardModel


def wait_until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    """Poll ``cond`` every 2 ms; fail the test if it is not true within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout_s} s")
        pause.wait(0.002)


class PtyBoard:
    """A board model behind a pseudo-terminal, served by a thread: the test's stand-in board.

    The link opens :attr:`path` (the pty's slave side); the thread owns the master side, feeds
    what the host sends to the model with the board clock in µs, and writes the replies and
    whatever the model emits on its own (frames, watchdog trips).
    """

    def __init__(self, model: Model, adc: Sequence[int] = (0, 0)) -> None:
        self.model = model
        self.adc = tuple(adc)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.lock = threading.Lock()
        self._t0_ns = time.monotonic_ns()
        self._reboot = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def now_us(self) -> int:
        """The board's clock: µs since its last boot."""
        return (time.monotonic_ns() - self._t0_ns) // 1000

    def start(self) -> None:
        """Boot the board (call after the link opened the port: opening flushes input)."""
        self._thread.start()

    def reboot(self) -> None:
        """Reset the board as a power cycle would: its clock restarts at 0."""
        with self.lock:
            self._reboot = True

    def _run(self) -> None:
        pending = bytearray()
        while not self._stop.is_set():
            readable, _, _ = select.select([self.master], [], [], 0.001)
            with self.lock:
                if self._reboot:
                    self._t0_ns, self._reboot = time.monotonic_ns(), False
                    out = self.model.boot(0)
                else:
                    out = b""
                now = self.now_us()
                if readable:
                    try:
                        data = os.read(self.master, 4096)
                    except OSError:
                        return
                    out += self.model.feed(data, now)
                if isinstance(self.model, ValveBoardModel):
                    out += self.model.tick(now)
                else:
                    out += self.model.poll(now, self.adc)
            pending += out
            if pending:
                try:  # a UART's transmit buffer: whatever does not fit now goes out later
                    del pending[: os.write(self.master, pending)]
                except BlockingIOError:
                    pass
                except OSError:
                    return

    def close_master(self) -> None:
        """Make the port vanish: stop serving and close the master side."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self.master >= 0:
            os.close(self.master)
            self.master = -1

    def close(self) -> None:
        self.close_master()
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1


@pytest.fixture
def pty_board() -> Iterator[Callable[..., PtyBoard]]:
    boards: list[PtyBoard] = []

    def make(model: Model, adc: Sequence[int] = (0, 0)) -> PtyBoard:
        boards.append(PtyBoard(model, adc))
        return boards[-1]

    yield make
    for b in boards:
        b.close()


def collect(link: SkinLink, n: int, timeout_s: float = 5.0) -> list[SkinFrame]:
    frames: list[SkinFrame] = []

    def enough() -> bool:
        frames.extend(link.read())
        return len(frames) >= n

    wait_until(enough, timeout_s)
    return frames


def median_step_us(frames: list[SkinFrame]) -> float:
    """The typical device-time step, robust to the odd late poll of the serving thread."""
    return statistics.median(
        b.device_time_us - a.device_time_us for a, b in itertools.pairwise(frames)
    )


# --- the stream health (pure) ------------------------------------------------------------------


def test_tracker_counts_gaps() -> None:
    t = StreamHealth()
    ms = 1_000_000
    assert t.skin(10, 40_000, 0) == "first"
    assert t.skin(11, 44_000, 4 * ms) == "ok"
    assert t.skin(14, 56_000, 16 * ms) == "gap"
    assert (t.skin_lost, t.skin_resets, t.skin_frames) == (2, 0, 3)


def test_tracker_handles_wrap_around() -> None:
    t = StreamHealth()
    t.skin(0xFFFF, 2**32 - 1000, 0)
    assert t.skin(0, 3000, 4_000_000) == "ok"  # seq and device time both wrapped
    assert t.skin_resets == 0 and t.skin_lost == 0


@pytest.mark.parametrize(
    ("seq", "time_us", "host_dt_ns"),
    [
        (0, 3_000, 1_500_000_000),  # seq and clock restarted
        (501, 1_000, 4_000_000),  # clock went back
        (500, 2_004_000, 4_000_000),  # seq repeated
        (0, 2_004_000, 4_000_000),  # seq went back
    ],
)
def test_tracker_detects_resets(seq: int, time_us: int, host_dt_ns: int) -> None:
    t = StreamHealth()
    t.skin(500, 2_000_000, 0)
    assert t.skin(seq, time_us, host_dt_ns) == "reset"
    assert t.skin_resets == 1 and t.skin_lost == 0


def test_tracker_detects_reset_hidden_by_the_wrap() -> None:
    # The board ran 50 min (past 2³¹ µs), then rebooted; seq was near its own wrap, so both
    # steps look forward. Only the host clock (1.5 s later, not 21 min) tells.
    t = StreamHealth()
    t.skin(60_000, 3_000_000_000, 0)
    assert t.skin(2, 300_000, 1_500_000_000) == "reset"


# --- loop:// -------------------------------------------------------------------------------------


def test_skin_link_over_loop() -> None:
    ser = serial.serial_for_url("loop://", timeout=0.05)
    with SkinLink(ser) as link:
        before = time.monotonic_ns()
        sent = [SkinData(i, 1000 + 4000 * i, (i, 1023 - i)) for i in range(5)]
        corrupted = bytearray(encode(SkinData(5, 21_000, (5, 1018))))
        corrupted[10] ^= 0x04
        ser.write(b"\x00garbage" + b"".join(encode(f) for f in sent[:3]))
        ser.write(bytes(corrupted) + encode(sent[4])[:9])  # bad CRC, then half a line
        ser.write(encode(sent[4]) + encode(SkinData(0, 500, (0, 0))))  # gap of 1, then a reset
        wait_until(lambda: link.stats.frames == 5)
        frames = link.read()
        after = time.monotonic_ns()
        assert [(f.seq, f.device_time_us, f.adc) for f in frames] == [
            (f.seq, f.device_time_us, f.adc) for f in [*sent[:3], sent[4]]
        ] + [(0, 500, (0, 0))]
        assert all(before <= f.host_time_ns <= after for f in frames)
        assert frames == sorted(frames, key=lambda f: f.host_time_ns)
        stats = link.stats
        assert (stats.gaps, stats.resets) == (1, 1)
        assert stats.decoder.garbage_bytes == len(b"\x00garbage")
        assert stats.decoder.bad_checksums == 1 and stats.decoder.truncated == 1
        assert link.read() == []


def test_valve_link_over_loop_tracks_acks_and_keeps_alive() -> None:
    ser = serial.serial_for_url("loop://", timeout=0.05)
    link = ValveLink(ser, keepalive_s=0.02, ack_timeout_s=0.3)
    try:
        # returns what went out; the P line loops back and is ignored
        assert link.set_duty([0.25, 0.7]) == (0.25, 0.7)
        with pytest.raises(ValueError, match=r"in \[0, 1\], got \[0.25, 1.7\]"):
            link.set_duty([0.25, 1.7])  # the link never clamps: the rig does, once
        ser.write(encode(DutyAck(1, (250, 1000))))
        wait_until(lambda: link.applied == (0.25, 1.0))
        wait_until(lambda: link.stats.sent >= 4, timeout_s=2.0)  # keep-alive resends
        ser.write(encode(WatchdogTrip(1)))
        wait_until(lambda: link.stats.watchdog_trips == 1)
        assert link.applied == (0.0, 0.0)
        t0 = time.monotonic()
        with pytest.raises(RigError, match="no acknowledgement"):
            link.set_duty([0.1, 0.1], wait=True, timeout_s=0.05)
        wait_until(lambda: time.monotonic() - t0 > 0.35)  # unanswered for > ack_timeout_s
        with pytest.raises(DeviceLost, match="has not acknowledged"):
            link.set_duty([0.1, 0.1])
        with pytest.raises(ValueError):
            link.set_duty([0.1])
    finally:
        link.close()


def test_unknown_port_is_a_rig_error() -> None:
    with pytest.raises(RigError, match="cannot open"):
        SkinLink("/dev/does-not-exist-skinlearn")


# --- a real pty pair, the board models behind it ---------------------------------------------


def test_skin_link_streams_from_the_board_model(pty_board: Callable[..., PtyBoard]) -> None:
    board = pty_board(SkinBoardModel(rate_hz=250), adc=(100, 900))
    with SkinLink(board.path) as link:
        board.start()
        assert link.identify(timeout_s=2.0) == SkinIdentity(1, "0.1.0", 2, 250, True)
        frames = collect(link, 60)
        assert all(f.adc == (100, 900) for f in frames)
        assert all((b.seq - a.seq) % 65536 == 1 for a, b in itertools.pairwise(frames))
        assert all(b.device_time_us > a.device_time_us for a, b in itertools.pairwise(frames))
        assert median_step_us(frames) == pytest.approx(4000, rel=0.25)
        assert link.stats.gaps == 0 and link.stats.resets == 0 and link.stats.errors == 0

        assert link.set_rate(100).rate_hz == 100
        link.read()
        frames = collect(link, 20)[2:]
        assert median_step_us(frames) == pytest.approx(10_000, rel=0.25)
        with pytest.raises(RigError, match="refused R: RANGE"):
            link.set_rate(1000)

        assert link.stop().streaming is False
        link.read()  # frames sent before the reply
        link.identify()  # a round trip later, nothing more may have come
        assert link.read() == []
        assert link.start().streaming is True
        assert collect(link, 3)


def test_skin_link_detects_a_board_reset(pty_board: Callable[..., PtyBoard]) -> None:
    board = pty_board(SkinBoardModel())
    with SkinLink(board.path) as link:
        board.start()
        collect(link, 20)
        board.reboot()
        frames = collect(link, 5, timeout_s=5.0)
        wait_until(lambda: link.stats.resets == 1)
        assert link.stats.gaps == 0
        assert any(f.seq == 0 for f in frames)


def test_valve_link_with_the_board_model(pty_board: Callable[..., PtyBoard]) -> None:
    model = ValveBoardModel(max_duty_permille=800)
    board = pty_board(model)
    link = ValveLink(board.path, max_duty=1.0)
    board.start()
    # Before identify the host allows up to 1.0; the board clamps to its own 0.8.
    assert link.set_duty([1.0, 0.2], wait=True, timeout_s=2.0) == (0.8, 0.2)
    assert link.identify() == ValveIdentity(1, "0.1.0", 2, 800)
    assert link.max_duty == 0.8
    with pytest.raises(ValueError, match=r"in \[0, 0.8\]"):
        link.set_duty([0.5, 1.5], wait=True)  # beyond the board's ceiling: refused, not sent
    with pytest.raises(ValueError):
        link.set_duty([math.nan, 0.3], wait=True)
    assert link.set_duty([0.0, 0.3], wait=True) == (0.0, 0.3)
    assert model.duty == (0.0, 0.3)

    # Idle for well over the 200 ms watchdog: the keep-alive holds the valves open.
    t_cmd = board.now_us()
    wait_until(lambda: board.now_us() - t_cmd >= 450_000)
    assert model.trips == 0 and model.duty == (0.0, 0.3)
    assert link.stats.sent >= 4 and link.stats.watchdog_trips == 0

    link.close()  # vents
    assert model.duty == (0.0, 0.0)


def test_watchdog_trips_without_keepalive(pty_board: Callable[..., PtyBoard]) -> None:
    model = ValveBoardModel()
    board = pty_board(model)
    with ValveLink(board.path, keepalive_s=0) as link:
        board.start()
        link.identify(timeout_s=2.0)
        t0 = time.monotonic()
        assert link.set_duty([0.4, 0.0], wait=True) == (0.4, 0.0)
        wait_until(lambda: link.stats.watchdog_trips == 1, timeout_s=2.0)
        assert time.monotonic() - t0 >= 0.2
        assert link.applied == (0.0, 0.0) and model.duty == (0.0, 0.0)


def test_combined_board_on_one_port(pty_board: Callable[..., PtyBoard]) -> None:
    board = pty_board(CombinedBoardModel(SkinBoardModel(), ValveBoardModel()), adc=(1, 2))
    with BoardPort(board.path) as port:
        skin, valves = SkinLink(port), ValveLink(port)
        board.start()
        assert skin.identify(timeout_s=2.0).channels == 2
        assert valves.identify().compartments == 2
        assert valves.set_duty([0.9, 0.1], wait=True) == (0.9, 0.1)
        assert collect(skin, 10)[-1].adc == (1, 2)
        valves.close()
        skin.close()
        assert not port.closed  # shared: the links leave it open
    assert port.closed


# --- vanished ports ---------------------------------------------------------------------------


def _raises_lost_within(call: Callable[[], object], port: str, timeout_s: float = 2.0) -> None:
    t0 = time.monotonic()
    with pytest.raises(DeviceLost) as info:
        while time.monotonic() - t0 < timeout_s + 1:
            call()
            threading.Event().wait(0.002)
    assert time.monotonic() - t0 < timeout_s
    assert info.value.device == port and port in str(info.value)


def test_skin_read_raises_when_the_pty_vanishes(pty_board: Callable[..., PtyBoard]) -> None:
    board = pty_board(SkinBoardModel())
    with SkinLink(board.path) as link:
        board.start()
        collect(link, 5)
        board.close_master()
        _raises_lost_within(link.read, board.path)
        with pytest.raises(DeviceLost):
            link.identify(timeout_s=0.5)


def test_valve_set_raises_when_the_pty_vanishes(pty_board: Callable[..., PtyBoard]) -> None:
    board = pty_board(ValveBoardModel())
    link = ValveLink(board.path)
    board.start()
    link.identify(timeout_s=2.0)
    link.set_duty([0.3, 0.0], wait=True)
    board.close_master()
    _raises_lost_within(lambda: link.set_duty([0.3, 0.0]), board.path)
    link.close()  # no vent possible; must not hang or raise


def test_links_raise_when_the_socket_is_shut() -> None:
    with socket.create_server(("127.0.0.1", 0)) as server:
        url = f"socket://127.0.0.1:{server.getsockname()[1]}"
        skin = SkinLink(url)
        conn, _ = server.accept()
        valve = ValveLink(url)
        conn2, _ = server.accept()
        conn.sendall(encode(SkinData(0, 0, (1, 2))))
        assert collect(skin, 1)[0].adc == (1, 2)
        for c in (conn, conn2):
            c.shutdown(socket.SHUT_RDWR)
            c.close()
        _raises_lost_within(skin.read, url)
        _raises_lost_within(lambda: valve.set_duty([0.1, 0.1]), url)
        skin.close()
        valve.close()

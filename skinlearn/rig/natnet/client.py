"""A NatNet client: receive Motive's stream as :class:`~skinlearn.frames.MocapFrame` records.

Connecting runs the handshake on the command channel (unicast to the server's port 1510):
CONNECT → SERVERINFO (NatNet version, high-resolution clock frequency, data port, multicast
group), REQUEST "FrameRate" → frames per second, REQUEST_MODELDEF → rigid-body names. Then
frames arrive either

- by multicast: a data socket joins the group (239.255.42.99:1511 unless SERVERINFO or the
  configuration says otherwise) on the chosen local interface, or
- by unicast: the server sends frames to the client's command socket, for as long as the client
  sends KEEPALIVE (every ``keepalive_interval_s``).

One background thread owns the sockets. It stamps every datagram with ``time.monotonic_ns()``
on receipt, decodes it, and queues the frames; :meth:`NatNetClient.read` returns every frame
since the last call and :meth:`NatNetClient.latest` the newest one. Decode errors, unknown
message ids, datagrams from other senders and frame-number gaps are counted
(:meth:`NatNetClient.stats`), never raised. A stream silent for longer than
``silence_timeout_s`` makes :meth:`~NatNetClient.read` raise
:class:`~skinlearn.rig.base.DeviceLost`.

Each frame's ``latency_s`` (Motive's own system latency from SERVERINFO's clock, NaN before
NatNet 3.0) and its bodies' validity are as :func:`~skinlearn.rig.natnet.packets.to_mocap_frame`
says; ``host_time_ns`` is the host-side arrival time, on a clock not synchronised with Motive's.
"""

from __future__ import annotations

import contextlib
import queue
import select
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Self

from skinlearn.frames import MocapFrame, unwrap_u32
from skinlearn.rig.base import Closing, DeviceLost, RigError
from skinlearn.rig.natnet.packets import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    Connect,
    EchoRequest,
    EchoResponse,
    Empty,
    FrameOfData,
    Message,
    MessageId,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    Request,
    Response,
    ServerInfo,
    UnknownMessageError,
    decode_packet,
    encode_packet,
    split_packet,
    to_mocap_frame,
)

__all__ = ["ClientStats", "NatNetClient", "NatNetClientConfig"]

_CLIENT_VERSION = NatNetVersion(0, 1)
_CLIENT_NATNET = NatNetVersion(3, 0)
_MODELDEF_REFRESH_S = 1.0  # at most one automatic MODELDEF request per second


@dataclass(frozen=True)
class NatNetClientConfig:
    """Where the server is and how to receive its stream.

    Attributes:
        server_address: the server's IPv4 address (Motive's "Local Interface").
        local_address: the local interface address to bind to and to join multicast on;
            "0.0.0.0" lets the OS choose (fine with one network, ambiguous with several);
            None means 127.0.0.1 for a loopback server, else "0.0.0.0".
        multicast: receive by multicast (True) or unicast with keep-alives (False); must match
            Motive's "Transmission Type".
        multicast_group: the group to join; None takes SERVERINFO's (else 239.255.42.99).
        command_port: the server's command port.
        data_port: the multicast data port; None takes SERVERINFO's (else 1511).
        client_name: the name sent in CONNECT.
        reply_timeout_s: how long to wait for each handshake answer, seconds.
        retries: attempts per handshake request before giving up.
        silence_timeout_s: :meth:`NatNetClient.read` raises DeviceLost after this long without
            a frame, seconds.
        keepalive_interval_s: period of KEEPALIVE in unicast mode, seconds.
        max_queued_frames: frames kept between two ``read()`` calls; older ones are dropped
            (and counted) beyond it.
        accept_any_source: accept frames from any sender, not just ``server_address``.
        recv_buffer_bytes: socket receive buffer requested from the OS.
    """

    server_address: str = "127.0.0.1"
    local_address: str | None = None
    multicast: bool = True
    multicast_group: str | None = None
    command_port: int = DEFAULT_COMMAND_PORT
    data_port: int | None = None
    client_name: str = "skinlearn"
    reply_timeout_s: float = 0.5
    retries: int = 3
    silence_timeout_s: float = 1.0
    keepalive_interval_s: float = 1.0
    max_queued_frames: int = 10_000
    accept_any_source: bool = False
    recv_buffer_bytes: int = 1 << 20


@dataclass
class ClientStats:
    """Counters since connect (:meth:`NatNetClient.stats` returns a copy).

    Attributes:
        packets: datagrams received.
        frames: frames decoded.
        decode_errors: datagrams that did not decode (truncated, inconsistent).
        unknown_ids: datagrams with an unknown message id.
        foreign: datagrams from another sender than the server (ignored).
        missed_frames: frame numbers skipped by forward jumps (lost or late datagrams).
        gaps: how many forward jumps there were.
        out_of_order: frames whose number did not increase (reordering, a restart, a loop).
        dropped: frames dropped because ``max_queued_frames`` were waiting.
        keepalives: KEEPALIVE messages sent.
    """

    packets: int = 0
    frames: int = 0
    decode_errors: int = 0
    unknown_ids: int = 0
    foreign: int = 0
    missed_frames: int = 0
    gaps: int = 0
    out_of_order: int = 0
    dropped: int = 0
    keepalives: int = 0


class NatNetClient(Closing):
    """Receives a NatNet stream. Use as a context manager, or ``connect()``/``close()``.

    >>> with NatNetClient(NatNetClientConfig(server_address="10.0.0.5")) as c:  # doctest: +SKIP
    ...     frames = c.read()
    """

    def __init__(self, config: NatNetClientConfig | None = None) -> None:
        self.config = config or NatNetClientConfig()
        self.server_info: ServerInfo | None = None
        self.frame_rate_hz: float | None = None
        self.model: ModelDef = ModelDef()
        self._names: dict[int, str] = {}
        self._server_ip = ""
        self._local_ip = "0.0.0.0"
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._socks: list[socket.socket] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._transact_lock = threading.Lock()  # one request/answer exchange at a time
        self._replies: queue.Queue[Message] = queue.Queue(maxsize=64)
        self._frames: deque[MocapFrame] = deque()
        self._latest: MocapFrame | None = None
        self._last_frame_ns = 0
        self._last_number: int | None = None
        self._last_modeldef_request = 0.0
        self._stats = ClientStats()
        self._error: BaseException | None = None

    # --- life cycle ----------------------------------------------------------------------------

    @property
    def server(self) -> str:
        """The server as "address:command port" (the device name in errors)."""
        return f"{self.config.server_address}:{self.config.command_port}"

    @property
    def version(self) -> NatNetVersion | None:
        """The server's NatNet version (None before the handshake)."""
        return None if self.server_info is None else self.server_info.natnet_version

    @property
    def body_names(self) -> dict[int, str]:
        """Rigid-body id → name, from the latest MODELDEF."""
        with self._lock:
            return dict(self._names)

    def connect(self) -> NatNetClient:
        """Run the handshake and start receiving. Raises DeviceLost if the server does not
        answer, RigError if a socket cannot be set up."""
        cfg = self.config
        try:
            self._server_ip = socket.gethostbyname(cfg.server_address)
            self._local_ip = cfg.local_address or (
                "127.0.0.1" if self._server_ip.startswith("127.") else "0.0.0.0"
            )
            cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            with contextlib.suppress(OSError):
                cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.recv_buffer_bytes)
            cmd.bind((self._local_ip, 0))
            cmd.setblocking(False)
        except OSError as e:
            raise RigError(self.server, f"cannot open the command socket: {e}") from e
        self._cmd = cmd
        self._wake_r, self._wake_w = socket.socketpair()
        self._socks = [cmd, self._wake_r]
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
        self._thread.start()
        try:
            self._handshake()
        except BaseException:
            self.close()
            raise
        return self

    def _handshake(self) -> None:
        cfg = self.config
        hello = Connect(cfg.client_name, _CLIENT_VERSION, _CLIENT_NATNET)
        info = self._transact(hello, (ServerInfo,), "CONNECT")
        assert isinstance(info, ServerInfo)
        with self._lock:
            self.server_info = info
        # the frame rate is informative: a server that does not answer is still usable
        with contextlib.suppress(DeviceLost, NatNetDecodeError):
            if (rate := self.request("FrameRate")) is not None:
                self.frame_rate_hz = rate.as_float()
        model = self._transact(Empty(MessageId.REQUEST_MODELDEF), (ModelDef,), "MODELDEF")
        assert isinstance(model, ModelDef)
        self._set_model(model)
        if cfg.multicast:
            self._join_multicast(info)
        else:
            self._send_keepalive()
        with self._lock:
            self._last_frame_ns = time.monotonic_ns()

    def _join_multicast(self, info: ServerInfo) -> None:
        cfg = self.config
        group = cfg.multicast_group or info.multicast_group or DEFAULT_MULTICAST_GROUP
        port = cfg.data_port or info.data_port or DEFAULT_DATA_PORT
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                with contextlib.suppress(OSError):
                    data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            with contextlib.suppress(OSError):
                data.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.recv_buffer_bytes)
            # Binding to the group (not possible on Windows) keeps other traffic on the port out.
            data.bind(("" if sys.platform == "win32" else group, port))
            mreq = socket.inet_aton(group) + socket.inet_aton(self._local_ip)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            data.setblocking(False)
        except OSError as e:
            data.close()
            raise RigError(
                self.server,
                f"cannot join multicast group {group}:{port} on interface {self._local_ip}: {e}",
            ) from e
        self._data = data
        assert self._cmd is not None and self._wake_r is not None
        self._socks = [self._cmd, data, self._wake_r]
        self._wake()

    def close(self) -> None:
        """Stop receiving and release the sockets (sends DISCONNECT in unicast). Safe twice."""
        if self._cmd is not None and not self.config.multicast and self.server_info is not None:
            with contextlib.suppress(DeviceLost):
                self._send(Empty(MessageId.DISCONNECT))
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for s in (self._cmd, self._data, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._cmd = self._data = self._wake_r = self._wake_w = None
        self._socks = []

    def __enter__(self) -> Self:
        self.connect()
        return self

    # --- reading -------------------------------------------------------------------------------

    def read(self) -> list[MocapFrame]:
        """Every frame received since the last call, oldest first.

        Raises DeviceLost (naming the server) when no frame came for ``silence_timeout_s``, or
        when the receiving thread failed.
        """
        with self._lock:
            frames = list(self._frames)
            self._frames.clear()
            last_ns = self._last_frame_ns
            error = self._error
        if error is not None:
            raise DeviceLost(self.server, f"NatNet receiver failed: {error}") from error
        if self._thread is None:
            raise DeviceLost(self.server, "not connected")
        silent_s = (time.monotonic_ns() - last_ns) / 1e9
        if not frames and silent_s > self.config.silence_timeout_s:
            s = self.stats()
            how = "multicast" if self.config.multicast else "unicast"
            raise DeviceLost(
                self.server,
                f"no NatNet frames for {silent_s:.1f} s ({how}; {s.frames} frames so far, "
                f"{s.decode_errors} undecodable, {s.foreign} from other senders)",
            )
        return frames

    def latest(self) -> MocapFrame | None:
        """The newest frame received (None before the first one); does not consume."""
        with self._lock:
            return self._latest

    def stats(self) -> ClientStats:
        """A snapshot of the counters."""
        with self._lock:
            return replace(self._stats)

    def request(self, command: str) -> Response | None:
        """Send a REQUEST and wait for its RESPONSE (None if the server does not know it)."""
        reply = self._transact(Request(command), (Response, Empty), f"REQUEST {command!r}")
        return reply if isinstance(reply, Response) else None

    def echo(self) -> tuple[float, int]:
        """ECHOREQUEST round trip: (round-trip time in seconds, server clock in ticks)."""
        t0 = time.monotonic_ns()
        reply = self._transact(EchoRequest(t0), (EchoResponse,), "ECHOREQUEST")
        assert isinstance(reply, EchoResponse)
        return (time.monotonic_ns() - t0) / 1e9, reply.server_ticks

    # --- internals -----------------------------------------------------------------------------

    def _set_model(self, model: ModelDef) -> None:
        with self._lock:
            self.model = model
            self._names = model.rigid_body_names()

    def _send(self, msg: Message) -> None:
        if self._cmd is None:
            raise DeviceLost(self.server, "not connected")
        try:
            self._cmd.sendto(encode_packet(msg), (self._server_ip, self.config.command_port))
        except OSError as e:
            raise DeviceLost(self.server, f"cannot send to the server: {e}") from e

    def _send_keepalive(self) -> None:
        self._send(Empty(MessageId.KEEPALIVE))
        self._count(keepalives=1)

    def _wake(self) -> None:
        if self._wake_w is not None:
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")

    def _transact(self, msg: Message, want: tuple[type, ...], what: str) -> Message:
        """Send ``msg`` until an answer of a type in ``want`` arrives (``retries`` tries), one
        exchange at a time."""
        tries = max(1, self.config.retries)
        with self._transact_lock:
            with contextlib.suppress(queue.Empty):  # forget answers to earlier requests
                while True:
                    self._replies.get_nowait()
            for _ in range(tries):
                self._send(msg)
                deadline = time.monotonic() + self.config.reply_timeout_s
                while (left := deadline - time.monotonic()) > 0:
                    try:
                        reply = self._replies.get(timeout=left)
                    except queue.Empty:
                        break
                    if isinstance(reply, want) and (
                        not isinstance(reply, Empty)
                        or reply.message_id == MessageId.UNRECOGNIZED_REQUEST
                    ):
                        return reply
                if self._error is not None:
                    break
        raise DeviceLost(self.server, f"no answer to {what} after {tries} tries") from self._error

    def _run(self) -> None:
        next_keepalive = time.monotonic() + self.config.keepalive_interval_s
        try:
            while not self._stop.is_set():
                unicast = not self.config.multicast and self.server_info is not None
                timeout = max(0.0, min(0.5, next_keepalive - time.monotonic())) if unicast else 0.5
                readable, _, _ = select.select(self._socks, [], [], timeout)
                for s in readable:
                    if s is self._wake_r:
                        with contextlib.suppress(OSError):
                            s.recv(4096)
                        continue
                    self._drain(s)
                if unicast and time.monotonic() >= next_keepalive:
                    next_keepalive = time.monotonic() + self.config.keepalive_interval_s
                    with contextlib.suppress(DeviceLost):
                        self._send_keepalive()
        except Exception as e:
            if not self._stop.is_set():
                with self._lock:
                    self._error = e

    def _drain(self, s: socket.socket) -> None:
        while True:
            try:
                data, addr = s.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:
                continue  # ICMP errors from an earlier send; nothing to read
            except OSError:
                if self._stop.is_set():
                    return
                raise
            self._handle(data, addr, time.monotonic_ns())

    def _handle(self, data: bytes, addr: tuple[str, int], host_ns: int) -> None:
        if not self.config.accept_any_source and addr[0] != self._server_ip:
            self._count(foreign=1, packets=1)
            return
        version = self.version
        try:
            if version is None and split_packet(data)[0] == MessageId.FRAMEOFDATA:
                self._count(packets=1)  # a frame before SERVERINFO: layout unknown yet
                return
            msg = decode_packet(data, version)
        except UnknownMessageError:
            self._count(unknown_ids=1, packets=1)
            return
        except NatNetDecodeError:
            self._count(decode_errors=1, packets=1)
            return
        if isinstance(msg, FrameOfData):
            info = self.server_info
            with self._lock:
                names = self._names
            self._push(to_mocap_frame(msg, host_ns, names, info.clock_hz if info else None))
            if msg.models_changed:
                self._maybe_refresh_model()
            return
        self._count(packets=1)
        if isinstance(msg, ModelDef):
            self._set_model(msg)
        with contextlib.suppress(queue.Full):
            self._replies.put_nowait(msg)

    def _push(self, mocap: MocapFrame) -> None:
        with self._lock:
            s = self._stats
            s.packets += 1
            s.frames += 1
            last = self._last_number
            self._last_number = unwrap_u32(last, mocap.frame_number)
            step = 1 if last is None else self._last_number - last
            if step > 1:
                s.gaps += 1
                s.missed_frames += step - 1
            elif step <= 0:
                s.out_of_order += 1
            if len(self._frames) >= self.config.max_queued_frames:
                self._frames.popleft()
                s.dropped += 1
            self._frames.append(mocap)
            self._latest = mocap
            self._last_frame_ns = mocap.host_time_ns

    def _count(self, **increments: int) -> None:
        with self._lock:
            for k, v in increments.items():
                setattr(self._stats, k, getattr(self._stats, k) + v)

    def _maybe_refresh_model(self) -> None:
        now = time.monotonic()
        if now - self._last_modeldef_request < _MODELDEF_REFRESH_S:
            return
        self._last_modeldef_request = now
        # The answer arrives on this thread's socket and _handle applies it.
        with contextlib.suppress(DeviceLost):
            self._send(Empty(MessageId.REQUEST_MODELDEF))

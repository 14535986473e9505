"""A small NatNet server: what Motive does on the wire, for the emulated rig, tests and replays.

:class:`NatNetServer` answers the command channel like Motive — CONNECT/DISCOVERY with
SERVERINFO, REQUEST "FrameRate", REQUEST_MODELDEF, ECHOREQUEST, KEEPALIVE (which registers a
unicast client), DISCONNECT — and streams frames laid out for its configured NatNet version to a
multicast group and/or to its registered unicast clients (at the address their KEEPALIVE came
from, i.e. the client's command socket).

It binds to the loopback interface unless told otherwise, and sends multicast out of
``multicast_interface`` (127.0.0.1 by default) with ``multicast_ttl``, so by default nothing
leaves the host.

:func:`load_session` and :func:`replay_session` serve a captured session (pcap/pcapng): the
capture's own SERVERINFO (application, versions, clock frequency) and MODELDEF payloads answer
the handshake, and its frames are sent byte for byte with their original inter-arrival times.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import select
import socket
import statistics
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import BinaryIO, Self

from skinlearn.rig.base import Closing, RigError
from skinlearn.rig.natnet.packets import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    Connect,
    EchoRequest,
    EchoResponse,
    Empty,
    FrameOfData,
    LabeledMarker,
    Message,
    MessageId,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    Request,
    Response,
    RigidBodyData,
    ServerInfo,
    UnknownMessageError,
    build_frame,
    build_modeldef,
    decode_packet,
    encode_packet,
    split_packet,
)
from skinlearn.rig.natnet.pcap import read_udp

_DEFAULT_APP_VERSION = NatNetVersion(0, 1)
_DEFAULT_NATNET_VERSION = NatNetVersion(4, 1)


@dataclass(frozen=True)
class NatNetServerConfig:
    """How the server presents itself and where it streams.

    Attributes:
        app_name / app_version: what SERVERINFO announces (Motive says "Motive" and e.g. 2.1).
        natnet_version: the bitstream version of every frame and MODELDEF (3.0 and 4.1 are the
            ones tested; any 2.0+ works).
        clock_hz: frequency of the high-resolution clock the frame timestamps count in,
            ticks per second (the server derives it from the host's monotonic clock).
        frame_rate_hz: the answer to REQUEST "FrameRate", frames per second.
        bind_address: the address the command socket binds to.
        command_port: the command port (0 = any free port; see :attr:`NatNetServer.command_port`).
        data_port: the port frames go to (announced in SERVERINFO).
        multicast: stream to ``multicast_group``:``data_port``.
        multicast_group: the group address.
        multicast_interface: the local interface address multicast leaves from.
        multicast_ttl: multicast time-to-live (0 keeps it on the host, 1 on the subnet).
        unicast: stream to clients that sent KEEPALIVE.
        unicast_timeout_s: a unicast client silent for this long (seconds) is dropped and sent
            DISCONNECTBYTIMEOUT.
    """

    app_name: str = "skinlearn"
    app_version: NatNetVersion = _DEFAULT_APP_VERSION
    natnet_version: NatNetVersion = _DEFAULT_NATNET_VERSION
    clock_hz: int = 10_000_000
    frame_rate_hz: float = 120.0
    bind_address: str = "127.0.0.1"
    command_port: int = DEFAULT_COMMAND_PORT
    data_port: int = DEFAULT_DATA_PORT
    multicast: bool = True
    multicast_group: str = DEFAULT_MULTICAST_GROUP
    multicast_interface: str = "127.0.0.1"
    multicast_ttl: int = 1
    unicast: bool = True
    unicast_timeout_s: float = 10.0


@dataclass
class ServerStats:
    """Counters of the server's command channel and stream."""

    requests: int = 0
    frames_sent: int = 0
    decode_errors: int = 0
    unknown_ids: int = 0
    unicast_clients: int = 0


class NatNetServer(Closing):
    """A NatNet server on UDP sockets. Use as a context manager, or ``start()``/``close()``.

    ``model`` is what REQUEST_MODELDEF answers (empty by default); ``request_handler`` may
    answer REQUEST commands beyond "FrameRate" (return None for "unrecognized").
    """

    def __init__(
        self,
        config: NatNetServerConfig | None = None,
        model: ModelDef | None = None,
        request_handler: Callable[[str], Response | None] | None = None,
    ) -> None:
        self.config = config or NatNetServerConfig()
        self._request_handler = request_handler
        self._modeldef_packet = build_modeldef(model or ModelDef(), self.config.natnet_version)
        self._cmd: socket.socket | None = None
        self._mcast: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Condition()
        self._clients: dict[tuple[str, int], float] = {}  # unicast address → last KEEPALIVE
        self._last_frame_packet: bytes | None = None
        self._stats = ServerStats()
        self._error: BaseException | None = None

    # --- life cycle --------------------------------------------------------------------------

    def start(self) -> NatNetServer:
        """Bind the sockets and start answering. Raises RigError if a socket cannot be set up."""
        cfg = self.config
        try:
            cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            cmd.bind((cfg.bind_address, cfg.command_port))
            cmd.setblocking(False)
        except OSError as e:
            raise RigError(
                f"{cfg.bind_address}:{cfg.command_port}", f"cannot bind the command port: {e}"
            ) from e
        self._cmd = cmd
        if cfg.multicast:
            try:
                m = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
                iface = socket.inet_aton(cfg.multicast_interface)
                m.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
                m.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, cfg.multicast_ttl)
                m.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                m.bind((cfg.multicast_interface, 0))
            except OSError as e:
                cmd.close()
                raise RigError(
                    cfg.multicast_interface, f"cannot set up multicast sending: {e}"
                ) from e
            self._mcast = m
        self._wake_r, self._wake_w = socket.socketpair()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-server", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop answering and release the sockets. Safe to call twice."""
        self._stop.set()
        if self._wake_w is not None:
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for s in (self._cmd, self._mcast, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._cmd = self._mcast = self._wake_r = self._wake_w = None

    def __enter__(self) -> Self:
        self.start()
        return self

    # --- state ---------------------------------------------------------------------------------

    @property
    def command_port(self) -> int:
        """The bound command port (useful with ``command_port=0``)."""
        if self._cmd is None:
            raise RuntimeError("the server is not started")
        return int(self._cmd.getsockname()[1])

    @property
    def address(self) -> tuple[str, int]:
        """(bind address, command port)."""
        return self.config.bind_address, self.command_port

    def server_info(self) -> ServerInfo:
        """The SERVERINFO this server answers with."""
        cfg = self.config
        return ServerInfo(
            app_name=cfg.app_name,
            app_version=cfg.app_version,
            natnet_version=cfg.natnet_version,
            clock_hz=cfg.clock_hz,
            data_port=cfg.data_port,
            multicast=cfg.multicast,
            multicast_group=cfg.multicast_group,
        )

    def set_model(self, model: ModelDef) -> None:
        """Replace what REQUEST_MODELDEF answers."""
        self._modeldef_packet = build_modeldef(model, self.config.natnet_version)

    def set_model_packet(self, packet: bytes) -> None:
        """Answer REQUEST_MODELDEF with this ready-made MODELDEF packet (header included)."""
        self._modeldef_packet = bytes(packet)

    def stats(self) -> ServerStats:
        with self._lock:
            return replace(self._stats, unicast_clients=len(self._clients))

    def unicast_clients(self) -> list[tuple[str, int]]:
        with self._lock:
            return list(self._clients)

    def wait_for_unicast_client(self, timeout_s: float) -> bool:
        """Block until a client has registered with KEEPALIVE (or ``timeout_s`` passes)."""
        with self._lock:
            return self._lock.wait_for(lambda: bool(self._clients), timeout=timeout_s)

    def ticks(self) -> int:
        """The server's high-resolution clock now, in ticks of ``clock_hz``."""
        return time.monotonic_ns() * self.config.clock_hz // 1_000_000_000

    # --- streaming -----------------------------------------------------------------------------

    def send_frame(
        self,
        frame_number: int,
        bodies: Sequence[RigidBodyData] = (),
        markers: Sequence[LabeledMarker] = (),
        timestamp_s: float | None = None,
        latency_s: float = 0.0,
        params: int = 0,
    ) -> int:
        """Stream one frame of rigid bodies (and labeled markers).

        The transmit tick is now; mid-exposure is ``latency_s`` seconds earlier (so a client
        measures that latency, NatNet 3.0+); camera data counts as received at transmit time.
        ``timestamp_s`` defaults to the server clock in seconds; it is sent in the timestamp
        field (NatNet 2.6+) and, before 3.0, also in the "latency" float, as Motive 1.6–1.9 do.
        Returns how many destinations the frame went to.
        """
        tx = self.ticks()
        mid = tx - round(latency_s * self.config.clock_hz)
        ts = tx / self.config.clock_hz if timestamp_s is None else timestamp_s
        frame = FrameOfData(
            frame_number=frame_number,
            rigid_bodies=tuple(bodies),
            labeled_markers=tuple(markers),
            latency=ts if self.config.natnet_version < (3, 0) else 0.0,
            timestamp_s=ts,
            mid_exposure_ticks=max(mid, 1),
            camera_data_received_ticks=tx,
            transmit_ticks=tx,
            params=params,
        )
        return self.send(frame)

    def send(self, frame: FrameOfData) -> int:
        """Stream a complete frame, laid out for the configured NatNet version."""
        return self.send_packet(build_frame(frame, self.config.natnet_version))

    def send_packet(self, packet: bytes) -> int:
        """Stream a ready-made FRAMEOFDATA packet (header included) as it is."""
        cfg = self.config
        self._last_frame_packet = packet
        destinations = []
        if self._mcast is not None:
            destinations.append((self._mcast, (cfg.multicast_group, cfg.data_port)))
        if cfg.unicast and self._cmd is not None:
            destinations += [(self._cmd, addr) for addr in self.unicast_clients()]
        sent = 0
        for sock, addr in destinations:
            with contextlib.suppress(OSError):  # a full send buffer drops it, as UDP would
                sock.sendto(packet, addr)
                sent += 1
        self._count("frames_sent")
        return sent

    # --- command channel -----------------------------------------------------------------------

    def _run(self) -> None:
        assert self._cmd is not None and self._wake_r is not None
        cmd, wake = self._cmd, self._wake_r
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select([cmd, wake], [], [], 0.5)
                self._expire_clients()
                if cmd not in readable:
                    continue
                while True:
                    try:
                        data, addr = cmd.recvfrom(65536)
                    except OSError:  # nothing left, or e.g. ICMP port unreachable from a
                        break  # client that went away
                    self._handle(data, addr)
        except Exception as e:  # keep the error for debugging; the thread ends
            self._error = e

    def _send_to(self, msg: bytes | Message, addr: tuple[str, int]) -> None:
        packet = msg if isinstance(msg, bytes) else encode_packet(msg)
        if self._cmd is not None:
            with contextlib.suppress(OSError):
                self._cmd.sendto(packet, addr)

    def _count(self, stat: str) -> None:
        with self._lock:
            setattr(self._stats, stat, getattr(self._stats, stat) + 1)

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            mid = split_packet(data)[0]
            self._count("requests")
            if mid in (MessageId.FRAMEOFDATA, MessageId.MODELDEF):
                return  # a server's message: nothing to answer
            msg = decode_packet(data)  # what a client sends needs no version
        except UnknownMessageError:
            self._count("unknown_ids")
            return
        except NatNetDecodeError:
            self._count("decode_errors")
            return
        match msg:
            case Connect():
                self._send_to(self.server_info(), addr)
            case Request():
                response = self._answer(msg.command)
                self._send_to(response or Empty(MessageId.UNRECOGNIZED_REQUEST), addr)
            case EchoRequest():
                self._send_to(EchoResponse(msg.client_time, self.ticks()), addr)
            case Empty(message_id=MessageId.REQUEST_MODELDEF):
                self._send_to(self._modeldef_packet, addr)
            case Empty(message_id=MessageId.REQUEST_FRAMEOFDATA) if self._last_frame_packet:
                self._send_to(self._last_frame_packet, addr)
            case Empty(message_id=MessageId.KEEPALIVE):
                with self._lock:
                    self._clients[addr] = time.monotonic()
                    self._lock.notify_all()
            case Empty(message_id=MessageId.DISCONNECT):
                with self._lock:
                    self._clients.pop(addr, None)

    def _answer(self, command: str) -> Response | None:
        answer = None if self._request_handler is None else self._request_handler(command)
        if answer is None and command.split(",", 1)[0].strip().lower() == "framerate":
            answer = Response.of_float(self.config.frame_rate_hz)
        return answer

    def _expire_clients(self) -> None:
        limit = time.monotonic() - self.config.unicast_timeout_s
        with self._lock:
            gone = [a for a, t in self._clients.items() if t < limit]
            for a in gone:
                del self._clients[a]
        for a in gone:
            self._send_to(Empty(MessageId.DISCONNECTBYTIMEOUT), a)


# --- captured sessions -------------------------------------------------------------------------


@dataclass
class CapturedSession:
    """What a capture holds of one NatNet server's session.

    Attributes:
        server: (address, command port) of the server whose frames were kept.
        server_info: its SERVERINFO, if the capture has the handshake.
        modeldef_packet: its MODELDEF packet (header included), if captured.
        frame_rate_hz: its answer to "FrameRate", if captured.
        frames: (capture time in ns, FRAMEOFDATA packet) in capture order.
    """

    server: tuple[str, int] | None = None
    server_info: ServerInfo | None = None
    modeldef_packet: bytes | None = None
    frame_rate_hz: float | None = None
    frames: list[tuple[int, bytes]] = field(default_factory=list)

    def estimated_frame_rate_hz(self) -> float | None:
        """The captured "FrameRate" answer, else 1 / the median frame inter-arrival time."""
        if self.frame_rate_hz:
            return self.frame_rate_hz
        gaps = [b[0] - a[0] for a, b in itertools.pairwise(self.frames) if b[0] > a[0]]
        return 1e9 / statistics.median(gaps) if gaps else None


def load_session(source: str | os.PathLike[str] | BinaryIO) -> CapturedSession:
    """Read a NatNet session out of a pcap/pcapng capture.

    Frames are kept from the first server seen (the sender of the first SERVERINFO, or else of
    the first FRAMEOFDATA); undecodable datagrams are skipped. Raises
    :class:`~skinlearn.rig.natnet.pcap.PcapError` for a broken capture file.
    """
    session = CapturedSession()
    pending_request: dict[tuple[str, int], str] = {}  # client → last REQUEST command
    server_host: str | None = None
    for d in read_udp(source):
        if d.truncated:
            continue
        try:
            mid, payload = split_packet(d.payload)
            as_bytes = mid in (MessageId.FRAMEOFDATA, MessageId.MODELDEF)  # kept, not decoded
            msg = None if as_bytes else decode_packet(d.payload)
        except NatNetDecodeError:
            continue
        packet = bytes(d.payload[: 4 + len(payload)])
        if isinstance(msg, ServerInfo) and session.server_info is None:
            session.server_info, session.server, server_host = msg, d.src, d.src[0]
        elif isinstance(msg, Request):
            pending_request[d.src] = msg.command
        elif isinstance(msg, Response) and d.src[0] == (server_host or d.src[0]):
            command = pending_request.pop(d.dst, "")
            if command.strip().lower() == "framerate" and len(payload) == 4:
                rate = msg.as_float()
                if math.isfinite(rate) and rate > 0:
                    session.frame_rate_hz = rate
        elif mid == MessageId.MODELDEF and session.modeldef_packet is None:
            if server_host is None or d.src[0] == server_host:
                session.modeldef_packet = packet
        elif mid == MessageId.FRAMEOFDATA:
            if server_host is None:
                server_host = d.src[0]
                session.server = session.server or d.src
            if d.src[0] == server_host:
                session.frames.append((d.time_ns, packet))
    return session


def replay_session(
    server: NatNetServer,
    session: CapturedSession,
    loop: bool = False,
    rate_scale: float = 1.0,
    stop: threading.Event | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> int:
    """Send the session's frames through ``server`` with their captured inter-arrival times.

    ``rate_scale`` speeds playback up (2.0 = twice as fast). With ``loop`` the session repeats
    until ``stop`` is set. Waits on ``stop`` between frames, so setting it ends the replay at
    once. ``on_frame(i)`` is called after each frame sent. Returns the number of frames sent.
    """
    if not rate_scale > 0:
        raise ValueError(f"rate_scale must be positive, got {rate_scale}")
    if session.modeldef_packet is not None:
        server.set_model_packet(session.modeldef_packet)
    stop = stop or threading.Event()
    sent = 0
    frames = session.frames
    while frames and not stop.is_set():
        t0 = time.monotonic_ns()
        for i, (t_capture, packet) in enumerate(frames):
            due = t0 + round((t_capture - frames[0][0]) / rate_scale)
            if stop.wait(max(0.0, (due - time.monotonic_ns()) / 1e9)):
                return sent
            server.send_packet(packet)
            sent += 1
            if on_frame is not None:
                on_frame(i)
        if not loop:
            break
        # keep the last inter-arrival gap before starting over
        if len(frames) > 1 and stop.wait((frames[-1][0] - frames[-2][0]) / rate_scale / 1e9):
            break
    return sent


def session_server(
    session: CapturedSession, base: NatNetServerConfig | None = None
) -> NatNetServer:
    """An (unstarted) server presenting the captured server (see :func:`server_config_for`)
    whose REQUEST_MODELDEF answer is the capture's own MODELDEF packet, when it has one."""
    server = NatNetServer(server_config_for(session, base))
    if session.modeldef_packet is not None:
        server.set_model_packet(session.modeldef_packet)
    return server


def server_config_for(
    session: CapturedSession, base: NatNetServerConfig | None = None
) -> NatNetServerConfig:
    """A server configuration presenting the captured server: its application name and
    version, NatNet version, clock frequency and frame rate; addresses and ports from ``base``.

    Raises ValueError if the capture has no SERVERINFO (the NatNet version is then unknown).
    """
    base = base or NatNetServerConfig()
    info = session.server_info
    if info is None:
        raise ValueError("the capture has no SERVERINFO, so its NatNet version is unknown")
    rate = session.estimated_frame_rate_hz() or base.frame_rate_hz
    return replace(
        base,
        app_name=info.app_name,
        app_version=info.app_version,
        natnet_version=info.natnet_version,
        clock_hz=info.clock_hz or base.clock_hz,
        frame_rate_hz=rate,
    )

"""``skinlearn mocap``: watch a NatNet (OptiTrack Motive) stream, or serve a captured one."""

from __future__ import annotations

import ipaddress
import math
import socket
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.console import Group
from rich.live import Live
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from skinlearn.cli.common import (
    CLIENT_PORT,
    SERVER_PORT,
    WATCH_S,
    console,
    console_err,
    number,
)
from skinlearn.config import Range
from skinlearn.frames import MocapFrame, RigidBody
from skinlearn.rig.base import RigError
from skinlearn.rig.natnet.client import ClientStats, NatNetClient, NatNetClientConfig
from skinlearn.rig.natnet.packets import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    NatNetVersion,
    ServerInfo,
)
from skinlearn.rig.natnet.pcap import PcapError
from skinlearn.rig.natnet.server import (
    NatNetServerConfig,
    load_session,
    replay_session,
    session_server,
)

app = typer.Typer(
    help="OptiTrack Motive (NatNet) streaming: watch a live stream, replay a capture.",
    no_args_is_help=True,
)

ServerOpt = Annotated[
    str,
    typer.Option("--natnet-server", help="The NatNet server's address (Motive's Local Interface)."),
]
LocalHelp = "Local interface address"
MulticastOpt = Annotated[
    bool, typer.Option("--multicast/--unicast", help="Match Motive's Transmission Type.")
]
DataPortOpt = Annotated[
    int | None,
    number(CLIENT_PORT, "Multicast data port (default: what the server announces)."),
]
GroupOpt = Annotated[
    str | None, typer.Option(help="Multicast group (default: what the server announces).")
]
RATE_SCALE = Range(0.01, 100.0)
TIMEOUT_S = Range(0.0, 60.0, "s", open_lo=True)
REFRESH_HZ = Range(0.0, 30.0, "Hz", open_lo=True)


def parse_version(text: str | None) -> NatNetVersion | None:
    """``--natnet-version`` as a version (None stays None); a usage error if it is not one."""
    if text is None:
        return None
    try:
        return NatNetVersion.parse(text)
    except ValueError:
        raise typer.BadParameter(
            f"{text!r} is not a NatNet version (like 3.0 or 4.1)", param_hint="'--natnet-version'"
        ) from None


def _fail(message: str) -> typer.Exit:
    console_err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
    return typer.Exit(1)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


# --- listen ------------------------------------------------------------------------------------


@dataclass
class _BodyState:
    body: RigidBody
    frames: int = 0
    valid_frames: int = 0


@dataclass
class _ListenState:
    """What the live view shows: the latest pose per body, rates and latencies."""

    bodies: dict[int, _BodyState] = field(default_factory=dict)
    arrivals_ns: deque[int] = field(default_factory=lambda: deque(maxlen=2000))
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    frames: int = 0
    first_ns: int | None = None
    last: MocapFrame | None = None

    def add(self, frames: list[MocapFrame]) -> None:
        for f in frames:
            self.frames += 1
            self.first_ns = f.host_time_ns if self.first_ns is None else self.first_ns
            self.arrivals_ns.append(f.host_time_ns)
            if not math.isnan(f.latency_s):
                self.latencies_s.append(f.latency_s)
            for b in f.bodies:
                st = self.bodies.setdefault(b.id, _BodyState(b))
                st.body = b
                st.frames += 1
                st.valid_frames += int(b.valid)
            self.last = f

    def rate_hz(self, window_s: float = 1.0) -> float:
        """Frames per second over the last ``window_s`` seconds of arrivals."""
        newest = self.arrivals_ns[-1] if self.arrivals_ns else 0
        recent = [t for t in self.arrivals_ns if newest - t <= window_s * 1e9]
        if len(recent) < 2 or recent[-1] == recent[0]:
            return math.nan
        return (len(recent) - 1) / ((recent[-1] - recent[0]) / 1e9)

    def latency_ms(self, last_n: int = 120) -> float:
        recent = list(self.latencies_s)[-last_n:]
        return statistics.fmean(recent) * 1e3 if recent else math.nan


def _fmt(v: float, digits: int = 4) -> str:
    return "—" if math.isnan(v) else f"{v:.{digits}f}"


def _compact_table(**kwargs: Any) -> Table:
    return Table(
        box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, collapse_padding=True, **kwargs
    )


def _bodies_table(state: _ListenState, names: dict[int, str]) -> Table:
    table = _compact_table()
    table.add_column("ID", justify="right", no_wrap=True)
    table.add_column("Name", max_width=20, overflow="ellipsis")
    for col in ("x m", "y m", "z m", "qx", "qy", "qz", "qw"):
        table.add_column(col, justify="right", no_wrap=True)
    table.add_column("Track", no_wrap=True)
    table.add_column("Err mm", justify="right", no_wrap=True)
    for body_id in sorted(state.bodies):
        b = state.bodies[body_id].body
        name = b.name or names.get(body_id, "")
        tracking = Text("valid", style="green") if b.valid else Text("LOST", style="bold red")
        table.add_row(
            str(body_id),
            name,
            *(_fmt(v, 3) for v in b.position_m),
            *(_fmt(v, 3) for v in b.orientation),
            tracking,
            _fmt(b.mean_error_m * 1e3, 2),
        )
    return table


def _header(client: NatNetClient, state: _ListenState) -> Text:
    info = client.server_info
    who = f"{info.app_name} {info.app_version}, NatNet {info.natnet_version}" if info else "?"
    frame = state.last.frame_number if state.last else "—"
    server_rate = f"{client.frame_rate_hz:.1f}" if client.frame_rate_hz else "?"
    s = client.stats()
    return Text(
        f"{who} at {client.server}  |  frame {frame}  |  {_fmt(state.rate_hz(), 1)} Hz "
        f"(server: {server_rate} Hz)  |  Motive latency {_fmt(state.latency_ms(), 2)} ms  |  "
        f"missed {s.missed_frames}, undecodable {s.decode_errors}"
    )


def _summary(client: NatNetClient, state: _ListenState, stats: ClientStats) -> Group:
    span_s = 0.0 if state.first_ns is None else (state.arrivals_ns[-1] - state.first_ns) / 1e9
    rate = (state.frames - 1) / span_s if span_s > 0 else math.nan
    lat = list(state.latencies_s)
    t = Table(title="Summary", title_justify="left", show_header=False)
    t.add_column("what")
    t.add_column("value", justify="right")
    t.add_row("frames received", str(state.frames))
    t.add_row("time span (s)", _fmt(span_s, 2))
    t.add_row("mean rate (Hz)", _fmt(rate, 2))
    if client.frame_rate_hz:
        t.add_row("server frame rate (Hz)", _fmt(client.frame_rate_hz, 2))
    t.add_row("missed frames (gaps)", f"{stats.missed_frames} ({stats.gaps})")
    t.add_row("out of order", str(stats.out_of_order))
    t.add_row(
        "undecodable / unknown id / other senders",
        f"{stats.decode_errors} / {stats.unknown_ids} / {stats.foreign}",
    )
    if lat:
        t.add_row(
            "Motive latency mean / min / max (ms)",
            f"{statistics.fmean(lat) * 1e3:.2f} / {min(lat) * 1e3:.2f} / {max(lat) * 1e3:.2f}",
        )
    per_body = _compact_table(title="Rigid bodies", title_justify="left")
    for col in ("ID", "Name", "frames", "tracked %", "last x y z (m)", "last qx qy qz qw"):
        per_body.add_column(col, no_wrap=col.startswith("last"))
    names = client.body_names
    for body_id, st in sorted(state.bodies.items()):
        b = st.body
        per_body.add_row(
            str(body_id),
            b.name or names.get(body_id, ""),
            str(st.frames),
            f"{100.0 * st.valid_frames / st.frames:.1f}" if st.frames else "—",
            " ".join(_fmt(v, 3) for v in b.position_m),
            " ".join(_fmt(v, 3) for v in b.orientation),
        )
    return Group(t, per_body)


@app.command()
def listen(
    server: ServerOpt = "127.0.0.1",
    local: Annotated[
        str | None,
        typer.Option(
            help=f"{LocalHelp} to receive on (default: 127.0.0.1 for a loopback server, else any)."
        ),
    ] = None,
    multicast: MulticastOpt = True,
    duration: Annotated[
        float | None, number(WATCH_S, "Stop after this many seconds (default: at Ctrl-C).")
    ] = None,
    command_port: Annotated[
        int, number(CLIENT_PORT, "The server's command port.")
    ] = DEFAULT_COMMAND_PORT,
    data_port: DataPortOpt = None,
    group: GroupOpt = None,
    timeout: Annotated[
        float,
        number(TIMEOUT_S, "Give up after this many seconds without a frame (or an answer)."),
    ] = 2.0,
    refresh: Annotated[float, number(REFRESH_HZ, "Table refreshes per second.")] = 4.0,
) -> None:
    """Watch a live stream: rigid bodies, frame rate and Motive's latency.

    A table refreshed a few times a second shows each rigid body's id, name, position (m),
    orientation quaternion and tracking state; a summary follows at the end.
    """
    cfg = NatNetClientConfig(
        server_address=server,
        local_address=local,  # None: 127.0.0.1 for a loopback server, else any
        multicast=multicast,
        multicast_group=group,
        command_port=command_port,
        data_port=data_port,
        silence_timeout_s=timeout,
        reply_timeout_s=min(0.5, timeout / 3),
    )
    state = _ListenState()
    client = NatNetClient(cfg)
    try:
        client.connect()
    except RigError as e:
        raise _fail(str(e)) from e
    lost: RigError | None = None
    try:
        period_s = 1.0 / refresh
        end = None if duration is None else time.monotonic() + duration
        with Live(console=console, refresh_per_second=refresh, transient=False) as live:
            while True:
                try:
                    state.add(client.read())
                except RigError as e:
                    lost = e
                    break
                live.update(
                    Group(_header(client, state), _bodies_table(state, client.body_names)),
                    refresh=True,
                )
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                time.sleep(period_s if end is None else max(0.0, min(period_s, end - now)))
    except KeyboardInterrupt:
        pass
    finally:
        stats = client.stats()
        client.close()
    console.line()
    console.print(_summary(client, state, stats))
    if lost is not None:
        raise _fail(str(lost))


# --- replay ------------------------------------------------------------------------------------


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help="A pcapng or pcap capture of a NatNet session.")],
    loop: Annotated[bool, typer.Option("--loop", help="Start over at the end.")] = False,
    rate_scale: Annotated[
        float, number(RATE_SCALE, "Playback speed: 2 plays twice as fast, 0.5 half as fast.")
    ] = 1.0,
    multicast: Annotated[
        bool,
        typer.Option(
            "--multicast/--unicast",
            help="Stream to the multicast group, or only to clients that send KEEPALIVE.",
        ),
    ] = True,
    local: Annotated[str, typer.Option(help=f"{LocalHelp} to serve on.")] = "127.0.0.1",
    command_port: Annotated[
        int, number(SERVER_PORT, "The command port to serve on (0: any free one).")
    ] = DEFAULT_COMMAND_PORT,
    data_port: DataPortOpt = None,
    group: GroupOpt = None,
    duration: Annotated[
        float | None, number(WATCH_S, "Stop after this many seconds (default: at the end).")
    ] = None,
    natnet_version: Annotated[
        str | None,
        typer.Option(help="NatNet version of the frames, for captures without SERVERINFO."),
    ] = None,
) -> None:
    """Serve a captured session (pcapng/pcap) as a NatNet server.

    The capture's own SERVERINFO and MODELDEF answer the handshake; its frames are then sent
    as they were captured, with their original inter-arrival times.
    """
    version = parse_version(natnet_version)
    if not file.exists():
        raise _fail(f"no such file: {file}")
    try:
        session = load_session(file)
    except (PcapError, OSError) as e:
        raise _fail(f"{file}: {e}") from e
    if not session.frames:
        raise _fail(f"{file}: no NatNet frames in the capture")
    if session.server_info is None:
        if version is None:
            raise _fail(f"{file}: no SERVERINFO in the capture; give --natnet-version")
        session.server_info = ServerInfo("Motive", NatNetVersion(0), version)
    info = session.server_info
    base = NatNetServerConfig(
        bind_address=local,
        command_port=command_port,
        data_port=data_port or info.data_port or DEFAULT_DATA_PORT,
        multicast=multicast,
        multicast_group=group or info.multicast_group or DEFAULT_MULTICAST_GROUP,
        multicast_interface=local if local != "0.0.0.0" else "127.0.0.1",
        multicast_ttl=0 if _is_loopback(local) else 1,
    )
    server = session_server(session, base)
    cfg = server.config
    span_s = (session.frames[-1][0] - session.frames[0][0]) / 1e9
    stop = threading.Event()
    timer = threading.Timer(duration, stop.set) if duration is not None else None
    try:
        server.start()
    except RigError as e:
        raise _fail(str(e)) from e
    try:
        how = "unicast" if not multicast else f"multicast {cfg.multicast_group}:{cfg.data_port}"
        console.print(
            f"serving {file.name}: {len(session.frames)} frames ({span_s:.1f} s) of "
            f"{cfg.app_name} {cfg.app_version}, NatNet {cfg.natnet_version} on "
            f"{cfg.bind_address}:{server.command_port} ({how})",
            highlight=False,
            soft_wrap=True,
        )
        console.file.flush()
        if timer is not None:
            timer.start()
        sent = replay_session(server, session, loop=loop, rate_scale=rate_scale, stop=stop)
    except KeyboardInterrupt:
        sent = -1
    finally:
        if timer is not None:
            timer.cancel()
        server.close()
    if sent >= 0:
        console.print(f"sent {sent} frames", highlight=False)

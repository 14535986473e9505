"""NatNetClient ↔ NatNetServer on the loopback interface (NatNet 3.0 and 4.1; unicast with
keep-alives, and multicast on lo where the kernel allows it). Nothing here leaves 127.0.0.1."""

from __future__ import annotations

import math
import random
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from skinlearn.frames import MocapFrame
from skinlearn.rig.base import DeviceLost, RigError
from skinlearn.rig.natnet.client import NatNetClient, NatNetClientConfig
from skinlearn.rig.natnet.packets import (
    FRAME_MODELS_CHANGED,
    FrameOfData,
    LabeledMarker,
    MarkerSetDescription,
    MessageId,
    ModelDef,
    NatNetVersion,
    Response,
    RigidBodyData,
    RigidBodyDescription,
    RigidBodyMarkerDescription,
    build_packet,
    decode_packet,
)
from skinlearn.rig.natnet.server import (
    NatNetServer,
    NatNetServerConfig,
    load_session,
    replay_session,
    server_config_for,
    session_server,
)

FIXTURES = Path(__file__).parent / "fixtures" / "natnet-motive-2.1"
VERSIONS = [NatNetVersion(3, 0), NatNetVersion(4, 1)]
MODEL = ModelDef(
    (
        RigidBodyDescription("base", 1),
        RigidBodyDescription(
            "tip", 2, 1, (0.0, 0.0, 0.125), (RigidBodyMarkerDescription((0.015625, 0.0, 0.0)),)
        ),
        MarkerSetDescription("tip", ("tip_1",)),
    )
)
TIP = RigidBodyData(2, (0.25, 0.5, -0.125), (0.0, 0.0, 0.5, 0.8660253882408142), 0.0005, 1)
BASE_LOST = RigidBodyData(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, 0)
MARKER = LabeledMarker(0x00020001, (0.26, 0.5, -0.125), 0.014, 0x0A, 0.0002)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def random_group() -> str:
    return f"239.255.{random.randint(1, 254)}.{random.randint(1, 254)}"


def multicast_on_lo_works() -> str | None:
    """None if a multicast datagram sent out of 127.0.0.1 reaches a member on lo, else why not."""
    group, port = random_group(), free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        rx.bind((group, port))
        mreq = socket.inet_aton(group) + socket.inet_aton("127.0.0.1")
        rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        tx.sendto(b"ping", (group, port))
        rx.settimeout(0.5)
        rx.recv(16)
    except OSError as e:
        return f"the kernel refuses multicast on the loopback interface: {e}"
    finally:
        rx.close()
        tx.close()
    return None


MULTICAST_SKIP = multicast_on_lo_works()
needs_multicast = pytest.mark.skipif(MULTICAST_SKIP is not None, reason=MULTICAST_SKIP or "")


def server_config(version: NatNetVersion, multicast: bool) -> NatNetServerConfig:
    return NatNetServerConfig(
        app_name="TestMotive",
        app_version=NatNetVersion(3, 1, 2),
        natnet_version=version,
        clock_hz=10_000_000,
        frame_rate_hz=240.0,
        command_port=0,
        data_port=free_udp_port(),
        multicast=multicast,
        multicast_group=random_group(),
        multicast_ttl=0,
        unicast=not multicast,
    )


def client_config(server: NatNetServer, multicast: bool, **kw: object) -> NatNetClientConfig:
    cfg = NatNetClientConfig(
        server_address="127.0.0.1",
        local_address="127.0.0.1",
        command_port=server.command_port,
        multicast=multicast,
        silence_timeout_s=5.0,  # generous: a loaded test machine must not look like an outage
        keepalive_interval_s=0.05,
    )
    return replace(cfg, **kw)  # type: ignore[arg-type]


def wait_for(predicate: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


def read_n(client: NatNetClient, n: int, timeout_s: float = 2.0) -> list[MocapFrame]:
    got: list[MocapFrame] = []

    def enough() -> bool:
        got.extend(client.read())
        return len(got) >= n

    assert wait_for(enough, timeout_s), f"received {len(got)} of {n} frames"
    return got


@pytest.fixture(
    params=[(mode, v) for mode in ("unicast", "multicast") for v in VERSIONS],
    ids=lambda p: f"{p[0]}-{p[1].major}.{p[1].minor}",
)
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[NatNetServer, NatNetClient]]:
    mode, version = request.param
    multicast = mode == "multicast"
    if multicast and MULTICAST_SKIP is not None:
        pytest.skip(MULTICAST_SKIP)
    server = NatNetServer(server_config(version, multicast), MODEL)
    with server, NatNetClient(client_config(server, multicast)) as client:
        if not multicast:
            assert server.wait_for_unicast_client(2.0)
        yield server, client


def test_handshake(pair: tuple[NatNetServer, NatNetClient]) -> None:
    server, client = pair
    info = client.server_info
    assert info is not None
    assert info.app_name == "TestMotive" and info.app_version == NatNetVersion(3, 1, 2)
    assert info.natnet_version == server.config.natnet_version
    assert info.clock_hz == 10_000_000
    assert info.data_port == server.config.data_port
    assert info.multicast == server.config.multicast
    assert client.frame_rate_hz == 240.0
    assert client.body_names == {1: "base", 2: "tip"}
    assert client.model == MODEL
    assert client.request("NoSuchCommand") is None  # UNRECOGNIZED_REQUEST
    rtt_s, ticks = client.echo()
    assert 0 < rtt_s < 1 and abs(ticks - server.ticks()) < 10_000_000


def test_frames_arrive_with_names_poses_and_latency(
    pair: tuple[NatNetServer, NatNetClient],
) -> None:
    server, client = pair
    t_before = time.monotonic_ns()
    for i in range(5):
        server.send_frame(1000 + i, [TIP, BASE_LOST], [MARKER], latency_s=0.0055)
    frames = read_n(client, 5)
    assert [f.frame_number for f in frames] == list(range(1000, 1005))
    f = frames[0]
    tip, base = f.body("tip"), f.body(1)
    assert tip is not None and base is not None
    assert (tip.id, tip.position_m, tip.orientation, tip.valid) == (
        2,
        TIP.position_m,
        TIP.orientation,
        True,
    )
    assert tip.mean_error_m == pytest.approx(0.0005)
    assert base.name == "base" and not base.valid  # a lost body: params bit 0 clear
    assert f.latency_s == pytest.approx(0.0055, abs=1e-7)
    (m,) = f.markers
    assert (m.id, m.params) == (MARKER.id, MARKER.params)
    assert m.position_m == pytest.approx(MARKER.position_m)
    assert t_before <= f.host_time_ns <= time.monotonic_ns()
    assert client.latest() == frames[-1]
    s = client.stats()
    assert (s.frames, s.decode_errors, s.missed_frames, s.out_of_order) == (5, 0, 0, 0)


def test_silent_stream_raises_device_lost(pair: tuple[NatNetServer, NatNetClient]) -> None:
    server, _ = pair
    multicast = server.config.multicast
    with NatNetClient(client_config(server, multicast, silence_timeout_s=0.3)) as quick:
        if not multicast:
            assert wait_for(lambda: len(server.unicast_clients()) == 2)
        server.send_frame(1, [TIP])
        read_n(quick, 1)
        deadline = time.monotonic() + 5.0
        with pytest.raises(DeviceLost) as info:
            while time.monotonic() < deadline:
                assert quick.read() == []
                time.sleep(0.005)
        assert info.value.device == f"127.0.0.1:{server.command_port}"
        assert "no NatNet frames" in str(info.value)
        server.send_frame(2, [TIP])  # the stream coming back ends the outage
        assert wait_for(lambda: quick.stats().frames == 2)
        assert [f.frame_number for f in quick.read()] == [2]


def test_frame_number_gaps_and_reordering_are_counted(
    pair: tuple[NatNetServer, NatNetClient],
) -> None:
    server, client = pair
    for n in (10, 11, 14, 15, 12):
        server.send_frame(n, [TIP])
    read_n(client, 5)
    s = client.stats()
    assert (s.gaps, s.missed_frames, s.out_of_order) == (1, 2, 1)


def test_models_changed_flag_refreshes_names(pair: tuple[NatNetServer, NatNetClient]) -> None:
    server, client = pair
    server.set_model(ModelDef((RigidBodyDescription("renamed", 2),)))
    server.send_frame(1, [TIP], params=FRAME_MODELS_CHANGED)
    assert wait_for(lambda: client.body_names == {2: "renamed"})
    server.send_frame(2, [TIP])
    assert wait_for(lambda: any(f.body("renamed") for f in client.read()))


def test_unicast_garbage_is_counted_not_raised() -> None:
    cfg = server_config(NatNetVersion(4, 1), multicast=False)
    with NatNetServer(cfg, MODEL) as server, NatNetClient(client_config(server, False)) as client:
        assert server.wait_for_unicast_client(2.0)
        (client_addr,) = server.unicast_clients()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:
            rogue.bind(("127.0.0.1", 0))
            rogue.sendto(b"\x07\x00\xff\x00abc", client_addr)  # truncated frame
            rogue.sendto(build_packet(77, b"??"), client_addr)  # unknown id
            rogue.sendto(build_packet(MessageId.FRAMEOFDATA, b"\x01\x00\x00\x00"), client_addr)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as foreign:
            foreign.bind(("127.0.0.2", 0))  # another host on lo: not our server
            foreign.sendto(b"\x07\x00\x00\x00", client_addr)
        server.send_frame(5, [TIP])
        read_n(client, 1)
        s = client.stats()
        assert (s.decode_errors, s.unknown_ids, s.foreign, s.frames) == (2, 1, 1, 1)
        assert s.keepalives >= 1


def test_keepalives_keep_a_unicast_client_registered() -> None:
    cfg = server_config(NatNetVersion(3, 0), multicast=False)
    with NatNetServer(cfg) as server, NatNetClient(client_config(server, False)) as client:
        assert server.wait_for_unicast_client(2.0)
        served = server.stats().requests
        # every 0.05 s a KEEPALIVE reaches the server, which keeps the client registered
        assert wait_for(lambda: server.stats().requests >= served + 5)
        assert client.stats().keepalives >= 5
        assert len(server.unicast_clients()) == 1


def test_a_silent_unicast_client_expires() -> None:
    cfg = replace(server_config(NatNetVersion(3, 0), multicast=False), unicast_timeout_s=0.5)
    with NatNetServer(cfg) as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as quiet:
        quiet.bind(("127.0.0.1", 0))
        quiet.settimeout(5.0)
        quiet.sendto(build_packet(MessageId.KEEPALIVE), server.address)
        assert server.wait_for_unicast_client(2.0)
        server.send_frame(1, [TIP])
        frame = decode_packet(quiet.recv(1024), NatNetVersion(3, 0))
        assert isinstance(frame, FrameOfData) and frame.frame_number == 1
        # no more keep-alives: dropped, and told so
        assert quiet.recv(1024) == build_packet(MessageId.DISCONNECTBYTIMEOUT)
        assert server.unicast_clients() == []


def test_disconnect_unregisters_the_unicast_client() -> None:
    cfg = server_config(NatNetVersion(3, 0), multicast=False)
    with NatNetServer(cfg) as server:
        with NatNetClient(client_config(server, False)):
            assert server.wait_for_unicast_client(2.0)
        assert wait_for(lambda: server.unicast_clients() == [])


def test_queue_keeps_the_newest_frames() -> None:
    cfg = server_config(NatNetVersion(4, 1), multicast=False)
    server = NatNetServer(cfg)
    with server, NatNetClient(client_config(server, False, max_queued_frames=3)) as client:
        assert server.wait_for_unicast_client(2.0)
        for n in range(1, 6):
            server.send_frame(n, [TIP])
        assert wait_for(lambda: client.stats().frames == 5)
        assert [f.frame_number for f in client.read()] == [3, 4, 5]
        assert client.stats().dropped == 2


def test_no_server_raises_device_lost_quickly() -> None:
    port = free_udp_port()  # nobody listens there
    cfg = NatNetClientConfig(
        server_address="127.0.0.1", command_port=port, reply_timeout_s=0.05, retries=2
    )
    t0 = time.monotonic()
    with pytest.raises(DeviceLost, match="CONNECT"):
        NatNetClient(cfg).connect()
    assert time.monotonic() - t0 < 1.0


def test_busy_command_port_is_a_rig_error() -> None:
    with NatNetServer(server_config(NatNetVersion(3, 0), False)) as server:
        clash = NatNetServerConfig(command_port=server.command_port, multicast=False)
        with pytest.raises(RigError, match="bind"):
            NatNetServer(clash).start()


def test_request_handler_answers_other_commands() -> None:
    def handler(command: str) -> Response | None:
        return Response.of_int(0) if command.startswith("StartRecording") else None

    cfg = server_config(NatNetVersion(4, 1), multicast=False)
    server = NatNetServer(cfg, request_handler=handler)
    with server, NatNetClient(client_config(server, False)) as client:
        reply = client.request("StartRecording")
        assert reply is not None and reply.as_int() == 0
        assert client.request("StopRecording") is None


def test_replayed_capture_reaches_the_client() -> None:
    session = load_session(FIXTURES / "traffic.pcapng")
    assert session.server == ("192.168.0.106", 1510)
    assert session.frame_rate_hz == 120.0 and len(session.frames) == 518
    assert session.modeldef_packet == (FIXTURES / "modeldef_packet_v3.bin").read_bytes()
    base = server_config(NatNetVersion(4, 1), multicast=False)
    cfg = server_config_for(session, base)
    assert (cfg.app_name, cfg.natnet_version, cfg.clock_hz) == ("Motive", (3, 0, 0, 0), 3312787)
    session.frames = session.frames[:40]
    server = session_server(session, base)
    assert server.config == cfg
    with server, NatNetClient(client_config(server, False)) as client:
        assert server.wait_for_unicast_client(2.0)
        assert client.body_names == {2: "RaceQuad"} and client.frame_rate_hz == 120.0
        assert replay_session(server, session, rate_scale=8.0) == 40
        frames = read_n(client, 40)
    assert [f.frame_number for f in frames] == list(range(162734, 162774))
    first = frames[0].body("RaceQuad")
    assert first is not None and first.position_m == pytest.approx(
        (0.1744466, 1.4471314, -0.7343040), rel=1e-6
    )
    expected = decode_packet(session.frames[0][1], NatNetVersion(3, 0))
    assert isinstance(expected, FrameOfData)
    assert frames[0].latency_s == pytest.approx(expected.latency_s(3312787))
    # replayed with the capture's timing, sped up 8×: 39 gaps of ~8.3 ms / 8
    span_s = (frames[-1].host_time_ns - frames[0].host_time_ns) / 1e9
    assert 0.6 * 39 / 120 / 8 < span_s < 0.5


@needs_multicast
def test_two_multicast_clients_share_the_group() -> None:
    cfg = server_config(NatNetVersion(4, 1), multicast=True)
    with (
        NatNetServer(cfg, MODEL) as server,
        NatNetClient(client_config(server, True)) as a,
        NatNetClient(client_config(server, True)) as b,
    ):
        server.send_frame(7, [TIP])
        assert [f.frame_number for f in read_n(a, 1)] == [7]
        assert [f.frame_number for f in read_n(b, 1)] == [7]


@pytest.mark.parametrize("version", [NatNetVersion(2, 5), NatNetVersion(2, 6)], ids=str)
def test_a_natnet_2_x_server_streams_frames(version: NatNetVersion) -> None:
    """Motive 1.x: before 2.6 frames have no timestamp; no 2.x frame carries a latency (the
    "latency" float holds the timestamp, so the client must not report it as one)."""
    cfg = server_config(version, multicast=False)
    with NatNetServer(cfg, MODEL) as server, NatNetClient(client_config(server, False)) as client:
        assert server.wait_for_unicast_client(2.0)
        for n in range(1, 4):
            server.send_frame(n, [TIP, BASE_LOST], timestamp_s=10.0 + n / 8)
        frames = read_n(client, 3)
        assert client.stats().decode_errors == 0
    assert [f.frame_number for f in frames] == [1, 2, 3]
    tip = frames[0].body("tip")
    assert tip is not None and tip.position_m == TIP.position_m
    assert all(math.isnan(f.latency_s) for f in frames)
    if version < (2, 6):
        assert all(math.isnan(f.timestamp_s) and f.timestamp_ns is None for f in frames)
        assert tip.valid  # no params before 2.6: every body counts as tracked
    else:
        assert [f.timestamp_s for f in frames] == [10.125, 10.25, 10.375]
        assert tip.valid and not frames[0].bodies[1].valid


@pytest.mark.parametrize("bad", [math.nan, math.inf], ids=str)
def test_a_body_with_nan_or_inf_arrives_untracked_and_the_stream_goes_on(
    pair: tuple[NatNetServer, NatNetClient], bad: float
) -> None:
    server, client = pair
    broken = replace(TIP, position_m=(bad, 0.5, -0.125))  # params still say "tracked"
    server.send_frame(1, [broken, replace(BASE_LOST, params=1)])
    server.send_frame(2, [TIP, replace(BASE_LOST, params=1)])
    first, second = read_n(client, 2)
    tip, base = first.body("tip"), first.body("base")
    assert tip is not None and base is not None
    assert not tip.valid and base.valid
    assert second.body("tip") == replace(tip, position_m=TIP.position_m, valid=True)
    assert client.stats().decode_errors == 0

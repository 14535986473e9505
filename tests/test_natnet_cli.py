"""``skinlearn mocap replay`` → ``skinlearn mocap listen`` on loopback, with the real capture."""

from __future__ import annotations

import contextlib
import math
import random
import re
import selectors
import socket
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from skinlearn.cli.mocap import app
from skinlearn.rig.natnet.packets import (
    FrameOfData,
    ModelDef,
    NatNetVersion,
    RigidBodyData,
    RigidBodyDescription,
    build_frame,
    decode_packet,
)
from skinlearn.rig.natnet.pcap import read_udp
from skinlearn.rig.natnet.server import NatNetServer, NatNetServerConfig

CAPTURE = Path(__file__).parent / "fixtures" / "natnet-motive-2.1" / "traffic.pcapng"
runner = CliRunner()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def multicast_on_lo() -> bool:
    group, port = f"239.255.{random.randint(1, 254)}.{random.randint(1, 254)}", free_udp_port()
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        try:
            rx.bind((group, port))
            mreq = socket.inet_aton(group) + socket.inet_aton("127.0.0.1")
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            tx.sendto(b"x", (group, port))
            rx.settimeout(0.5)
            rx.recv(4)
        except OSError:
            return False
    return True


MULTICAST = multicast_on_lo()


def capture_poses() -> set[tuple[str, ...]]:
    """Rigid body 2's poses in the capture as the live table prints them (3 decimals)."""
    poses = set()
    for d in read_udp(CAPTURE):
        frame = decode_packet(d.payload, NatNetVersion(3, 0))
        if isinstance(frame, FrameOfData):
            (b,) = frame.rigid_bodies
            values = (*b.position_m, *b.orientation)
            poses.add((*(f"{v:.3f}" for v in values), "valid" if b.tracking_valid else "LOST"))
    return poses


@pytest.fixture(scope="module")
def replay_port() -> Iterator[int]:
    """A ``mocap replay --loop`` subprocess serving the capture (to multicast, where lo allows
    it, and to unicast clients); yields its command port."""
    port, data_port = free_udp_port(), free_udp_port()
    group = f"239.255.{random.randint(1, 254)}.{random.randint(1, 254)}"
    args = [str(CAPTURE), "--loop", "--duration", "30", "--command-port", str(port)]
    args += ["--data-port", str(data_port), "--group", group]
    if not MULTICAST:
        args.append("--unicast")
    code = "from skinlearn.cli.mocap import app; app()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "replay", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=20), "replay did not start"
        ready = proc.stdout.readline()
        assert ready.startswith("serving traffic.pcapng: 518 frames"), ready
        assert "Motive 2.1.0.0, NatNet 3.0.0.0" in ready
        yield port
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize("mode", ["--unicast", "--multicast"])
def test_listen_shows_the_replayed_rigid_body(replay_port: int, mode: str) -> None:
    if mode == "--multicast" and not MULTICAST:
        pytest.skip("the kernel refuses multicast on the loopback interface")
    args = ["listen", "--natnet-server", "127.0.0.1", "--command-port", str(replay_port), mode]
    result = runner.invoke(app, [*args, "--duration", "0.6"])
    out = result.output
    assert result.exit_code == 0, out
    assert "Motive 2.1.0.0, NatNet 3.0.0.0" in out
    # live table: rigid body 2, its name, the capture's pose and tracking state
    row = re.search(r"^\s*2\s+RaceQuad\s+(.*)$", out, re.MULTILINE)
    assert row is not None, out
    assert tuple(row.group(1).split()[:8]) in capture_poses()
    assert re.search(r"server frame rate \(Hz\)\s*│\s*120\.00", out)
    frames = re.search(r"frames received\s*│\s*(\d+)", out)
    assert frames is not None and 30 <= int(frames.group(1)) <= 0.6 * 120 + 10  # ~120 Hz
    lat = re.search(r"Motive latency mean / min / max \(ms\)\s*│\s*([\d.]+) /", out)
    assert lat is not None and 4.5 < float(lat.group(1)) < 6.5  # the capture's ~5.5 ms
    assert re.search(r"^2\s+RaceQuad\s+\d+\s+100\.0", out, re.MULTILINE)  # tracked throughout


def test_listen_without_a_server_fails_with_one_line() -> None:
    port = free_udp_port()
    result = runner.invoke(app, ["listen", "--command-port", str(port), "--timeout", "0.3"])
    assert result.exit_code == 1
    assert "no answer to CONNECT" in result.output


def test_replay_rejects_files_that_are_not_captures(tmp_path: Path) -> None:
    bad = tmp_path / "notes.pcapng"
    bad.write_text("not a capture")
    result = runner.invoke(app, ["replay", str(bad), "--command-port", str(free_udp_port())])
    assert result.exit_code == 1
    assert "not a pcap or pcapng file" in result.output
    missing = runner.invoke(app, ["replay", str(tmp_path / "none.pcapng")])
    assert missing.exit_code == 1 and "no such file" in missing.output


@contextlib.contextmanager
def streaming_server(version: NatNetVersion, frame: Callable[[int], bytes]) -> Iterator[int]:
    """A unicast NatNetServer in this process announcing ``version`` and sending the packet
    ``frame(n)`` for n = 1, 2, ... at 100 Hz; yields its command port."""
    model = ModelDef(tuple(RigidBodyDescription(n, i) for i, n in ((1, "base"), (2, "tip"))))
    cfg = NatNetServerConfig(
        natnet_version=version, command_port=0, multicast=False, data_port=free_udp_port()
    )
    stop = threading.Event()
    with NatNetServer(cfg, model) as server:

        def stream() -> None:
            n = 0
            while not stop.wait(0.01):
                n += 1
                server.send_packet(frame(n))

        sender = threading.Thread(target=stream, daemon=True)
        sender.start()
        try:
            yield server.command_port
        finally:
            stop.set()
            sender.join(timeout=2)


def listen_command(port: int) -> list[str]:
    exe = str(Path(sys.executable).with_name("skinlearn"))
    return [exe, "mocap", "listen", "--command-port", str(port), "--unicast", "--duration", "1"]


def test_installed_listen_shows_a_nan_body_as_lost() -> None:
    """A body whose pose is NaN (or whose error is inf) is shown untracked, not crashed on."""
    v3 = NatNetVersion(3, 0)
    base = RigidBodyData(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0005, 1)
    tip = RigidBodyData(2, (math.nan, 0.5, 0.25), (0.0, 0.0, 0.0, 1.0), math.inf, 1)

    def frame(n: int) -> bytes:
        return build_frame(FrameOfData(n, rigid_bodies=(base, tip)), v3)

    with streaming_server(v3, frame) as port:
        out = subprocess.run(listen_command(port), capture_output=True, text=True, timeout=60)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "Traceback" not in text
    assert re.search(r"^\s*2\s+tip\s.*LOST", out.stdout, re.MULTILINE), text
    assert re.search(r"^\s*1\s+base\s.*valid", out.stdout, re.MULTILINE), text
    # summary: tip never tracked, base always
    assert re.search(r"^2\s+tip\s+\d+\s+0\.0\s", out.stdout, re.MULTILINE), text
    assert re.search(r"^1\s+base\s+\d+\s+100\.0\s", out.stdout, re.MULTILINE), text


def motive_1_5_frame(n: int) -> bytes:
    """A NatNet 2.5 frame as Motive 1.5 sends it, field by field: one rigid body (id 1) with
    no markers, ending "latency", timecode, subframe, end-of-data tag (no timestamp)."""
    payload = b"".join(
        [
            struct.pack("<I", n),  # frame number
            struct.pack("<i", 0),  # marker sets
            struct.pack("<i", 0),  # other markers
            struct.pack("<i", 1),  # rigid bodies
            struct.pack("<i3f4f", 1, 0.25, 0.5, 0.75, 0.0, 0.0, 0.0, 1.0),  # id, xyz, quat
            struct.pack("<i", 0),  # the body's markers
            struct.pack("<f", 0.0005),  # mean error
            struct.pack("<i", 0),  # skeletons
            struct.pack("<i", 0),  # labeled markers
            struct.pack("<f", n / 100),  # "latency"
            struct.pack("<II", 0, 0),  # timecode, subframe
            struct.pack("<i", 0),  # end-of-data tag
        ]
    )
    return struct.pack("<HH", 7, len(payload)) + payload


def test_installed_listen_reads_a_motive_1_5_stream() -> None:
    """NatNet 2.5 frames (no timestamp field) decode: the body is shown, nothing undecodable."""
    with streaming_server(NatNetVersion(2, 5), motive_1_5_frame) as port:
        out = subprocess.run(listen_command(port), capture_output=True, text=True, timeout=60)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "NatNet 2.5" in out.stdout
    frames = re.search(r"frames received\s*│\s*(\d+)", out.stdout)
    assert frames is not None and int(frames.group(1)) >= 30, text  # ~100 Hz for 1 s
    assert re.search(r"undecodable / unknown id / other senders\s*│\s*0 / 0 / 0", out.stdout), text
    assert re.search(r"^\s*1\s+base\s+0\.250\s+0\.500\s+0\.750\s.*valid", out.stdout, re.M), text

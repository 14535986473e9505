"""skinlearn doctor against the emulated rig, healthy and broken."""

from __future__ import annotations

import logging
import math
import socket
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.cli.common import console
from skinlearn.config import dumps_toml
from skinlearn.rig.doctor import check_rig
from skinlearn.rig.emulate import EmulatedRig, EmulatorConfig


@pytest.fixture
def emulator():
    em = EmulatedRig(EmulatorConfig(command_port=0, multicast=False)).start()
    yield em
    em.close()


def _by_name(checks):
    return {c.name: c for c in checks}


def test_healthy_rig_passes_every_check(
    emulator: EmulatedRig, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO):
        checks = _by_name(check_rig(emulator.rig_config(), listen_s=0.5))
    assert all(c.status == "ok" for c in checks.values()), checks
    rate = float(checks["skin stream"].detail.split(" frames/s")[0])
    assert rate == pytest.approx(250, rel=0.05)
    assert "NatNet 3.0" in checks["NatNet"].detail
    assert "tracked in" in checks["tracking"].detail
    # the watchdog check trips the watchdog on purpose: its pass, not a warning in the log
    watchdog = checks["valve watchdog"].detail
    assert watchdog.startswith("tripped on purpose, as expected: vented on its own")
    assert 150 <= float(watchdog.split("its own ")[1].split(" ms")[0]) <= 600
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert warnings == []
    assert emulator.valve_board.trips >= 1  # it did trip


def test_swapped_ports_are_named_as_swapped(emulator: EmulatedRig) -> None:
    cfg = emulator.rig_config()
    skin_path, valve_path = cfg.skin.port, cfg.valves.port
    cfg = replace(
        cfg, skin=replace(cfg.skin, port=valve_path), valves=replace(cfg.valves, port=skin_path)
    )
    checks = _by_name(check_rig(cfg, listen_s=0.3))
    skin, valves = checks["skin board"], checks["valve board"]
    assert skin.status == valves.status == "fail"
    assert skin.detail.startswith(f"the valve board answers on {valve_path}")
    assert valves.detail.startswith(f"the skin board answers on {skin_path}")
    for c in (skin, valves):
        assert c.fix.startswith("the ports look swapped")
        assert f"the skin board is on {skin_path} and the valve board on {valve_path}" in c.fix
        assert "flash" not in c.fix
    assert "valve watchdog" not in checks and "skin stream" not in checks
    assert emulator.valve_board.duty == (0.0, 0.0)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_multicast_silence_points_at_the_interface_and_routing(emulator: EmulatedRig) -> None:
    # The emulator streams unicast only: the handshake works, no multicast frame ever comes.
    # A group and port of its own, so no other multicast stream on this host can answer.
    cfg = emulator.rig_config()
    group, port = "239.255.42.77", _free_udp_port()
    cfg = replace(
        cfg,
        mocap=replace(cfg.mocap, multicast=True, multicast_group=group, data_port=port),
    )
    checks = _by_name(check_rig(cfg, listen_s=0.3))
    assert checks["NatNet"].status == "ok" and "multicast" in checks["NatNet"].detail
    stream = checks["mocap stream"]
    assert stream.status == "fail"
    assert f"{group}:{port}" in stream.detail
    assert "[mocap] local (now 127.0.0.1)" in stream.fix
    assert "multicast routing" in stream.fix and f"ip route get {group}" in stream.fix


def test_missing_port_says_how_to_fix(emulator: EmulatedRig) -> None:
    cfg = emulator.rig_config()
    cfg = replace(cfg, skin=replace(cfg.skin, port="/dev/ttyACM9"))
    checks = _by_name(check_rig(cfg, listen_s=0.3))
    assert checks["skin port"].status == "fail"
    assert "/dev/ttyACM9" in checks["skin port"].detail
    assert "dialout" in checks["skin port"].fix
    assert checks["valve board"].status == "ok"  # the other checks still run


def test_wrong_body_name_and_channel_count(emulator: EmulatedRig) -> None:
    cfg = emulator.rig_config()
    cfg = replace(
        cfg, mocap=replace(cfg.mocap, tip_body="ring2"), skin=replace(cfg.skin, channels=("A",))
    )
    checks = _by_name(check_rig(cfg, listen_s=0.3))
    assert checks["rigid bodies"].status == "fail" and "ring2" in checks["rigid bodies"].detail
    assert checks["skin board"].status == "fail" and "SKIN_CHANNELS" in checks["skin board"].fix


def test_stopped_stream_and_no_server(emulator: EmulatedRig) -> None:
    emulator.stop_mocap()
    checks = _by_name(check_rig(emulator.rig_config(), listen_s=0.5))
    assert checks["mocap stream"].status == "fail"
    cfg = emulator.rig_config()
    cfg = replace(cfg, mocap=replace(cfg.mocap, command_port=9))  # nothing listens there
    checks = _by_name(check_rig(cfg, listen_s=0.3))
    assert checks["NatNet"].status == "fail" and "Data Streaming" in checks["NatNet"].fix


def test_cli_exit_codes(emulator: EmulatedRig, tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(dumps_toml(emulator.rig_config()).split("[twin]")[0])
    runner = CliRunner()
    res = runner.invoke(app, ["doctor", "--rig", str(good)])
    assert res.exit_code == 0, res.output
    assert "the rig is ready" in res.output
    res = runner.invoke(app, ["doctor", "--rig", str(good), "--skin-port", "/dev/nope"])
    assert res.exit_code == 1
    assert "check(s) failed" in res.output


def test_cli_title_names_the_rig_and_fixes_keep_their_brackets(
    emulator: EmulatedRig, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = emulator.rig_config()
    cfg = replace(cfg, mocap=replace(cfg.mocap, tip_body="ring2"))
    toml = tmp_path / "lab.toml"
    toml.write_text(dumps_toml(cfg).split("[twin]")[0])
    monkeypatch.setattr(console, "width", 400)  # one line per row: the text as printed
    res = CliRunner().invoke(app, ["doctor", "--rig", str(toml), "--natnet-server", "127.0.0.1"])
    assert res.exit_code == 1
    title = next(line for line in res.output.splitlines() if "skinlearn doctor:" in line)
    assert "doctor: sim" not in title
    assert f"{toml} + flags" in title
    assert f"skin {cfg.skin.port}, valves {cfg.valves.port}, NatNet 127.0.0.1" in title
    # rich markup would swallow "[mocap]" and leave "set  base_body"
    assert "set [mocap] base_body and tip_body" in res.output


def test_curvature_is_the_median_of_the_window_not_its_last_frame() -> None:
    """Motive's orientation noise moves one frame's curvature by tenths of a degree (σ 0.12° on
    the twin): the doctor reports the median of the tracked frames, so a last frame that is off
    (here by 27°) does not set the figure."""
    from skinlearn.frames import MocapFrame, RigidBody
    from skinlearn.kinematics import quat_from_axis_angle
    from skinlearn.rig.config import RigConfig
    from skinlearn.rig.doctor import Doctor

    cfg = RigConfig(kind="hardware")
    m = cfg.mocap
    ids = {m.base_body: 1, m.tip_body: 2}

    def frame(k: int, q_deg: float) -> MocapFrame:
        tip = quat_from_axis_angle(m.normal_in_base, math.radians(q_deg))
        poses = {m.base_body: (0.0, 0.0, 0.0, 1.0), m.tip_body: tip}
        bodies = tuple(RigidBody(ids[n], (0.0, 0.0, 0.0), poses[n], True, name=n) for n in m.bodies)
        return MocapFrame(k, math.nan, math.nan, bodies, 0)

    frames = [frame(k, 3.0 + 0.1 * (k % 3 - 1)) for k in range(9)] + [frame(9, 30.0)]
    doctor = Doctor(cfg, move=False)
    doctor._tracking(frames)
    curvature = _by_name(doctor.checks)["curvature"]
    assert curvature.status == "ok", curvature
    assert abs(float(curvature.detail.split("° now")[0])) == pytest.approx(3.0, abs=0.05)
    assert "(the median of 10 frames)" in curvature.detail

    doctor = Doctor(cfg, move=False)  # a straight robot, a hair below zero: no "-0.0°"
    doctor._tracking([frame(k, -0.01) for k in range(5)])
    assert _by_name(doctor.checks)["curvature"].detail.startswith("0.0° now")


def test_skin_rate_is_counted_over_the_time_that_passed(
    emulator: EmulatedRig, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A loaded host oversleeps the listen window (here by half): the frames that arrived are
    divided by the time that passed, not by the window asked for (which read 376 frames/s)."""
    import skinlearn.rig.doctor as doctor

    sleep = doctor.time.sleep

    def oversleep(seconds: float) -> None:
        sleep(1.5 * seconds if seconds == 0.5 else seconds)

    monkeypatch.setattr(doctor.time, "sleep", oversleep)
    checks = _by_name(check_rig(emulator.rig_config(), listen_s=0.5, move=False))
    stream = checks["skin stream"]
    assert stream.status == "ok", stream
    assert float(stream.detail.split(" frames/s")[0]) == pytest.approx(250, rel=0.05)

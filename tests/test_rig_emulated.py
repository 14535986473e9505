"""The emulated rig driven through the hardware rig: real pseudo-terminals, real NatNet."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from skinlearn.config import dumps_toml
from skinlearn.record.inspect import read_session
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, SessionFault, record
from skinlearn.rig.base import DeviceLost, RigError
from skinlearn.rig.emulate import EmulatedRig, EmulatorConfig
from skinlearn.rig.hardware import HardwareRig
from skinlearn.rig.serial.link import ValveLink


@pytest.fixture
def emulator():
    em = EmulatedRig(EmulatorConfig(command_port=0, multicast=False)).start()
    yield em
    em.close()


def _tick_loop(rig: HardwareRig, seconds: float, rate_hz: float = 85.0):
    skin, mocap = [], []
    t0 = rig.now_ns()
    k = 0
    while rig.now_ns() - t0 < seconds * 1e9:
        k += 1
        rig.wait_until(t0 + round(k * 1e9 / rate_hz))
        skin += rig.read_skin()
        mocap += rig.read_mocap()
        rig.set_pwm((0.5, 0.0))
    return skin, mocap


def test_frames_arrive_complete_and_in_order(emulator: EmulatedRig) -> None:
    rig = HardwareRig(emulator.rig_config())
    with rig:
        rig.read_skin()
        rig.read_mocap()
        skin0, mocap0 = emulator.stats.skin_frames_sent, emulator.stats.mocap_frames_sent
        skin, mocap = _tick_loop(rig, 5.5)
        sent_skin = emulator.stats.skin_frames_sent - skin0
        sent_mocap = emulator.stats.mocap_frames_sent - mocap0
        time.sleep(0.05)  # what is on the wire arrives
        skin += rig.read_skin()
        mocap += rig.read_mocap()
    assert sent_skin >= 5 * 250 and sent_mocap >= 5 * 120
    assert len(skin) >= 0.999 * sent_skin and len(mocap) >= 0.999 * sent_mocap
    assert np.all(np.diff([f.seq for f in skin]) % 65536 == 1)
    assert np.all(np.diff([f.frame_number for f in mocap]) == 1)
    assert np.all(np.diff([f.host_time_ns for f in skin]) >= 0)
    assert {b.name for b in mocap[-1].bodies} == {"base", "tip"}
    assert 0.004 < mocap[-1].latency_s < 0.008  # Motive-style latency carried through
    # the valves moved the twin, and closing the rig vented them
    assert emulator.twin.q > 0.3
    assert emulator.valve_board.duty == (0.0, 0.0)


def test_vanished_skin_port_raises_device_lost(emulator: EmulatedRig) -> None:
    rig = HardwareRig(emulator.rig_config())
    with rig:
        _tick_loop(rig, 0.3)
        emulator.vanish_skin_port()
        with pytest.raises(DeviceLost) as info:
            _tick_loop(rig, 3.0)
        assert emulator.skin_pty.path in str(info.value)


def test_stopped_mocap_raises_device_lost(emulator: EmulatedRig) -> None:
    rig = HardwareRig(emulator.rig_config())
    with rig:
        _tick_loop(rig, 0.3)
        emulator.stop_mocap()
        with pytest.raises(DeviceLost, match=r"127\.0\.0\.1"):
            _tick_loop(rig, 3.0)


def test_valve_watchdog_vents_when_the_host_goes_quiet(emulator: EmulatedRig) -> None:
    # a host that hangs after one command: no keep-alive, nothing more sent
    with ValveLink(emulator.valve_pty.path, keepalive_s=0.0) as valves:
        valves.identify(timeout_s=2.0)
        valves.set_duty((0.7, 0.0), wait=True)
        assert emulator.valve_board.duty == (0.7, 0.0)
        time.sleep(0.35)
        assert emulator.valve_board.duty == (0.0, 0.0)
        assert emulator.stats.watchdog_trips >= 1


def test_firmware_clamp_holds_whatever_the_host_asks(emulator: EmulatedRig) -> None:
    cfg = emulator.rig_config(max_duty=1.0)
    with HardwareRig(cfg) as rig:
        rig.set_pwm((1.0, 0.0))
        time.sleep(0.1)
        assert emulator.valve_board.duty == (0.9, 0.0)  # the firmware's 900 ‰


def test_wrong_body_names_are_named(emulator: EmulatedRig) -> None:
    from dataclasses import replace

    cfg = emulator.rig_config()
    cfg = replace(cfg, mocap=replace(cfg.mocap, tip_body="ring2"))
    with pytest.raises(RigError, match="no rigid body named 'ring2'"):
        HardwareRig(cfg).connect()


@pytest.mark.parametrize(("fault", "device_attr"), [("port", "skin"), ("mocap", "mocap")])
def test_recording_against_the_emulator_survives_faults(
    emulator: EmulatedRig, tmp_path: Path, fault: str, device_attr: str
) -> None:
    rig = HardwareRig(emulator.rig_config())
    out = tmp_path / "f.mcap"
    timer = threading.Timer(
        1.5, emulator.vanish_skin_port if fault == "port" else emulator.stop_mocap
    )
    timer.start()
    try:
        with pytest.raises(SessionFault) as info:
            record(
                rig,
                generate(PatternConfig(duration_s=10, warmup=False)),
                out,
                SessionConfig(rate_hz=85.0),
            )
    finally:
        timer.cancel()
    expected = emulator.skin_pty.path if fault == "port" else "127.0.0.1"
    assert expected in str(info.value)
    src = read_session(out)
    assert src.complete and src.summary()["ended"] == "fault"
    ticks = src.decoded("/tick")
    assert (ticks[-1][1] - ticks[0][1]) * 1e-9 >= 1.3  # what came before the fault is kept
    # the vent command went out where the valve board was still there
    assert emulator.valve_board.duty == (0.0, 0.0)


def test_cli_record_names_the_device_and_exits_nonzero(
    emulator: EmulatedRig, tmp_path: Path
) -> None:
    toml = tmp_path / "rig.toml"
    toml.write_text(dumps_toml(emulator.rig_config()).split("[twin]")[0])
    out = tmp_path / "cli.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skinlearn",
            "record",
            "--rig",
            str(toml),
            "--out",
            str(out),
            "--no-warmup",
            "--duration",
            "20",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 20000):
        time.sleep(0.1)
    emulator.vanish_skin_port()
    _, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 1
    assert emulator.skin_pty.path in stderr and "Traceback" not in stderr
    error = next(line for line in stderr.splitlines() if line.startswith("error:"))
    path = emulator.skin_pty.path
    assert error.startswith(f"error: {path}: ") and f"{path}: {path}:" not in error, error
    assert read_session(out).complete


def test_cli_error_keeps_bracketed_text_and_leaves_no_file(
    emulator: EmulatedRig,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from dataclasses import replace

    from skinlearn.cli import main

    cfg = emulator.rig_config()
    cfg = replace(cfg, mocap=replace(cfg.mocap, tip_body="ring2"))
    toml = tmp_path / "rig.toml"
    toml.write_text(dumps_toml(cfg).split("[twin]")[0])
    out = tmp_path / "raw" / "never.mcap"
    monkeypatch.setattr(sys, "argv", ["skinlearn", "record", "--rig", str(toml), "--out", str(out)])
    with pytest.raises(SystemExit) as info:
        main()
    err = capsys.readouterr().err
    assert info.value.code == 1
    server = f"127.0.0.1:{emulator.server.command_port}"
    assert err.startswith(f"error: {server}: no rigid body named 'ring2'"), err
    assert "set [mocap] base_body / tip_body" in err  # not swallowed as rich markup
    assert not out.exists()  # the rig never connected: no 0-tick file in data/raw

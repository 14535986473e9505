"""Fault injection in the emulated rig: the spec parser, and each fault as a host sees it."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from skinlearn.config import ConfigError
from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.base import DeviceLost
from skinlearn.rig.emulate import EmulatedRig, EmulatorConfig, Fault, parse_fault
from skinlearn.rig.natnet.client import NatNetClient, NatNetClientConfig
from skinlearn.rig.serial.link import SkinLink, ValveLink

SKINLEARN = Path(__file__).resolve().parents[1] / ".venv" / "bin" / "skinlearn"


# -- the spec -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "fault"),
    [
        ("mocap-stop@1.5", Fault("mocap-stop", 1.5)),
        ("mocap-nan@1:0.5", Fault("mocap-nan", 1.0, 0.5)),
        ("skin-drop@0", Fault("skin-drop", 0.0, None, 1.0)),
        ("skin-drop=0.25@2:3", Fault("skin-drop", 2.0, 3.0, 0.25)),
        ("skin-vanish@2", Fault("skin-vanish", 2.0)),
        ("valve-vanish@0.5", Fault("valve-vanish", 0.5)),
        ("freeze@1:0.4", Fault("freeze", 1.0, 0.4)),
        ("slow-board@1", Fault("slow-board", 1.0, None, 25.0)),
        (" slow-board=10@1e0:2 ", Fault("slow-board", 1.0, 2.0, 10.0)),
    ],
)
def test_parse_fault(text: str, fault: Fault) -> None:
    assert parse_fault(text) == fault


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("mocap-stop", "no '@T'"),
        ("mocap-pause@1", "unknown kind 'mocap-pause' (kinds: mocap-stop, mocap-nan, skin-drop"),
        ("@1", "unknown kind ''"),
        ("freeze@soon", "time 'soon' is not a number of seconds"),
        ("freeze@nan", "time nan must be in [0, 86400] s"),
        ("freeze@inf", "time inf must be in [0, 86400] s"),
        ("freeze@-1", "time -1 must be in [0, 86400] s"),
        ("freeze@1:1e9", "duration 1e9 must be in [0, 86400] s"),
        ("freeze@1:0", "a duration must be > 0"),
        ("freeze@1:", "duration '' is not a number of seconds"),
        ("skin-vanish@1:2", "a vanished port does not come back"),
        ("mocap-nan=1@1", "mocap-nan takes no value"),
        ("skin-drop=0@1", "skin-drop's fraction 0 must be in (0, 1]"),
        ("skin-drop=nan@1", "skin-drop's fraction nan must be in (0, 1]"),
        ("skin-drop=half@1", "value 'half' is not a number"),
        ("slow-board=2.5@1", "slow-board's rate 2.5 must be a whole number of Hz in [1, 1000]"),
        ("slow-board=inf@1", "slow-board's rate inf must be a whole number"),
    ],
)
def test_parse_fault_refuses_with_the_spec_named(text: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    assert str(info.value).startswith(f"--fault {text!r}: {message}"), str(info.value)


def test_fault_windows() -> None:
    f = Fault("freeze", 1.0, 0.5)
    assert [f.active(t) for t in (None, 0.99, 1.0, 1.49, 1.5)] == [False, False, True, True, False]
    assert Fault("mocap-stop", 2.0).active(1e6)


def test_slow_board_must_be_slower_than_the_board() -> None:
    with pytest.raises(ConfigError, match="runs at 250 Hz; a slow board needs a lower rate"):
        EmulatedRig(
            EmulatorConfig(
                command_port=0, multicast=False, faults=(parse_fault("slow-board=250@1"),)
            )
        )


# -- the faults, as a host meets them ----------------------------------------------------------
def _emulator(*specs: str) -> Iterator[EmulatedRig]:
    faults = tuple(parse_fault(s) for s in specs)
    em = EmulatedRig(EmulatorConfig(command_port=0, multicast=False, faults=faults)).start()
    try:
        yield em
    finally:
        em.close()


def _connect_valves(em: EmulatedRig) -> tuple[ValveLink, int]:
    """Connect a host to the valve board: the faults' clock starts; its start on our clock."""
    valves = ValveLink(em.valve_pty.path)
    valves.identify(timeout_s=2.0)
    clock = em.fault_clock_s()
    assert clock is not None and 0 <= clock < 0.1
    return valves, time.monotonic_ns() - round(clock * 1e9)


def _collect_skin(skin: SkinLink, seconds: float) -> list[SkinFrame]:
    frames: list[SkinFrame] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frames += skin.read()
        time.sleep(0.01)
    return frames


def _rel(frames: list[SkinFrame], t0_ns: int) -> np.ndarray:
    return (np.array([f.host_time_ns for f in frames]) - t0_ns) * 1e-9


def test_skin_drop_and_slow_board_as_the_skin_host_sees_them() -> None:
    for em in _emulator("skin-drop=0.5@0.3:0.5", "skin-drop@1.0:0.3", "slow-board=20@1.5:0.5"):
        with SkinLink(em.skin_pty.path) as skin:
            skin.identify(timeout_s=2.0)
            valves, t0 = _connect_valves(em)
            with valves:
                frames = _collect_skin(skin, 2.3)
        t = _rel(frames, t0)
        seq = np.array([f.seq for f in frames])
        dev = np.array([f.device_time_us for f in frames])
        gaps = np.diff(seq) % 65536
        # before and between the faults: every line, 4 ms apart
        for lo, hi in ((0.05, 0.28), (0.85, 0.98), (1.35, 1.48), (2.05, 2.25)):
            inside = (t[1:] > lo) & (t[1:] < hi)
            assert inside.sum() > 20 and np.all(gaps[inside] == 1), (lo, hi)
        # half the lines dropped: every other sequence number arrives
        half = (t[1:] > 0.35) & (t[1:] < 0.75)
        assert np.all(gaps[half] == 2) and half.sum() == pytest.approx(0.4 * 125, rel=0.15)
        # all dropped: nothing arrives for 0.3 s, then the sequence jumps by 75 (0.3 s × 250 Hz)
        assert not np.any((t > 1.02) & (t < 1.28))
        assert gaps.max() == pytest.approx(75, abs=3)
        # slow board: 50 ms between samples on the board's clock, no sequence gaps
        slow = (t[1:] > 1.6) & (t[1:] < 1.95)
        assert np.all(gaps[slow] == 1) and slow.sum() >= 5
        np.testing.assert_allclose(np.diff(dev)[slow], 50_000, rtol=0.01)
        assert em.stats.skin_lines_dropped == pytest.approx(0.5 * 125 + 75, abs=4)


def test_freeze_stops_everything_then_delivers_what_queued() -> None:
    for em in _emulator("freeze@0.5:0.4"):
        with SkinLink(em.skin_pty.path) as skin:
            skin.identify(timeout_s=2.0)
            valves, t0 = _connect_valves(em)
            with valves:
                frames = _collect_skin(skin, 1.3)
        t = _rel(frames, t0)
        assert np.all(np.diff([f.seq for f in frames]) % 65536 == 1)  # nothing lost
        dev = np.array([f.device_time_us for f in frames]) * 1e-6
        assert np.diff(dev).max() < 0.01  # samples kept their times: the board was not frozen
        # the line fell silent for the freeze (0.5 → 0.9 s) …
        gap = int(np.argmax(np.diff(t)))
        assert 0.45 < t[gap] < 0.6 and t[gap + 1] - t[gap] > 0.3
        # … then the ~100 samples taken meanwhile arrived at once
        burst = (t > t[gap + 1] - 1e-9) & (t < t[gap + 1] + 0.1)
        assert burst.sum() >= 0.35 * 250


def test_vanished_ports_error_on_the_host_and_the_board_vents() -> None:
    for em in _emulator("skin-vanish@0.3"):
        with SkinLink(em.skin_pty.path) as skin:
            skin.identify(timeout_s=2.0)
            valves, _ = _connect_valves(em)
            with valves, pytest.raises(DeviceLost) as info:
                _collect_skin(skin, 2.0)
        assert em.skin_pty.path in str(info.value)
    for em in _emulator("valve-vanish@0.3"):
        valves, _ = _connect_valves(em)
        with pytest.raises(DeviceLost) as info:
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                valves.set_duty((0.6, 0.0))
                time.sleep(0.012)
        assert em.valve_pty.path in str(info.value)
        valves.close()
        time.sleep(0.3)
        assert em.valve_board.duty == (0.0, 0.0)  # its watchdog vented: nobody feeds it


def _collect_mocap(client: NatNetClient, seconds: float) -> list[MocapFrame]:
    frames: list[MocapFrame] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frames += client.read()
        time.sleep(0.01)
    return frames


def test_mocap_faults_count_from_the_host_connection() -> None:
    for em in _emulator("mocap-stop@0.2:0.5", "mocap-nan@1.0:0.3"):
        cfg = em.rig_config().mocap
        client_cfg = NatNetClientConfig(
            server_address="127.0.0.1",
            local_address="127.0.0.1",
            multicast=False,
            command_port=cfg.command_port,
            silence_timeout_s=5.0,
        )
        with NatNetClient(client_cfg) as client:
            before = _collect_mocap(client, 0.5)  # no host on the boards yet: no fault
            assert em.fault_clock_s() is None and len(before) >= 0.4 * 120
            valves, t0 = _connect_valves(em)
            with valves:
                frames = _collect_mocap(client, 1.6)
        t = (np.array([f.host_time_ns for f in frames]) - t0) * 1e-9
        assert t[0] < 0.05 and not np.any((t > 0.21) & (t < 0.69))  # stopped for 0.5 s
        assert np.sum((t > 0.72) & (t < 0.98)) >= 0.2 * 120  # then streams again
        base_id, tip_id = em.cfg.twin.mocap.base_id, em.cfg.twin.mocap.tip_id
        for f, at in zip(frames, t, strict=True):
            bodies = {b.id: b for b in f.bodies}
            base, tip = bodies[base_id], bodies[tip_id]
            assert all(math.isfinite(v) for v in (*tip.position_m, *tip.orientation))
            if 1.02 < at < 1.28:  # NaN pose (or flagged untracked by the decoder)
                assert not base.valid or all(
                    math.isnan(v) for v in (*base.position_m, *base.orientation)
                )
            elif at < 0.98 or at > 1.32:
                assert base.valid and all(math.isfinite(v) for v in base.position_m)
        assert np.sum((t > 1.02) & (t < 1.28)) >= 0.2 * 120


def test_cli_refuses_a_bad_fault_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        [str(SKINLEARN), "rig", "emulate", "--fault", "mocap-stop@soon", "--command-port", "0",
         "--write-rig", str(tmp_path / "rig.toml"), "--duration", "1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.strip() == (
        "error: --fault 'mocap-stop@soon': time 'soon' is not a number of seconds "
        "(form: KIND[=VALUE]@T[:DURATION])"
    ), proc.stderr
    assert not (tmp_path / "rig.toml").exists()

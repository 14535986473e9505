"""The firmware, built with arduino-mk and run in simavr, speaks the host's protocol.

simavr prints the sketch's UART0 output on stderr, one line per '\\n', wrapped in ANSI colour
codes, with non-printable bytes (the '\\n' itself included) shown as '.'; analogRead returns 0
there. Each test builds into its own directory, so parallel workers do not collide.
"""

from __future__ import annotations

import itertools
import re
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from skinlearn.rig.serial.boards import CombinedBoardModel, SkinBoardModel, ValveBoardModel
from skinlearn.rig.serial.protocol import LineDecoder, Message, SkinData

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
ARDUINO_MK = Path("/usr/share/arduino/Arduino.mk")

_missing = [
    name
    for name, present in [
        ("make", shutil.which("make")),
        ("avr-gcc", shutil.which("avr-gcc")),
        ("simavr", shutil.which("simavr")),
        (str(ARDUINO_MK), ARDUINO_MK.exists()),
    ]
    if not present
]
pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(
        bool(_missing),
        reason=f"needs the AVR toolchain and simavr, missing: {', '.join(_missing)} "
        "(apt-get install gcc-avr avr-libc arduino-core-avr arduino-mk simavr)",
    ),
]

ANSI = re.compile(rb"\x1b\[[0-9;]*m")


def build(board: str, objdir: Path, *options: str) -> Path:
    """``make -C firmware/<board>`` into ``objdir``; returns the ELF."""
    result = subprocess.run(
        ["make", "-C", str(FIRMWARE / board), f"OBJDIR={objdir}", *options],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    elf = objdir / f"{board}.elf"
    assert elf.is_file()
    return elf


def run_simavr(elf: Path, mcu: str, lines: int, timeout_s: float = 60.0) -> list[bytes]:
    """Run ``elf`` until its UART sent ``lines`` lines (killed after ``timeout_s`` anyway).

    Returns the lines as sent on the wire: ANSI codes stripped, simavr's '.' for the '\\n'
    turned back into '\\n'.
    """
    proc = subprocess.Popen(
        ["simavr", "-m", mcu, "-f", "16000000", str(elf)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    assert proc.stderr is not None
    killer = threading.Timer(timeout_s, proc.kill)
    killer.start()
    out: list[bytes] = []
    try:
        for raw in proc.stderr:
            text = ANSI.sub(b"", raw).rstrip(b"\r\n")
            if text.endswith(b"."):
                out.append(text[:-1] + b"\n")
            if len(out) >= lines:
                break
    finally:
        killer.cancel()
        proc.kill()
        proc.wait()
    assert len(out) >= lines, f"simavr printed {len(out)} lines, wanted {lines}"
    return out


def decode(lines: list[bytes]) -> list[Message]:
    decoder = LineDecoder()
    msgs = decoder.feed(b"".join(lines))
    assert decoder.stats.messages == len(lines)
    assert decoder.stats.errors == 0 and decoder.stats.garbage_bytes == 0
    return msgs


def check_stream(frames: list[Message], channels: int, period_us: int) -> None:
    """Frames count up by one and follow the rate's schedule; ADC values are 0 in simavr."""
    assert all(isinstance(f, SkinData) for f in frames)
    skin = [f for f in frames if isinstance(f, SkinData)]
    assert [f.seq for f in skin] == list(range(len(skin)))
    assert all(f.adc == (0,) * channels for f in skin)
    steps = [b.device_time_us - a.device_time_us for a, b in itertools.pairwise(skin)]
    # The first frame goes out as soon as setup() is done; from then on frame k is due at
    # k periods after the schedule's start, sent within micros()'s 4 µs steps and loop latency.
    assert 0 < steps[0] <= period_us
    assert all(abs(s - period_us) <= 100 for s in steps[1:]), steps
    mean = (skin[-1].device_time_us - skin[1].device_time_us) / (len(skin) - 2)
    assert mean == pytest.approx(period_us, abs=5)


def test_skin_firmware_streams_in_simavr(tmp_path: Path) -> None:
    elf = build("skin_board", tmp_path / "build-uno")
    lines = run_simavr(elf, "atmega328p", lines=301)
    assert lines[0] == SkinBoardModel().boot(0)  # byte for byte what the model sends
    msgs = decode(lines)
    check_stream(msgs[1:], channels=2, period_us=4000)  # 250 Hz


def test_skin_firmware_build_options(tmp_path: Path) -> None:
    elf = build("skin_board", tmp_path / "build-uno", "SKIN_CHANNELS=3", "SKIN_RATE_HZ=100")
    lines = run_simavr(elf, "atmega328p", lines=61)
    assert lines[0] == SkinBoardModel(channels=3, rate_hz=100).boot(0)
    check_stream(decode(lines)[1:], channels=3, period_us=10_000)


def test_valve_firmware_boots_vented_in_simavr(tmp_path: Path) -> None:
    elf = build("valve_board", tmp_path / "build-mega")
    lines = run_simavr(elf, "atmega2560", lines=1)
    assert lines == [ValveBoardModel().boot(0)]


@pytest.mark.parametrize("count", [1, 4, 6])
def test_valve_firmware_drives_the_compartments_of_its_build(tmp_path: Path, count: int) -> None:
    """VALVE_COUNT=4 (two segments) and 6 (three; Timer3's compare units too) build and boot
    naming their count, byte for byte as the model of that board; 1 builds without valve 1's
    compare interrupt."""
    elf = build("valve_board", tmp_path / "build-mega", f"VALVE_COUNT={count}")
    lines = run_simavr(elf, "atmega2560", lines=1)
    assert lines == [ValveBoardModel(compartments=count).boot(0)]


def test_combined_firmware_in_simavr(tmp_path: Path) -> None:
    elf = build("valve_board", tmp_path / "build-mega-combined", "COMBINED=1")
    lines = run_simavr(elf, "atmega2560", lines=52)
    model = CombinedBoardModel(SkinBoardModel(), ValveBoardModel())
    assert b"".join(lines[:2]) == model.boot(0)
    check_stream(decode(lines)[2:], channels=2, period_us=4000)

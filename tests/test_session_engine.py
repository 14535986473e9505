"""The session engine through the installed command: signals, a full disk, the vent's log."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from skinlearn.frames import MocapFrame, RigidBody, SkinFrame
from skinlearn.record.inspect import read_session
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, SessionFault, record
from skinlearn.rig.base import DeviceLost
from skinlearn.rig.sim import SimRig

SKINLEARN = str(Path(sys.executable).with_name("skinlearn"))


def _start_record(out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [SKINLEARN, "record", "--duration", "600", "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_ticks(out: Path, proc: subprocess.Popen[str], timeout_s: float = 30.0) -> None:
    """Until the recorder has been ticking for a while (its file has grown past the header)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        if out.exists() and out.stat().st_size > 200_000:
            return
        time.sleep(0.1)
    raise AssertionError("the recorder never got going")


@pytest.mark.parametrize(
    ("signum", "code"),
    [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)],
)
def test_a_signal_vents_finishes_the_file_and_exits_non_zero(
    tmp_path: Path, signum: int, code: int
) -> None:
    out = tmp_path / "s.mcap"
    proc = _start_record(out)
    _wait_for_ticks(out, proc)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, (stdout, stderr)
    assert "Traceback" not in stderr
    name = signal.Signals(signum).name
    assert f"interrupted by {name}" in stdout + stderr
    with out.open("rb") as f:  # finished and indexed
        assert make_reader(f).get_summary() is not None
    src = read_session(out)
    summary = src.summary()
    assert summary["ended"] == "interrupted" and summary["signal"] == name
    assert summary["vent"] == "acknowledged"
    pwm = [m for _, _, m in src.decoded("/pwm")]
    assert pwm[-1] == {"tick": -1, "duty": [0.0, 0.0]}
    assert sum(1 for m in pwm if m["tick"] == -1) == 1
    assert len(pwm) == summary["ticks"] + 1
    events = [m for _, _, m in src.decoded("/events")]
    assert events[-1]["kind"] == "interrupted" and name in events[-1]["message"]


def test_out_on_a_full_device_is_one_line_and_exit_1() -> None:
    proc = subprocess.run(
        [SKINLEARN, "record", "--duration", "5", "--out", "/dev/full"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "During handling" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "/dev/full" in lines[0] and "No space left" in lines[0]
    assert Path("/dev/full").exists()  # never unlinked


@contextlib.contextmanager
def _small_tmpfs(path: Path, size: str) -> Iterator[Path]:
    path.mkdir()
    if (
        os.geteuid() != 0
        or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
        ).returncode
    ):
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_disk_full_during_a_recording_vents_and_says_so_in_one_line(tmp_path: Path) -> None:
    with _small_tmpfs(tmp_path / "small", "400k") as small:
        out = small / "full.mcap"
        proc = subprocess.run(
            [SKINLEARN, "record", "--duration", "120", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 1, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1, lines
        assert str(out) in lines[0] and "No space left" in lines[0] and "vented" in lines[0]
        src = read_session(out)  # what reached the disk is still readable
        assert len(src.decoded("/tick")) > 100


class _VentFails(SimRig):
    """The twin whose valve port vanishes after ``after_s``: commands and the vent fail."""

    def __init__(self, after_s: float) -> None:
        super().__init__()
        self.after_ns = round(after_s * 1e9)

    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        if self.now_ns() > self.after_ns:
            raise DeviceLost("/dev/ttyACM1", "serial port vanished")
        return super()._send_pwm(duty)

    def close(self) -> None:
        pass


def test_the_file_never_claims_a_vent_that_could_not_be_sent(tmp_path: Path) -> None:
    out = tmp_path / "v.mcap"
    with pytest.raises(SessionFault, match=r"/dev/ttyACM1: serial port vanished; vent failed"):
        record(_VentFails(2.0), generate(PatternConfig(duration_s=10.0, warmup=False)), out)
    src = read_session(out)
    assert src.complete
    summary = src.summary()
    assert summary["ended"] == "fault" and summary["vent"].startswith("failed")
    assert all(m["tick"] >= 0 for _, _, m in src.decoded("/pwm"))  # no vent logged
    events = [m for _, _, m in src.decoded("/events")]
    assert [e["kind"] for e in events].count("fault") == 1  # one fault event, not two
    assert events[-1]["device"] == "/dev/ttyACM1"


class _NanBodies(SimRig):
    """The twin whose mocap sends NaN and infinite poses for the tip between 1 and 2 s."""

    def _read_mocap(self) -> list[MocapFrame]:
        frames = super()._read_mocap()
        if not 1e9 < self.now_ns() < 2e9:
            return frames
        out = []
        for m in frames:
            bodies = tuple(
                RigidBody(
                    b.id,
                    (math.nan, 0.0, math.inf),
                    (0.0, 0.0, 0.0, math.nan),
                    False,
                    math.nan,
                    b.name,
                )
                if b.name == "tip"
                else b
                for b in m.bodies
            )
            out.append(MocapFrame(m.frame_number, math.nan, math.nan, bodies, m.host_time_ns))
        return out


def test_non_finite_mocap_numbers_are_stored_as_null_and_the_session_goes_on(
    tmp_path: Path,
) -> None:
    out = tmp_path / "n.mcap"
    stats = record(
        _NanBodies(), generate(PatternConfig(duration_s=4.0, warmup=False)), out, SessionConfig()
    )
    assert stats.ended == "completed" and stats.mocap_tracking_lost > 0
    src = read_session(out)
    bad = [m for _, _, m in src.decoded("/mocap") if m["timestamp_s"] is None]
    assert bad and all(
        b["position_m"][0] is None for m in bad for b in m["bodies"] if b["name"] == "tip"
    )
    curv = [m for _, _, m in src.decoded("/curvature")]
    assert sum(not c["valid"] for c in curv) == len(bad)


def test_a_signal_while_the_file_is_being_created_still_finishes_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM between opening the file and the first tick (here: while its header metadata
    is written) waits for the header, then ends the session: a finished file, no ticks."""
    from skinlearn.record.writer import SessionWriter

    write_metadata = SessionWriter.metadata

    def metadata_then_signal(self: SessionWriter, name: str, data: dict[str, object]) -> None:
        write_metadata(self, name, data)
        if name == "session":
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(SessionWriter, "metadata", metadata_then_signal)
    out = tmp_path / "s.mcap"
    st = record(SimRig(), generate(PatternConfig(duration_s=5.0, warmup=False)), out)
    assert st.ended == "interrupted" and st.signal == "SIGTERM" and st.ticks == 0
    src = read_session(out)
    assert src.complete and src.summary()["ended"] == "interrupted"
    assert src.summary()["vent"] == "acknowledged"


def test_a_signal_between_the_header_and_the_first_tick_still_finishes_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM after the file's header, while the engine freezes the heap for the ticks (on a
    busy machine that takes a while): the session ends interrupted with its file finished."""
    from skinlearn.record import session as engine

    freeze = engine.frozen_heap

    @contextlib.contextmanager
    def signal_then_freeze(between_ticks: bool = False) -> Iterator[None]:
        os.kill(os.getpid(), signal.SIGTERM)
        with freeze(between_ticks):
            yield

    monkeypatch.setattr(engine, "frozen_heap", signal_then_freeze)
    out = tmp_path / "s.mcap"
    st = record(SimRig(), generate(PatternConfig(duration_s=5.0, warmup=False)), out)
    assert st.ended == "interrupted" and st.signal == "SIGTERM" and st.ticks == 0
    src = read_session(out)
    assert src.complete and src.summary()["ended"] == "interrupted"


class _RebootingSkin(SimRig):
    """The twin whose skin board reboots at 1 s (seq and clock restart) and loses every 40th
    frame on the wire."""

    reboot: SkinFrame | None = None

    def _read_skin(self) -> list[SkinFrame]:
        out = []
        for f in super()._read_skin():
            if f.host_time_ns >= 1_000_000_000:
                r = self.reboot = self.reboot or f
                f = dataclasses.replace(
                    f, seq=f.seq - r.seq, device_time_us=f.device_time_us - r.device_time_us
                )
            if f.seq % 40 != 39:
                out.append(f)
        return out


def test_the_engine_reads_the_health_the_rig_reports() -> None:
    rig = _RebootingSkin()
    stats = record(rig, generate(PatternConfig(duration_s=2.0, warmup=False)), None)
    h = rig.health
    assert stats.ended == "completed"
    assert (stats.skin_frames, stats.skin_lost, stats.skin_resets) == (
        h.skin_frames,
        h.skin_lost,
        h.skin_resets,
    )
    assert h.skin_frames > 400 and h.skin_resets == 1
    assert h.skin_lost == pytest.approx(h.skin_frames / 39, abs=2)  # 1 in 40, not 65535
    assert stats.mocap_frames == h.mocap_frames > 100 and h.mocap_gaps == 0

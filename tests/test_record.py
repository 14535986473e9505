"""Recording sessions: counts, independent readers, Ctrl-C, kill -9, device faults."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader
from typer.testing import CliRunner

from skinlearn.cli import app, main
from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.record.inspect import read_session, repair
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, SessionFault, record
from skinlearn.rig.base import DeviceLost, Rig, RigError
from skinlearn.rig.sim import SimRig

JS = Path(__file__).parent / "js"


@pytest.fixture(scope="module")
def uni_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("rec") / "uni.mcap"
    schedule = generate(PatternConfig(kind="uni", duration_s=110.0, seed=1))  # 150 s in all
    stats = record(SimRig(), schedule, path, SessionConfig(rate_hz=85.0))
    return path, stats


def test_paper_uni_session_counts(uni_session) -> None:
    path, stats = uni_session
    assert abs(stats.ticks - 12750) <= 1
    assert stats.skin_lost == 0 and stats.skin_resets == 0 and stats.late_ticks == 0
    assert stats.skin_frames == pytest.approx(150 * 250, abs=3)
    assert stats.mocap_frames == pytest.approx(150 * 120, abs=3)
    src = read_session(path)
    assert src.complete
    counts = {s.topic: s.count for s in src.channel_stats().values()}
    assert counts["/tick"] == stats.ticks and counts["/skin"] == stats.skin_frames
    assert counts["/pwm"] == stats.ticks + 1  # plus the vent at the end
    summary = src.summary()
    assert summary["ticks"] == stats.ticks and summary["ended"] == "completed"
    kinds = [e["kind"] for _, _, e in src.decoded("/events")]
    assert kinds == ["start", "warmup_start", "warmup_end", "stop"]


def test_python_non_seeking_reader_opens_it(uni_session) -> None:
    path, stats = uni_session
    with path.open("rb") as f:
        n = sum(1 for _ in NonSeekingReader(f).iter_messages(log_time_order=False))
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and n == summary.statistics.message_count == stats.messages


def test_npm_mcap_core_opens_it(uni_session) -> None:
    if shutil.which("node") is None or not (JS / "node_modules" / "@mcap" / "core").exists():
        pytest.skip("node or tests/js/node_modules missing (make test installs them with npm)")
    path, stats = uni_session
    out = subprocess.run(
        ["node", str(JS / "read_mcap.mjs"), str(path)], capture_output=True, text=True, check=True
    )
    seen = json.loads(out.stdout)
    assert seen["indexed"]["topics"]["/skin"] == stats.skin_frames
    assert seen["indexed"]["topics"]["/tick"] == stats.ticks
    assert seen["indexed"]["schemas"]["/mocap/tip"] == "foxglove.PoseInFrame"
    assert seen["indexed"]["metadata"] == ["session", "summary"]
    assert seen["streamed"] == {"messages": stats.messages, "done": True}
    first = read_session(path).decoded("/skin")[0][2]
    assert seen["indexed"]["firstSkin"] == first


class FaultyRig(Rig):
    """Wraps the twin; after ``fail_after_s`` the skin port vanishes or the mocap goes quiet."""

    def __init__(self, fail_after_s: float, mode: str) -> None:
        self.inner = SimRig()
        self.info = self.inner.info
        self.fail_after_ns = round(fail_after_s * 1e9)
        self.mode = mode
        self.vented_at: int | None = None

    def connect(self) -> None:
        self.inner.connect()

    def close(self) -> None:
        self.vented_at = self.inner.now_ns()
        self.inner.close()

    def now_ns(self) -> int:
        return self.inner.now_ns()

    def wait_until(self, t_ns: int) -> None:
        self.inner.wait_until(t_ns)

    realtime = False

    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        return self.inner.set_pwm(duty)

    def _read_skin(self) -> list[SkinFrame]:
        if self.mode == "port" and self.now_ns() > self.fail_after_ns:
            raise DeviceLost("/dev/ttyACM0", "serial port vanished")
        frames = self.inner.read_skin()
        if self.mode == "drop":  # lose every 50th frame on the wire
            frames = [f for f in frames if f.seq % 50 != 0]
        return frames

    def _read_mocap(self) -> list[MocapFrame]:
        frames = self.inner.read_mocap()
        return [] if self.mode == "mocap" and self.now_ns() > self.fail_after_ns else frames


@pytest.mark.parametrize(("mode", "device"), [("port", "/dev/ttyACM0"), ("mocap", "mocap")])
def test_device_fault_finishes_the_file(tmp_path: Path, mode: str, device: str) -> None:
    path = tmp_path / "fault.mcap"
    rig = FaultyRig(5.0, mode)
    schedule = generate(PatternConfig(duration_s=20.0, warmup=False))
    with pytest.raises(SessionFault) as info:
        record(rig, schedule, path, SessionConfig(rate_hz=85.0))
    assert info.value.device == device and device in str(info.value)
    # the device is named once: "/dev/ttyACM0: serial port vanished (recording stopped; …)"
    message = str(info.value)
    assert message.startswith(f"{device}: ") and message.count(f"{device}:") == 1
    assert not message.removeprefix(f"{device}: ").startswith(device)
    assert rig.vented_at is not None and rig.inner.duty == (0.0, 0.0)
    with path.open("rb") as f:  # finished and indexed
        assert make_reader(f).get_summary() is not None
    src = read_session(path)
    ticks = src.decoded("/tick")
    assert 5.0 <= (ticks[-1][1] - ticks[0][1]) * 1e-9 <= 5.6  # everything up to the fault
    assert src.decoded("/events")[-1][2]["kind"] == "fault"
    assert src.decoded("/events")[-1][2]["device"] == device
    assert src.decoded("/pwm")[-1][2]["duty"] == [0.0, 0.0]
    assert src.summary()["ended"] == "fault"


def _run_cli(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "skinlearn", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_ticks(path: Path, seconds: float, timeout: float = 30.0) -> None:
    """Wait until the file holds about ``seconds`` of flushed ticks."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.stat().st_size > 0:
            try:
                ticks = read_session(path).decoded("/tick")
                if ticks and (ticks[-1][1] - ticks[0][1]) * 1e-9 >= seconds:
                    return
            except ValueError:
                pass
        time.sleep(0.1)
    raise AssertionError(f"{path} never reached {seconds} s of ticks")


@pytest.fixture
def realtime_rig(tmp_path: Path) -> Path:
    toml = tmp_path / "rig.toml"
    toml.write_text('kind = "sim"\nrealtime = true\n')
    return toml


def test_ctrl_c_ends_cleanly_with_a_valid_file(tmp_path: Path, realtime_rig: Path) -> None:
    out = tmp_path / "c.mcap"
    proc = _run_cli(
        [
            "record",
            "--rig",
            str(realtime_rig),
            "--out",
            str(out),
            "--no-warmup",
            "--duration",
            "60",
        ],
        tmp_path,
    )
    _wait_for_ticks(out, 1.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr  # vented and finished, but not completed
    assert "interrupted" in stdout
    with out.open("rb") as f:
        assert make_reader(f).get_summary() is not None
    src = read_session(out)
    assert src.complete and src.summary()["ended"] == "interrupted"
    assert src.decoded("/pwm")[-1][2]["duty"] == [0.0, 0.0]


def test_kill_9_leaves_a_recoverable_file(tmp_path: Path, realtime_rig: Path) -> None:
    out = tmp_path / "k.mcap"
    proc = _run_cli(
        [
            "record",
            "--rig",
            str(realtime_rig),
            "--out",
            str(out),
            "--no-warmup",
            "--duration",
            "60",
        ],
        tmp_path,
    )
    _wait_for_ticks(out, 0.2)
    t_start = time.monotonic()
    time.sleep(3.0)  # record for ~3 s of real time, then kill without warning
    os.kill(proc.pid, signal.SIGKILL)
    killed_after = time.monotonic() - t_start + 0.2
    proc.communicate(timeout=10)
    src = read_session(out)
    assert not src.complete
    ticks = src.decoded("/tick")
    kept = (ticks[-1][1] - ticks[0][1]) * 1e-9
    assert kept >= killed_after - 1.0  # the writer flushes every 0.5 s
    fixed = tmp_path / "fixed.mcap"
    repair(out, fixed)
    with fixed.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == src.message_count
    # the CLI says what happened
    res = subprocess.run(
        [sys.executable, "-m", "skinlearn", "inspect", str(out)], capture_output=True, text=True
    )
    assert res.returncode == 0 and "TRUNCATED" in res.stdout


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"", "empty file"), (b"PK\x03\x04 not a session", "not an MCAP file")],
)
def test_inspect_bad_files(tmp_path: Path, content: bytes, message: str) -> None:
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    res = subprocess.run(
        [sys.executable, "-m", "skinlearn", "inspect", str(p)], capture_output=True, text=True
    )
    assert res.returncode == 1 and message in res.stderr and "Traceback" not in res.stderr


def test_lost_skin_frames_are_counted(tmp_path: Path) -> None:
    rig = FaultyRig(0.0, "drop")
    stats = record(
        rig,
        generate(PatternConfig(duration_s=10.0, warmup=False)),
        tmp_path / "d.mcap",
        SessionConfig(rate_hz=85.0),
    )
    sent = 10 * 250
    assert stats.skin_lost + stats.skin_frames == pytest.approx(sent, abs=3)
    assert stats.skin_lost == pytest.approx(sent / 50, abs=1)


class UnpluggedRig(SimRig):
    """A rig whose port is missing: connecting fails before the first tick."""

    def connect(self) -> None:
        raise RigError("/dev/ttyACM9", "cannot open serial port: no such device")


def test_a_rig_that_cannot_connect_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "raw" / "never.mcap"
    with pytest.raises(RigError) as info:
        record(UnpluggedRig(), generate(PatternConfig(duration_s=5.0)), path)
    assert not isinstance(info.value, SessionFault)  # nothing was recorded, nothing kept
    assert str(info.value) == "/dev/ttyACM9: cannot open serial port: no such device"
    assert not path.exists()


def _main(monkeypatch: pytest.MonkeyPatch, args: list[str]) -> int:
    monkeypatch.setattr(sys, "argv", ["skinlearn", *args])
    with pytest.raises(SystemExit) as info:
        main()
    return int(info.value.code or 0)


def test_cli_missing_port_one_line_error_and_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(tmp_path / "ttyACM9")  # surely absent
    out = tmp_path / "raw" / "x.mcap"
    code = _main(monkeypatch, ["record", "--skin-port", missing, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith(f"error: {missing}: cannot open serial port"), err
    assert f"{missing}: {missing}:" not in err
    assert not out.exists() and not out.parent.exists()  # no 0-tick file for `dataset build`


def _twin_record(tmp_path: Path, name: str, *args: str) -> tuple[dict, np.ndarray]:
    out = tmp_path / f"{name}.mcap"
    base = ["record", "--pattern", "steps", "--no-warmup", "--duration", "1", "--out", str(out)]
    res = CliRunner().invoke(app, [*base, *args])
    assert res.exit_code == 0, res.output
    src = read_session(out)
    adc = np.array([m["adc"] for _, _, m in src.decoded("/skin")])
    return src.session_metadata(), adc


def test_twin_seed_of_the_rig_toml_applies_unless_seed_is_given(tmp_path: Path) -> None:
    toml = tmp_path / "twin7.toml"
    toml.write_text('kind = "sim"\n\n[twin]\nseed = 7\n')
    meta_toml, adc_toml = _twin_record(tmp_path, "toml", "--rig", str(toml))
    assert meta_toml["twin_seed"] == 7 and meta_toml["seed"] == 0  # the pattern's default
    _, adc_seed7 = _twin_record(tmp_path, "seed7", "--seed", "7")
    meta_sim, adc_sim = _twin_record(tmp_path, "sim")
    assert meta_sim["twin_seed"] == 0
    assert np.array_equal(adc_toml, adc_seed7)  # the TOML's seed 7 drove the twin
    assert not np.array_equal(adc_toml, adc_sim)
    meta_over, adc_over = _twin_record(tmp_path, "over", "--rig", str(toml), "--seed", "3")
    assert meta_over["twin_seed"] == 3 and meta_over["seed"] == 3
    assert not np.array_equal(adc_over, adc_toml)
    attached = read_session(tmp_path / "over.mcap").attachments
    assert "seed = 3" in next(a for a in attached if a.name == "rig.toml").data.decode()


def test_steps_levels_option(tmp_path: Path) -> None:
    out = tmp_path / "steps.mcap"
    res = CliRunner().invoke(
        app,
        [
            *("record", "--pattern", "steps", "--levels", "3", "--hold-max", "0.2"),
            *("--duration", "1.2", "--no-warmup", "--out", str(out)),
        ],
    )
    assert res.exit_code == 0, res.output
    src = read_session(out)
    duties = {round(m["duty"][0], 6) for _, _, m in src.decoded("/pwm")}
    assert duties == {0.0, 0.5, 1.0}
    assert src.session_metadata()["pattern"]["levels"] == 3
    res = CliRunner().invoke(app, ["record", "--pattern", "steps", "--levels", "0"])
    assert res.exit_code == 2 and "--levels" in res.output

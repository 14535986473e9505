"""The installed ``skinlearn`` command as a user meets it: exit codes, one-line errors for bad
numbers and output paths, ``--json`` on stdout, and Ctrl-C."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from skinlearn.record.inspect import read_session

SKINLEARN = str(Path(sys.executable).with_name("skinlearn"))


def skinlearn(
    *args: str, cwd: Path | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [SKINLEARN, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout, env=env
    )


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def one_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


# -- exit codes --------------------------------------------------------------------------------


def test_doctor_with_failing_checks_exits_1(tmp_path: Path) -> None:
    res = skinlearn("doctor", "--skin-port", "/nope", "--valve-port", "/nope2", cwd=tmp_path)
    assert "3 check(s) failed" in res.stdout
    assert res.returncode == 1


def test_mocap_listen_without_a_server_exits_1_naming_it(tmp_path: Path) -> None:
    port = free_udp_port()
    res = skinlearn(
        "mocap", "listen", "--natnet-server", "127.0.0.1", "--command-port", str(port),
        "--duration", "1", "--timeout", "0.5", cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 1
    assert f"127.0.0.1:{port}" in one_line(res.stderr)


def test_usage_error_exits_2_and_known_library_error_exits_1(tmp_path: Path) -> None:
    res = skinlearn("record", "--rate", "0", cwd=tmp_path)
    assert res.returncode == 2
    assert "'--rate'" in one_line(res.stderr) and "0.0 is outside [1, 1000] Hz" in res.stderr
    bad = tmp_path / "twin.toml"
    bad.write_text("[segment]\nmas_kg = 1\n")
    res = skinlearn("sim", "run", "--config", str(bad), cwd=tmp_path)
    assert res.returncode == 1
    assert "unknown key 'mas_kg'" in one_line(res.stderr)


def test_ctrl_c_during_a_recording_exits_130_with_the_file_finished(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text('kind = "sim"\nrealtime = true\n')  # the twin paced against the wall clock
    out = tmp_path / "s.mcap"
    env = {**os.environ, "COLUMNS": "200"}
    proc = subprocess.Popen(
        [SKINLEARN, "record", "--rig", str(rig), "--duration", "60", "--no-warmup",
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("recording")
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    src = read_session(out)
    assert src.complete and src.summary()["ended"] == "interrupted"


def test_sigterm_during_the_demo_ends_the_demo_not_only_its_session(tmp_path: Path) -> None:
    """A signal during the demo stops the whole demo (143), also inside one of its recordings
    (whose file is then finished); the demo does not go on to the next session."""
    proc = subprocess.Popen(
        [SKINLEARN, "demo", "--quick", "--out", str(tmp_path / "demo")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        while "record uni-s1" not in proc.stdout.readline():
            assert proc.poll() is None
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "demo stopped by SIGTERM" in err and "Traceback" not in err
    assert "record uni-s2" not in out
    first = tmp_path / "demo" / "raw" / "uni-s1.mcap"
    if first.exists():  # else the signal came before the session began
        src = read_session(first)
        assert src.complete and src.summary()["ended"] == "interrupted"


# -- numbers -----------------------------------------------------------------------------------

BAD_NUMBERS = [
    (["record", "--duration", "inf"], "'--duration'", "inf"),
    (["record", "--duration", "nan"], "'--duration'", "nan"),
    (["record", "--duration", "1e9"], "'--duration'", "1000000000.0"),
    (["record", "--rate", "0"], "'--rate'", "0.0"),
    (["record", "--seed", "-1"], "'--seed'", "-1"),
    (["record", "--hold-min", "0"], "'--hold-min'", "0.0"),
    (["record", "--levels", "100000"], "'--levels'", "100000"),
    (["run", "nowhere", "--duration", "1e9"], "'--duration'", "1000000000.0"),
    (["run", "nowhere", "--duration", "-1"], "'--duration'", "-1.0"),
    (["run", "nowhere", "--rt-priority", "100"], "'--rt-priority'", "100"),
    (["calibrate-pwm", "--rate", "inf"], "'--rate'", "inf"),
    (["calibrate-pwm", "--settle-s", "nan"], "'--settle-s'", "nan"),
    (["calibrate-pwm", "--levels", "3"], "'--levels'", "3"),
    (["sim", "run", "--duration", "1e6"], "'--duration'", "1000000.0"),
    (["sim", "run", "--rate", "0"], "'--rate'", "0.0"),
    (["demo", "--run-seconds", "nan"], "'--run-seconds'", "nan"),
    (["mocap", "listen", "--command-port", "70000"], "'--command-port'", "70000"),
    (["mocap", "listen", "--timeout", "inf"], "'--timeout'", "inf"),
    (["mocap", "listen", "--refresh", "0"], "'--refresh'", "0.0"),
    (["mocap", "replay", "x.pcap", "--rate-scale", "0"], "'--rate-scale'", "0.0"),
    (["mocap", "replay", "x.pcap", "--natnet-version", "abc"], "'--natnet-version'", "abc"),
    (["rig", "emulate", "--command-port", "70000"], "'--command-port'", "70000"),
    (["rig", "emulate", "--natnet-version", "abc"], "'--natnet-version'", "abc"),
    (["rig", "emulate", "--duration", "inf"], "'--duration'", "inf"),
    (["dataset", "build", "x.mcap", "--out", "d", "--max-gap-s", "nan"], "'--max-gap-s'", "nan"),
    (["dataset", "import", "x.csv", "--map", "a=b", "--rate", "0", "--out", "d"], "'--rate'",
     "0.0"),
]  # fmt: skip


@pytest.mark.parametrize(("args", "flag", "value"), BAD_NUMBERS)
def test_a_bad_number_is_one_line_naming_flag_and_value_exit_2(
    args: list[str], flag: str, value: str, tmp_path: Path
) -> None:
    res = skinlearn(*args, cwd=tmp_path, timeout=60)
    assert res.returncode == 2, res.stderr
    line = one_line(res.stderr)
    assert flag in line and value in line, line
    assert list(tmp_path.iterdir()) == []  # nothing was written


# -- output paths ------------------------------------------------------------------------------


def test_out_is_refused_when_a_folder_or_an_existing_file(tmp_path: Path) -> None:
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"keep me")
    for cmd in (["record"], ["run", "nowhere"], ["calibrate-pwm"]):
        res = skinlearn(*cmd, "--out", str(existing), cwd=tmp_path)
        assert res.returncode == 2, res.stderr
        assert "exists; pass --overwrite" in one_line(res.stderr)
        res = skinlearn(*cmd, "--out", str(tmp_path), cwd=tmp_path)
        assert res.returncode == 2 and "is a folder" in one_line(res.stderr)
    assert existing.read_bytes() == b"keep me"
    png = tmp_path / "t.png"
    png.write_bytes(b"old")
    base = ("sim", "run", "--duration", "0.5", "--no-warmup", "--out", str(png))
    assert skinlearn(*base, cwd=tmp_path).returncode == 2
    assert png.read_bytes() == b"old"
    res = skinlearn(*base, "--overwrite", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


# -- --json ------------------------------------------------------------------------------------


def test_doctor_json_is_the_only_thing_on_stdout(tmp_path: Path) -> None:
    res = skinlearn(
        "doctor", "--skin-port", "/nope", "--valve-port", "/nope2", "--json", cwd=tmp_path
    )
    assert res.returncode == 1
    doc = json.loads(res.stdout)
    assert doc["ready"] is False
    status = {c["name"]: c["status"] for c in doc["checks"]}
    assert status["skin port"] == status["valve port"] == "fail"
    assert "3 check(s) failed" in res.stderr


@pytest.mark.slow
def test_run_json_on_the_twin(tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_control_fixtures import make_bundle

    bundle = make_bundle(tmp_path / "b")
    out = tmp_path / "r.mcap"
    res = skinlearn(
        "run", str(bundle), "--trajectory", "uni-high", "--duration", "2", "--no-warmup",
        "--no-plot", "--out", str(out), "--json", cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["ended"] == "completed" and doc["ticks"] == 170 and doc["rate_hz"] == 85
    table = re.search(r"tracking RMSE \(mocap\)\s*│\s*([\d.]+)°", res.stderr)
    assert table is not None, res.stderr  # the table went to stderr, with the same figure
    assert doc["rmse_tracking_mocap_deg"] == pytest.approx(float(table[1]), abs=0.005)
    assert doc["rmse_tracking_truth_deg"] > 0 and doc["path"] == str(out)

"""The command line: help, version, the twin commands, and error reporting."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from skinlearn import __version__
from skinlearn.cli import app

runner = CliRunner()


def test_help_lists_only_commands_that_exist() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "sim" in result.output


def test_python_dash_m_and_version() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "skinlearn", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"skinlearn {__version__}"


def test_sim_run_writes_png(tmp_path: Path) -> None:
    out = tmp_path / "s.png"
    result = runner.invoke(
        app, ["sim", "run", "--duration", "3", "--no-warmup", "--pattern", "uni", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # ticks at 0 … 254/85 s: the frames of 2.99 s at 250 Hz
    frames = re.search(r"skin frames\s*│\s*(\d+)\s*│", result.output)
    assert frames is not None and 740 <= int(frames.group(1)) <= 750


def test_sim_config_round_trips_through_run(tmp_path: Path) -> None:
    cfg = tmp_path / "twin.toml"
    assert runner.invoke(app, ["sim", "config", "--out", str(cfg)]).exit_code == 0
    text = cfg.read_text().replace("rate_hz = 250.0", "rate_hz = 100.0", 1)
    cfg.write_text(text)
    result = runner.invoke(
        app,
        [
            "sim",
            "run",
            "--duration",
            "2",
            "--no-warmup",
            "--config",
            str(cfg),
            "--out",
            str(tmp_path / "x.png"),
        ],
    )
    assert result.exit_code == 0, result.output
    frames = re.search(r"skin frames\s*│\s*(\d+)\s*│", result.output)  # 2 s at 100 Hz
    assert frames is not None and 195 <= int(frames.group(1)) <= 200


def test_bad_config_is_one_line_error(tmp_path: Path) -> None:
    cfg = tmp_path / "twin.toml"
    cfg.write_text("[segment]\nmas_kg = 1\n")
    out = subprocess.run(
        [sys.executable, "-m", "skinlearn", "sim", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1
    assert "unknown key 'mas_kg'" in out.stderr and "Traceback" not in out.stderr


def test_a_hardware_flag_overrides_only_its_own_key(tmp_path: Path) -> None:
    from skinlearn.cli.common import rig_config_from_options

    two_boards = tmp_path / "rig.toml"
    two_boards.write_text(
        'kind = "hardware"\n[skin]\nport = "/dev/ttyUSB0"\n[valves]\nport = "/dev/ttyUSB1"\n'
    )
    cfg = rig_config_from_options(str(two_boards), "/dev/ttyACM3", None, None)
    assert (cfg.skin.port, cfg.valves.port) == ("/dev/ttyACM3", "/dev/ttyUSB1")
    cfg = rig_config_from_options(str(two_boards), None, "/dev/ttyACM4", None)
    assert (cfg.skin.port, cfg.valves.port) == ("/dev/ttyUSB0", "/dev/ttyACM4")
    cfg = rig_config_from_options(str(two_boards), None, None, "10.0.0.2")
    assert (cfg.skin.port, cfg.valves.port, cfg.mocap.server) == (
        "/dev/ttyUSB0",
        "/dev/ttyUSB1",
        "10.0.0.2",
    )
    # nothing names a valve port: the skin port is one combined board
    cfg = rig_config_from_options("sim", "COM4", None, None)
    assert (cfg.kind, cfg.skin.port, cfg.valves.port) == ("hardware", "COM4", "COM4")
    skin_only = tmp_path / "skin_only.toml"
    skin_only.write_text('kind = "hardware"\n[skin]\nport = "/dev/ttyUSB0"\n')
    cfg = rig_config_from_options(str(skin_only), "COM4", None, None)
    assert (cfg.skin.port, cfg.valves.port) == ("COM4", "COM4")
    cfg = rig_config_from_options("sim", "COM4", "COM5", None)
    assert (cfg.skin.port, cfg.valves.port) == ("COM4", "COM5")
    # a combined board in the file moves as one
    combined = tmp_path / "combined.toml"
    combined.write_text('kind = "hardware"\n[skin]\nport = "COM3"\n[valves]\nport = "COM3"\n')
    cfg = rig_config_from_options(str(combined), "COM7", None, None)
    assert (cfg.skin.port, cfg.valves.port) == ("COM7", "COM7")


def test_demo_quick_help_is_truthful() -> None:
    result = runner.invoke(app, ["demo", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    assert "few minutes" not in result.output
    assert "about a minute" in result.output


def test_sim_run_keeps_the_config_seed_unless_seed_is_given(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import skinlearn.rig.sim as sim_rig

    seeds: list[int] = []
    real = sim_rig.SimRig

    def spy(cfg, *args, **kwargs):  # type: ignore[no-untyped-def]
        seeds.append(cfg.seed)
        return real(cfg, *args, **kwargs)

    monkeypatch.setattr(sim_rig, "SimRig", spy)
    cfg = tmp_path / "twin.toml"
    cfg.write_text("seed = 5\n")
    base = ["sim", "run", "--duration", "0.5", "--no-warmup", "--out", str(tmp_path / "x.png"),
            "--overwrite"]  # fmt: skip
    for extra in ([], ["--seed", "2"]):
        result = runner.invoke(app, [*base, "--config", str(cfg), *extra])
        assert result.exit_code == 0, result.output
    assert seeds == [5, 2]


def test_usage_errors_through_the_entry_point_exit_2_with_the_flag_named(tmp_path: Path) -> None:
    """The installed command (not CliRunner): a bad option value is a usage message, exit 2,
    naming the flags the user typed."""
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-m", "skinlearn", "record", "--hold-min", "2", "--hold-max", "1"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr
    assert "need 0 < --hold-min <= --hold-max" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "data").exists()

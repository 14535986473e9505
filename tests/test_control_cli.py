"""``skinlearn run``: a bundle on the twin, the final table, files, and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_control_fixtures import make_bundle
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.record.inspect import read_session

runner = CliRunner()


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_bundle(tmp_path_factory.mktemp("bundle") / "b")


def test_run_on_the_twin_writes_the_file_the_figures_and_the_table(
    bundle: Path, tmp_path: Path
) -> None:
    out = tmp_path / "r.mcap"
    result = runner.invoke(
        app,
        ["run", str(bundle), "--trajectory", "uni-high", "--duration", "2", "--no-warmup",
         "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "tracking RMSE (mocap)" in result.output and "4.09°" in result.output
    assert "estimation RMSE (mocap)" in result.output and "2.27°" in result.output
    assert "170 of 170 (0 warm-up) at 85 Hz" in result.output
    for name in ("r.mcap", "r-tracking.png", "r-error.png", "r-params.png"):
        assert (tmp_path / name).exists(), name
    src = read_session(out)
    meta = src.session_metadata()
    assert meta["trajectory_spec"] == "uni-high" and meta["paper_law"] is False
    assert meta["model_metadata"]["features"] == "pwm_a,skin_a"


def test_paper_flag_and_expression(bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.mcap"
    result = runner.invoke(
        app,
        ["run", str(bundle), "--trajectory", "0.2*sin(pi*t/2)", "--duration", "1",
         "--no-warmup", "--paper", "--no-plot", "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    cfg = read_session(out).session_metadata()["controller_config"]
    assert cfg["projection"] is False and cfg["sigma"] == 0.0
    assert not (tmp_path / "p-tracking.png").exists()


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skinlearn", "run", *args], capture_output=True, text=True
    )


def test_errors_are_one_line(bundle: Path, tmp_path: Path) -> None:
    bad = _cli(str(bundle), "--trajectory", "__import__('os').system('echo hi')", "--out",
               str(tmp_path / "x.mcap"))  # fmt: skip
    assert bad.returncode == 1
    assert "not allowed" in bad.stderr and "Traceback" not in bad.stderr
    assert "hi" not in bad.stdout
    empty = tmp_path / "empty"
    empty.mkdir()
    missing = _cli(str(empty))
    assert missing.returncode == 1
    assert "missing model.onnx, calibration.json, controller.toml" in missing.stderr
    assert "Traceback" not in missing.stderr
    far = _cli(str(bundle), "--trajectory", "100*deg", "--no-warmup")
    assert far.returncode == 1 and "beyond the curvature limit" in far.stderr

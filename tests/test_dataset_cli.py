"""``skinlearn dataset build | info | import`` through the command line."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.cli import main as cli_main
from skinlearn.data.table import read_dataset
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig

runner = CliRunner()


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two 4 s uni sessions at 85 Hz after a 2 s warm-up."""
    folder = tmp_path_factory.mktemp("raw")
    paths = []
    for seed in range(2):
        path = folder / f"run{seed}.mcap"
        schedule = generate(
            PatternConfig(kind="uni", duration_s=4.0, seed=seed, warmup_interval_s=0.25)
        )
        record(SimRig(TwinConfig(seed=seed)), schedule, path, SessionConfig(rate_hz=85.0))
        paths.append(path)
    return paths


def skinlearn(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skinlearn", *args], capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def main(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> Callable[..., tuple[int, str]]:
    """Run the entry point in-process: (exit code, stderr)."""

    def run(*args: str) -> tuple[int, str]:
        monkeypatch.setattr(sys, "argv", ["skinlearn", *args])
        capsys.readouterr()
        try:
            cli_main()
            code = 0
        except SystemExit as e:
            code = int(e.code or 0)
        return code, capsys.readouterr().err

    return run


def test_build_then_info_with_plot(sessions: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "data" / "uni"
    args = ["dataset", "build", *map(str, sessions), "--out", str(out), "--test", "run1"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    # ticks read, warm-up dropped, rows
    assert re.search(r"run0\s*│\s*510\s*│\s*170\s*│\s*340\s*│", result.output)
    assert "train 238 α 51 β 51" in result.output  # 340 → 238 / 51 / 51
    assert re.search(r"test\s*│\s*340\s*│", result.output)
    assert "features pwm_a [duty], skin_a [ADC counts] at 85 Hz" in result.output
    table, manifest = read_dataset(out)
    assert manifest.counts == {"train": 238, "alpha": 51, "beta": 51, "test": 340}
    assert manifest.name == "uni"

    png = tmp_path / "run0.png"
    result = runner.invoke(app, ["dataset", "info", str(out), "--plot", "--plot-out", str(png)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "680 ticks (8.0 s) at 85 Hz from 2 sessions" in result.output
    invalid = int((~table["valid"]).sum())
    assert f"invalid {invalid} ({100 * invalid / 680:.2f} %)" in result.output
    lo, hi = table["skin_a"].min(), table["skin_a"].max()
    assert re.search(
        rf"skin_a\s*│\s*sensor\s*│\s*{lo:.4g}\s*│\s*{hi:.4g}\s*│\s*ADC counts", result.output
    )


def test_build_refuses_to_overwrite_and_reports_one_line(
    sessions: list[Path], tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    assert (
        runner.invoke(app, ["dataset", "build", str(sessions[0]), "--out", str(out)]).exit_code == 0
    )
    proc = skinlearn("dataset", "build", str(sessions[0]), "--out", str(out))
    assert proc.returncode == 1
    assert "already there (use --overwrite" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_bad_inputs_are_one_line_errors(
    tmp_path: Path, main: Callable[..., tuple[int, str]]
) -> None:
    empty = tmp_path / "empty.mcap"
    empty.touch()
    code, err = main("dataset", "build", str(empty), "--out", str(tmp_path / "ds"))
    assert code == 1 and "empty.mcap: empty file" in err and len(err.strip().splitlines()) == 1
    notmcap = tmp_path / "x.mcap"
    notmcap.write_text("hello")
    code, err = main("dataset", "build", str(notmcap), "--out", str(tmp_path / "ds"))
    assert code == 1 and "x.mcap: not an MCAP file" in err
    code, err = main("dataset", "build", str(notmcap), "--out", "d", "--split", "70/20/20")
    assert code == 1 and "must sum to 1" in err
    code, err = main("dataset", "info", str(tmp_path))
    assert code == 1 and "ticks.parquet: missing" in err


def test_truncated_file_warns_on_the_command_line(
    tmp_path: Path, main: Callable[..., tuple[int, str]]
) -> None:
    # a chunk per tick (flush_interval_s=0), so the cut keeps ~80 % of the ticks whatever the
    # machine's load (chunks closed by wall time would make the layout load-dependent)
    full = tmp_path / "full.mcap"
    schedule = generate(PatternConfig(kind="uni", duration_s=4.0, seed=0, warmup_interval_s=0.25))
    record(
        SimRig(TwinConfig(seed=0)),
        schedule,
        full,
        SessionConfig(rate_hz=85.0, flush_interval_s=0.0),
    )
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    code, err = main("dataset", "build", str(cut), "--out", str(tmp_path / "ds"))
    assert code == 0, err
    assert "warning:" in err and "cut.mcap: not finished" in err
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["settings"]["sessions"]["cut"]["complete"] is False
    assert manifest["settings"]["warnings"]


def test_import_csv(tmp_path: Path, main: Callable[..., tuple[int, str]]) -> None:
    n = 100
    t = np.arange(n) / 60
    pd.DataFrame(
        {"Time": t, "PWM1": np.linspace(0, 255, n), "Strain1": 500 + np.arange(n), "Angle": t}
    ).to_csv(tmp_path / "lab.csv", index=False)
    out = tmp_path / "imported"
    result = runner.invoke(
        app,
        [
            "dataset", "import", str(tmp_path / "lab.csv"),
            "--map", "pwm_a=PWM1", "--map", "skin_a=Strain1,curvature_deg=Angle,t_s=Time",
            "--rate", "60", "--pwm-scale", "255", "--out", str(out),
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert re.search(r"train\s*│\s*70\s*│", result.output)
    table, manifest = read_dataset(out)
    assert table["pwm_a"].iloc[-1] == pytest.approx(1.0)
    assert table["curvature_rad"].iloc[-1] == pytest.approx(np.radians(t[-1]))
    assert manifest.rate_hz == 60.0

    code, err = main(
        "dataset", "import", str(tmp_path / "lab.csv"), "--map", "pwm_a=PWM1,skin_a=Strian1",
        "--map", "curvature_deg=Angle", "--rate", "60", "--out", str(tmp_path / "x"),
    )  # fmt: skip
    assert code == 1
    assert "no field 'Strian1' for skin_a (did you mean 'Strain1'?)" in err

"""``skinlearn train`` and ``skinlearn evaluate`` through Typer's CliRunner (and one real
process for the one-line error)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from installed_cli import skinlearn
from twin_data import small
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.train import TrainError

runner = CliRunner()
FAST = ["--max-epochs", "3", "--val-every", "1", "--batch", "4", "--window", "64"]


def test_train_then_evaluate(tmp_path: Path) -> None:
    out = tmp_path / "models" / "small"
    result = runner.invoke(
        app, ["train", str(small()), "--hidden", "4,6", "--out", str(out), *FAST]
    )
    assert result.exit_code == 0, result.output
    assert re.search(r"LSTM\s*│\s*H=\d ← chosen", result.output)
    assert "static" in result.output and "(NARX)" in result.output
    assert re.search(r"test RMSE [0-9.]+° vs the better baseline's [0-9.]+°: \d+ % (lower|higher)",
                     result.output.replace("\n", " "))  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["iterations"] == 3 * m["iterations_per_epoch"]
    assert (out / "candidates" / "h4" / "weights.pt").exists()

    png = tmp_path / "eval.png"
    result = runner.invoke(app, ["evaluate", str(out), str(small()), "--plot-out", str(png)])
    assert result.exit_code == 0, result.output
    found = re.search(r"step by step \(as deployed\)\s*│\s*([0-9.]+)°", result.output)
    assert found and abs(float(found.group(1)) - m["test_rmse_deg"]) < 1e-3
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_default_out_is_models_slash_dataset_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["train", str(small()), "--hidden", "4", "--no-baselines", *FAST])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "models" / "small-uni" / "weights.pt").exists()


def test_bad_options_and_inputs(tmp_path: Path) -> None:
    result = runner.invoke(app, ["train", str(small()), "--hidden", "x"])
    assert result.exit_code == 2 and "expected integers" in result.output
    result = runner.invoke(app, ["train", str(small()), "--mode", "keras"])
    assert result.exit_code == 2 and "mode must be" in result.output
    result = runner.invoke(app, ["evaluate", str(tmp_path), str(small())])
    assert result.exit_code == 1 and isinstance(result.exception, TrainError)


def test_library_error_is_one_line_and_exit_1(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "skinlearn", "evaluate", str(tmp_path), str(small())],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "weights.pt: missing" in lines[0]


def test_train_and_evaluate_print_one_json_result(tmp_path: Path) -> None:
    """``--json``: one machine-readable object on stdout and nothing else (progress and
    notes on stderr), through the installed command."""
    out = tmp_path / "m"
    proc = skinlearn("train", small(), "--hidden", "4", "--out", out, "--json", *FAST)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    m = json.loads((out / "metrics.json").read_text())
    assert result["model"] == str(out) and result["chosen_hidden"] == m["chosen_hidden"]
    assert [c["hidden"] for c in result["candidates"]] == [4]
    chosen = result["candidates"][0]
    assert chosen["beta_rmse_deg"] == m["beta_rmse_deg"]
    assert chosen["test_rmse_deg"] == m["test_rmse_deg"]
    assert [b["name"] for b in result["baselines"]] == ["static polynomial", "lagged ridge (NARX)"]

    png = tmp_path / "e.png"
    proc = skinlearn("evaluate", out, small(), "--json", "--plot-out", png)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    ev = json.loads(lines[0])
    assert ev["split"] == "test" and ev["plot"] == str(png) and png.exists()
    assert abs(ev["rmse_deg"] - m["test_rmse_deg"]) < 1e-3
    assert ev["valid_rows"] <= ev["rows"] and ev["max_difference_deg"] < 1e-3

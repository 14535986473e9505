"""skinlearn deploy: ONNX export, metadata, parity, the bundle, and running it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from stand_ins import twin_calibration
from twin_data import small
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.config import ConfigError
from skinlearn.control.bundle import load_bundle
from skinlearn.deploy.export import check_parity, deploy, parity_session
from skinlearn.train.artifacts import load_metrics, load_model
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import fit

CFG = TrainConfig(hidden=8, window=64, batch=6, max_epochs=4, val_every=1, patience=50)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("deploy") / "m"
    fit(small(), out, CFG, baselines=False)
    return out


@pytest.fixture(scope="module")
def calibration(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return twin_calibration().save(tmp_path_factory.mktemp("cal") / "calibration.json")


def test_bundle_exports_checks_and_matches_torch(
    model_dir: Path, calibration: Path, tmp_path: Path
) -> None:
    rep = deploy(model_dir, calibration, tmp_path / "b")
    assert rep.parity_max_rad <= 1e-5 and rep.parity_steps > 1000
    proto = onnx.load(str(tmp_path / "b" / "model.onnx"))
    onnx.checker.check_model(proto)
    assert [n.op_type for n in proto.graph.node].count("LSTM") == 1
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["features"] == "pwm_a,skin_a" and meta["hidden_size"] == "8"
    assert float(meta["rate_hz"]) == 85.0
    assert meta["dataset_manifest_sha256"] == load_metrics(model_dir)["manifest_sha256"]
    assert "beta_rmse_deg" in json.loads(meta["metrics"])
    model, _ = load_model(model_dir)
    h0 = model.initial_state(1)[0][0].numpy()
    np.testing.assert_allclose(json.loads(meta["initial_h"]), h0, atol=1e-7)
    bundle = load_bundle(tmp_path / "b")
    assert bundle.rate_hz == 85.0 and bundle.features == ("pwm_a", "skin_a")
    assert bundle.controller.rate_hz == 85.0


def test_parity_check_catches_a_different_model(
    model_dir: Path, calibration: Path, tmp_path: Path
) -> None:
    deploy(model_dir, calibration, tmp_path / "b")
    model, _ = load_model(model_dir)
    with torch.no_grad():
        model.head.bias += 0.01  # the torch model no longer matches the exported one
    _, inputs = parity_session(model_dir, load_metrics(model_dir))
    assert check_parity(model, tmp_path / "b" / "model.onnx", inputs[:200]) > 1e-3


def test_bad_calibration_is_named(model_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "c.json"
    bad.write_text("{}")
    with pytest.raises(ConfigError, match=r"c\.json"):
        deploy(model_dir, bad, tmp_path / "b")
    with pytest.raises(ConfigError, match="no such file"):
        deploy(model_dir, tmp_path / "missing.json", tmp_path / "b")


def test_cli_deploy_then_run_on_the_twin(
    model_dir: Path, calibration: Path, tmp_path: Path
) -> None:
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "deploy",
            str(model_dir),
            "--calibration",
            str(calibration),
            "--out",
            str(tmp_path / "bundle"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "parity" in res.output
    res = runner.invoke(
        app,
        [
            "run",
            str(tmp_path / "bundle"),
            "--trajectory",
            "uni-high",
            "--duration",
            "6",
            "--out",
            str(tmp_path / "run.mcap"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run.mcap").stat().st_size > 0

"""skinlearn deploy: ONNX export, metadata, parity, the bundle, and running it."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from installed_cli import error_line, skinlearn
from stand_ins import twin_calibration
from twin_data import small
from typer.testing import CliRunner

from skinlearn.cli import app
from skinlearn.config import ConfigError
from skinlearn.control.bundle import BundleError, load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.data.table import read_dataset, write_dataset
from skinlearn.deploy.export import (
    SYNTHETIC_STEPS,
    DeployError,
    check_parity,
    deploy,
    export_onnx,
    parity_session,
)
from skinlearn.train.artifacts import load_metrics, load_model
from skinlearn.train.config import TrainConfig
from skinlearn.train.sweep import fit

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
    _, inputs = parity_session(model_dir, load_metrics(model_dir), model, ("pwm_a", "skin_a"))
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


# -- issue 13, defects 6 and 7: through the installed command ---------------------------------


def test_cli_deploys_a_model_without_a_test_split_from_any_folder(
    tmp_path: Path, calibration: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A model trained (from its own folder, with a relative --data) on a dataset without a
    test split deploys from another folder, after model and data moved together, and with
    the dataset gone (parity then runs on synthetic inputs, and the report says so)."""
    table, manifest = read_dataset(small())
    lab = tmp_path / "lab"
    write_dataset(lab / "data" / "notest", table[table["split"] != "test"], manifest)
    monkeypatch.chdir(lab)
    fit(Path("data/notest"), Path("models/m"), CFG, baselines=False)
    monkeypatch.chdir(tmp_path)

    proc = skinlearn("deploy", lab / "models" / "m", "--calibration", calibration,
                     "--out", tmp_path / "b1", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "— (no test split)" in proc.stdout
    assert f"beta session uni-0000 of {lab / 'data' / 'notest'}" in proc.stdout
    assert load_bundle(tmp_path / "b1").features == ("pwm_a", "skin_a")

    moved = tmp_path / "moved"
    shutil.move(lab, moved)
    proc = skinlearn("deploy", moved / "models" / "m", "--calibration", calibration,
                     "--out", tmp_path / "b2", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "beta session uni-0000 of" in proc.stdout and "moved" in proc.stdout

    shutil.rmtree(moved / "data")
    proc = skinlearn("deploy", moved / "models" / "m", "--calibration", calibration,
                     "--out", tmp_path / "b3", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"{SYNTHETIC_STEPS} synthetic steps (dataset not found at" in proc.stdout
    assert re.search(r"parity, torch vs onnxruntime\s*│\s*\d\.\d\de-\d\d rad max", proc.stdout)
    assert load_bundle(tmp_path / "b3").rate_hz == 85.0


def test_a_failed_deploy_leaves_no_bundle_and_keeps_an_earlier_one(
    model_dir: Path, calibration: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from skinlearn.deploy import export

    monkeypatch.setattr(export, "check_parity", lambda *a: 1.0)
    with pytest.raises(DeployError, match=r"differs from the torch model by 1\.00e\+00"):
        deploy(model_dir, calibration, tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no bundle, no partial folder
    monkeypatch.undo()

    deploy(model_dir, calibration, tmp_path / "b")
    before = {p.name: p.read_bytes() for p in (tmp_path / "b").iterdir()}
    assert sorted(before) == ["calibration.json", "controller.toml", "model.onnx"]
    monkeypatch.setattr(export, "check_parity", lambda *a: math.nan)
    with pytest.raises(DeployError, match="differs from the torch model by nan"):
        deploy(model_dir, calibration, tmp_path / "b")
    assert {p.name: p.read_bytes() for p in (tmp_path / "b").iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]


def test_parity_never_matches_a_nan(model_dir: Path, tmp_path: Path) -> None:
    model, _ = load_model(model_dir)
    with torch.no_grad():
        model.head.bias.fill_(float("nan"))
    meta = {"features": "pwm_a,skin_a", "rate_hz": "85.0", "hidden_size": "8"}
    export_onnx(model, tmp_path / "nan.onnx", meta)
    _, inputs = parity_session(model_dir, load_metrics(model_dir), model, ("pwm_a", "skin_a"))
    assert check_parity(model, tmp_path / "nan.onnx", inputs[:50]) == math.inf


def test_cli_refuses_a_model_with_nan_weights(
    model_dir: Path, calibration: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "nan-model"
    shutil.copytree(model_dir, bad)
    state = torch.load(bad / "weights.pt", weights_only=True)
    state["lstm.weight_hh_l0"][3, 2] = float("nan")
    torch.save(state, bad / "weights.pt")
    proc = skinlearn("deploy", bad, "--calibration", calibration, "--out", tmp_path / "b")
    line = error_line(proc)
    assert "weights.pt: lstm.weight_hh_l0 holds NaN or inf" in line
    assert not (tmp_path / "b").exists()


def _bad_calibration(calibration: Path, tmp_path: Path, edit: str) -> Path:
    data = json.loads(calibration.read_text())
    if edit == "nan coefficient":
        data["compartments"]["A"]["torque_to_duty"][1] = float("nan")
    elif edit == "infinite max duty":
        data["max_duty"] = float("inf")
    elif edit == "compartments a list":
        data["compartments"] = []
    elif edit == "3 levels of 2":
        data["compartments"]["B"]["levels"] = [[0.1, 0.2]] * 3
    path = tmp_path / "bad-calibration.json"
    path.write_text(json.dumps(data))  # json writes NaN and Infinity tokens
    return path


@pytest.mark.parametrize(
    ("file", "edit", "message"),
    [
        ("controller", "kd = nan", "kd must be finite, got nan"),
        ("controller", "projection = false\ntheta0 = [nan, 0.1, 0.1]", "theta0 must be finite"),
        ("controller", "gamma = [1.2, inf, 1.2]", "gamma must be finite"),
        ("controller", "gamma = [1.2, 1.2]", "gamma: expected 3 values, got 2"),
        ("calibration", "nan coefficient", "compartments.A: torque_to_duty[1] must be a number"),
        ("calibration", "infinite max duty", "max_duty must be a number, got Infinity"),
        ("calibration", "compartments a list", "compartments must be an object with A and B"),
        ("calibration", "3 levels of 2", "compartments.B: levels[0] must be [duty, curvature"),
    ],
)
def test_cli_refuses_non_finite_or_misshapen_controller_and_calibration(
    model_dir: Path, calibration: Path, tmp_path: Path, file: str, edit: str, message: str
) -> None:
    args: list[str | Path] = ["deploy", model_dir, "--out", tmp_path / "b"]
    if file == "controller":
        (tmp_path / "controller.toml").write_text(edit + "\n")
        args += ["--calibration", calibration, "--controller", tmp_path / "controller.toml"]
        name = "controller.toml"
    else:
        args += ["--calibration", _bad_calibration(calibration, tmp_path, edit)]
        name = "bad-calibration.json"
    line = error_line(skinlearn(*args))
    assert name in line and message in line, line
    assert not (tmp_path / "b").exists()


def test_run_refuses_a_bundle_with_a_nan_in_it(
    model_dir: Path, calibration: Path, tmp_path: Path
) -> None:
    """A NaN gain or Θ̂(0) used to run "completed" commanding nothing (the torque was NaN)."""
    deploy(model_dir, calibration, tmp_path / "b", ControllerConfig.paper())
    toml = tmp_path / "b" / "controller.toml"
    toml.write_text(re.sub(r"(?m)^kd = .*$", "kd = nan", toml.read_text()))
    line = error_line(skinlearn("run", tmp_path / "b", cwd=tmp_path))
    assert "controller.toml" in line and "kd must be finite, got nan" in line
    assert not (tmp_path / "data").exists()  # no run file started
    with pytest.raises(BundleError, match="kd must be finite"):
        load_bundle(tmp_path / "b")

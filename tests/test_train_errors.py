"""Bad input gives clear errors: no splits, empty train split, features that do not match."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from installed_cli import error_line, skinlearn
from twin_data import small

from skinlearn.data.schema import DatasetError, Manifest
from skinlearn.data.table import read_dataset, write_dataset
from skinlearn.train import TrainError, artifacts
from skinlearn.train.config import TrainConfig
from skinlearn.train.evaluate import evaluate
from skinlearn.train.loop import train
from skinlearn.train.sweep import fit

CFG = TrainConfig(hidden=4, window=64, batch=4, max_epochs=1, val_every=1)


def rewrite(tmp: Path, name: str, table: pd.DataFrame, manifest: Manifest) -> Path:
    return write_dataset(tmp / name, table, manifest)


def test_dataset_without_splits(tmp_path: Path) -> None:
    table, manifest = read_dataset(small())
    table["split"] = "test"
    data = rewrite(tmp_path, "nosplit", table, manifest)
    with pytest.raises(TrainError, match="has no train/alpha/beta splits"):
        train(CFG, data)


def test_empty_training_split(tmp_path: Path) -> None:
    table, manifest = read_dataset(small())
    table.loc[table["split"] == "train", "split"] = "alpha"
    data = rewrite(tmp_path, "notrain", table, manifest)
    with pytest.raises(TrainError, match="training split is empty"):
        train(CFG, data)
    table, manifest = read_dataset(small())
    train_rows = table["split"] == "train"
    table.loc[train_rows, "valid"] = False
    table.loc[train_rows, "curvature_rad"] = float("nan")
    data = rewrite(tmp_path, "invalidtrain", table, manifest)
    with pytest.raises(TrainError, match="training split is empty"):
        train(CFG, data)


def test_missing_alpha_split(tmp_path: Path) -> None:
    table, manifest = read_dataset(small())
    table.loc[table["split"] == "alpha", "split"] = "train"
    data = rewrite(tmp_path, "noalpha", table, manifest)
    with pytest.raises(TrainError, match=r"alpha split .*early stopping"):
        train(CFG, data)


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="missing"):
        train(CFG, tmp_path)


def test_model_features_must_match_the_dataset(tmp_path: Path) -> None:
    fit(small("uni"), tmp_path / "uni", CFG, baselines=False)
    with pytest.raises(TrainError, match=r"takes features pwm_a, skin_a but .* has pwm_a, pwm_b"):
        evaluate(tmp_path / "uni", small("bi"))


def test_not_a_model(tmp_path: Path) -> None:
    with pytest.raises(TrainError, match=r"weights\.pt: missing"):
        evaluate(tmp_path, small())
    (tmp_path / "weights.pt").write_bytes(b"junk")
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(TrainError, match="not a skinlearn model config"):
        evaluate(tmp_path, small())


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="window must be >= 1"):
        TrainConfig(window=0)
    with pytest.raises(ValueError, match="mode must be"):
        TrainConfig(mode="keras")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="linear_init must be one of 'auto', 'zero', 'lstsq'"):
        TrainConfig(linear_init="ones")  # type: ignore[arg-type]


def test_every_tuned_option_of_train_is_named_after_its_config_field() -> None:
    """``skinlearn train`` hands TrainConfig the options whose names are its fields: an option
    renamed away from its field would silently stop applying. Only ``init`` has no option of its
    own (``--paper`` sets it)."""
    import inspect

    from skinlearn.cli.train import TUNED, train_cmd

    assert TUNED - set(inspect.signature(train_cmd).parameters) == {"init"}


# -- non-finite numbers (issue 13, defect 7), through the installed command ------------------


def test_cli_refuses_a_nan_feature_column(tmp_path: Path) -> None:
    """What `dataset import --features bi` without pwm_b used to write: pwm_b NaN everywhere
    but listed as a feature. `train` said `Input X contains NaN`, or with --no-baselines
    wrote a NaN model and exited 0."""
    table, manifest = read_dataset(small("bi"))
    table["pwm_b"] = float("nan")
    data = rewrite(tmp_path, "nan-pwm-b", table, manifest)
    proc = skinlearn("train", data, "--no-baselines", "--out", tmp_path / "m",
                     "--max-epochs", "1", "--hidden", "4")  # fmt: skip
    line = error_line(proc)
    assert "ticks.parquet" in line and "column pwm_b is nan at row 1" in line
    assert "a model input needs a number at every row" in line
    assert not (tmp_path / "m").exists()


def test_cli_refuses_an_infinite_skin_value(tmp_path: Path) -> None:
    table, manifest = read_dataset(small())
    row = int(np.flatnonzero(table["split"] == "train")[10])
    table.loc[row, "skin_a"] = np.inf
    folder = tmp_path / "inf-skin"
    folder.mkdir()
    table.to_parquet(folder / "ticks.parquet", index=False)  # past write_dataset's check
    (folder / "manifest.json").write_text(manifest.to_json())
    proc = skinlearn("train", folder, "--out", tmp_path / "m", "--max-epochs", "1",
                     "--hidden", "4")  # fmt: skip
    line = error_line(proc)
    assert f"column skin_a is inf at row {row + 1}" in line
    assert not (tmp_path / "m").exists()
    with pytest.raises(DatasetError, match="column skin_a is inf"):
        write_dataset(tmp_path / "again", table, manifest)


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_cli_refuses_a_non_finite_learning_rate(tmp_path: Path, value: str) -> None:
    proc = skinlearn("train", small(), "--lr", value, "--out", tmp_path / "m")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"lr must be a finite number, got {value}" in proc.stderr
    assert not (tmp_path / "m").exists()


def test_diverging_training_stops_and_saves_nothing(tmp_path: Path) -> None:
    cfg = replace(CFG, lr=1e30, ema=0.0, max_epochs=50)
    with pytest.raises(TrainError, match=r"training diverged: the loss is nan at iteration \d+"):
        fit(small(), tmp_path / "m", cfg, baselines=False)
    assert not (tmp_path / "m").exists()


def test_a_model_with_non_finite_weights_is_not_saved(tmp_path: Path) -> None:
    result = train(CFG, small())
    with torch.no_grad():
        result.model.head.bias.fill_(float("nan"))
    with pytest.raises(TrainError, match=r"not saved: the weights hold NaN or inf \(head\.bias\)"):
        artifacts.save(tmp_path / "m", result)
    assert not (tmp_path / "m").exists()

"""Bad input gives clear errors: no splits, empty train split, features that do not match."""

from pathlib import Path

import pandas as pd
import pytest
from twin_data import small

from skinlearn.data.schema import DatasetError, Manifest
from skinlearn.data.table import read_dataset, write_dataset
from skinlearn.train import TrainError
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

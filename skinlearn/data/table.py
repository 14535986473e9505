"""Read and write dataset folders (see :mod:`skinlearn.data.schema`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from skinlearn.data.schema import (
    MANIFEST_FILE,
    SPLITS,
    TABLE_FILE,
    DatasetError,
    Manifest,
)

META_DTYPES = {"session": "string", "t_s": "float64", "valid": "bool", "split": "string"}


def columns(manifest: Manifest) -> list[str]:
    """The table's columns in order: session, t_s, the channels, valid, split."""
    return ["session", "t_s", *(c.name for c in manifest.channels), "valid", "split"]


def dtypes(manifest: Manifest) -> dict[str, str]:
    """Column → dtype: inputs and sensors float32, targets float64."""
    return META_DTYPES | {
        c.name: "float64" if c.kind == "target" else "float32" for c in manifest.channels
    }


def write_dataset(folder: str | Path, table: pd.DataFrame, manifest: Manifest) -> Path:
    """Write ``ticks.parquet`` and ``manifest.json`` into ``folder`` (created if needed)."""
    folder = Path(folder)
    check_table(table, manifest, str(folder / TABLE_FILE))
    folder.mkdir(parents=True, exist_ok=True)
    table.loc[:, columns(manifest)].astype(dtypes(manifest)).to_parquet(
        folder / TABLE_FILE, index=False
    )
    (folder / MANIFEST_FILE).write_text(manifest.to_json() + "\n")
    return folder


def read_dataset(folder: str | Path) -> tuple[pd.DataFrame, Manifest]:
    """Load a dataset folder, checking its columns and splits."""
    folder = Path(folder)
    table_path, manifest_path = folder / TABLE_FILE, folder / MANIFEST_FILE
    for p in (table_path, manifest_path):
        if not p.exists():
            raise DatasetError(f"{p}: missing (is {folder} a dataset built by skinlearn?)")
    manifest = Manifest.from_json(manifest_path.read_text(), str(manifest_path))
    try:
        table = pd.read_parquet(table_path)
    except Exception as e:  # pyarrow raises several types for a damaged file
        raise DatasetError(f"{table_path}: not a readable Parquet file ({e})") from e
    check_table(table, manifest, str(table_path))
    table = table.astype(dtypes(manifest))
    check_features(table, manifest.features, str(table_path))
    return table, manifest


def check_table(table: pd.DataFrame, manifest: Manifest, where: str) -> None:
    """The manifest's columns are there, splits known, valid rows have every target, and no
    channel holds an infinity."""
    missing = [c for c in columns(manifest) if c not in table.columns]
    if missing:
        raise DatasetError(f"{where}: missing column(s) {', '.join(missing)}")
    bad = set(table["split"].dropna().unique()) - set(SPLITS)
    if bad:
        raise DatasetError(f"{where}: unknown split(s) {sorted(bad)} (expected {SPLITS})")
    if table["split"].isna().any():
        raise DatasetError(f"{where}: rows without a split")
    valid = table["valid"].to_numpy(bool)
    for target in manifest.targets:
        nan = np.isnan(table[target].to_numpy(float)) & valid
        if nan.any():
            _refuse(table, target, nan, where, "a valid row needs every target")
    for column in ("t_s", *(c.name for c in manifest.channels)):
        values = table[column].to_numpy(np.float64)
        if np.isinf(values).any():
            _refuse(table, column, np.isinf(values), where)


def check_features(table: pd.DataFrame, features: tuple[str, ...], where: str) -> None:
    """A model's inputs must be columns of the table and hold a finite number at every row."""
    unknown = [f for f in features if f not in table.columns]
    if unknown:
        raise DatasetError(f"{where}: features {unknown} are not columns of the table")
    for column in features:
        bad = ~np.isfinite(table[column].to_numpy(np.float64))
        if bad.any():
            _refuse(table, column, bad, where, "a model input needs a number at every row")


def _refuse(
    table: pd.DataFrame, column: str, bad: np.ndarray, where: str, why: str = "not finite"
) -> None:
    """Name the first bad row of ``column`` (1-based, with its session and time)."""
    i = int(np.argmax(bad))
    raise DatasetError(
        f"{where}: column {column} is {table[column].iloc[i]} at row {i + 1} "
        f"(session {table['session'].iloc[i]}, t = {table['t_s'].iloc[i]:.3f} s; "
        f"{int(bad.sum())} such row(s)): {why}"
    )

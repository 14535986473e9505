"""Import recordings a lab already has — CSV, Parquet or MATLAB ``.mat`` tables — as datasets.

A mapping names, for each dataset column, the source field that holds it
(``pwm_a=PWM1 skin_a=Strain1 curvature_deg=Angle``). Every source row is one control tick at
``rate_hz``. Columns:

- required: ``pwm_a`` (duty in [0, 1], or divide by ``pwm_scale``), ``skin_a`` (raw ADC
  counts), and one of ``curvature_rad`` / ``curvature_deg``;
- optional: ``pwm_b``, ``skin_b`` (NaN when absent), ``t_s`` (time in s: checked to increase
  at ``rate_hz``; otherwise row i is at i / rate_hz), ``session`` (rows with the same value
  form one session; otherwise each file is one session), ``valid`` (non-zero or true where
  the ground truth is good; a NaN curvature is always invalid).

Source fields: CSV and Parquet columns by header; in a ``.mat`` file (MATLAB v7 or older,
read with ``scipy.io.loadmat``) a vector variable ``NAME``, a field of a struct ``S.FIELD``
(or ``FIELD`` alone when the file holds one struct; struct arrays from ``table2struct`` work
too), or a column of a matrix ``M(:,K)`` (1-based, as in MATLAB).

The PWM and skin inputs must be finite numbers everywhere, and no mapped field may hold an
infinity; the first bad value is named. ``--features bi`` needs all four inputs mapped; a
mapped B column that is not a model input (``--features uni``, or ``auto`` with compartment B
never driven) is kept in the table with a warning. The
imported table is split exactly like a built one (:func:`skinlearn.data.build.split_blocks`).
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from skinlearn.data.build import (
    FeatureChoice,
    SplitFractions,
    check_fractions,
    choose_features,
    finish_table,
    match_test,
    split_counts,
)
from skinlearn.data.schema import FEATURES_BI, MANIFEST_FILE, DatasetError, Manifest, SourceFile
from skinlearn.data.table import write_dataset

#: Dataset columns a mapping may fill.
MAPPABLE = (
    "pwm_a", "pwm_b", "skin_a", "skin_b", "curvature_rad", "curvature_deg", "t_s", "session",
    "valid",
)  # fmt: skip
REQUIRED = ("pwm_a", "skin_a")
SUFFIXES = {".csv": "csv", ".tsv": "csv", ".txt": "csv", ".parquet": "parquet", ".pq": "parquet"}
SUFFIXES[".mat"] = "mat"


class ImportTableError(DatasetError):
    """A source table cannot be imported; the message names the file and the field."""


@dataclass(frozen=True)
class ImportSettings:
    """How to import tables.

    Attributes:
        mapping: dataset column → source field (see the module docstring).
        rate_hz: the rows' sampling rate, Hz.
        fractions: (train, α, β) shares of the non-test ticks.
        test: sessions held out whole as ``split="test"`` (session id, file name or path).
        pwm_scale: the source's full-scale PWM value (1 for a duty, 100 for %, 255 for 8-bit).
        drop_first_s: seconds dropped at the start of each session (e.g. a warm-up), s.
        features: ``auto``, ``uni`` or ``bi`` (as for a build).
        name: the dataset's name (default: the output folder's name).
        overwrite: replace an existing dataset in the output folder.
    """

    mapping: dict[str, str]
    rate_hz: float
    fractions: SplitFractions = (0.70, 0.15, 0.15)
    test: tuple[str, ...] = ()
    pwm_scale: float = 1.0
    drop_first_s: float = 0.0
    features: FeatureChoice = "auto"
    name: str = ""
    overwrite: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ImportTableError(f"--rate must be > 0 Hz, got {self.rate_hz}")
        if not (math.isfinite(self.pwm_scale) and self.pwm_scale > 0):
            raise ImportTableError(f"--pwm-scale must be > 0, got {self.pwm_scale}")
        if not self.drop_first_s >= 0:
            raise ImportTableError(f"--drop-first-s must be >= 0, got {self.drop_first_s}")
        check_fractions(self.fractions)
        check_mapping(self.mapping)
        if self.features not in ("auto", "uni", "bi"):
            raise ImportTableError(f"features must be auto, uni or bi, got {self.features!r}")
        unmapped = [c for c in FEATURES_BI if c not in self.mapping]
        if self.features == "bi" and unmapped:
            raise ImportTableError(
                f"--features bi needs {' and '.join(unmapped)}: nothing is mapped to "
                f"{'them' if len(unmapped) > 1 else 'it'} (--map {unmapped[0]}=FIELD)"
            )


@dataclass
class ImportResult:
    folder: Path
    table: pd.DataFrame
    manifest: Manifest
    warnings: list[str] = field(default_factory=list)


def parse_map(items: Iterable[str]) -> dict[str, str]:
    """``["pwm_a=PWM1", "skin_a=Strain1,curvature_deg=Angle"]`` → a checked mapping."""
    mapping: dict[str, str] = {}
    for item in items:
        for pair in re.split(r",(?![^()]*\))", item):  # not the comma of M(:,2)
            pair = pair.strip()
            if not pair:
                continue
            column, sep, source = pair.partition("=")
            column, source = column.strip(), source.strip()
            if not sep or not column or not source:
                raise ImportTableError(f"--map {pair!r}: expected COLUMN=FIELD, e.g. pwm_a=PWM1")
            if column in mapping:
                raise ImportTableError(f"--map: {column} is mapped twice")
            mapping[column] = source
    check_mapping(mapping)
    return mapping


def check_mapping(mapping: dict[str, str]) -> None:
    """Mapped columns must be known; the required ones and one curvature unit present."""
    for column in mapping:
        if column not in MAPPABLE:
            hint = _did_you_mean(column, MAPPABLE)
            raise ImportTableError(
                f"--map: unknown column {column!r}{hint} (columns: {', '.join(MAPPABLE)})"
            )
    missing = [c for c in REQUIRED if c not in mapping]
    curvature = [c for c in ("curvature_rad", "curvature_deg") if c in mapping]
    if not curvature:
        missing.append("curvature_rad or curvature_deg")
    if missing:
        raise ImportTableError(f"--map: nothing mapped to {' and '.join(missing)}")
    if len(curvature) == 2:
        raise ImportTableError("--map: map curvature_rad or curvature_deg, not both")


def _did_you_mean(name: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


# --------------------------------------------------------------------------------------------
# Reading source tables


class _Source:
    """A source file's fields by name, each a 1-D array (numbers or strings)."""

    def __init__(self, path: Path, kind: str, fields: dict[str, Any], hint: str = "") -> None:
        self.path, self.kind, self.fields, self.hint = path, kind, fields, hint

    def get(self, name: str, column: str) -> np.ndarray:
        if name in self.fields:
            return np.asarray(self.fields[name]).reshape(-1)
        m = re.fullmatch(r"\s*(\w+)\s*\(\s*:\s*,\s*(\d+)\s*\)\s*", name)
        if m and m.group(1) in self.fields:
            arr = np.asarray(self.fields[m.group(1)])
            k = int(m.group(2))
            if arr.ndim != 2 or not 1 <= k <= arr.shape[1]:
                raise ImportTableError(
                    f"{self.path}: {m.group(1)} has shape {arr.shape}: no column {k} for {column}"
                )
            return arr[:, k - 1]
        names = [n for n in self.fields if not n.startswith("__")]
        raise ImportTableError(
            f"{self.path}: no field {name!r} for {column}{_did_you_mean(name, names)}; "
            f"fields: {', '.join(names) or 'none'}{self.hint}"
        )


def _sniff_delimiter(path: Path) -> str:
    with path.open(newline="", errors="replace") as f:
        head = f.read(8192)
    if path.suffix == ".tsv":
        return "\t"
    try:
        return csv.Sniffer().sniff(head, delimiters=",;\t ").delimiter
    except csv.Error:
        return ","


def read_source(path: str | Path) -> _Source:
    """Load a CSV, Parquet or .mat file's fields (see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise ImportTableError(f"{path}: no such file")
    kind = SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise ImportTableError(
            f"{path}: unsupported file type {path.suffix or '(none)'} "
            "(import reads .csv, .tsv, .txt, .parquet and .mat)"
        )
    if path.stat().st_size == 0:
        raise ImportTableError(f"{path}: empty file")
    if kind == "csv":
        try:
            df = pd.read_csv(path, sep=_sniff_delimiter(path), skipinitialspace=True)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise ImportTableError(f"{path}: not a readable CSV table ({e})") from e
        return _Source(path, kind, {str(c).strip(): df[c].to_numpy() for c in df.columns})
    if kind == "parquet":
        try:
            df = pd.read_parquet(path)
        except Exception as e:  # pyarrow raises several types for a damaged file
            raise ImportTableError(f"{path}: not a readable Parquet file ({e})") from e
        return _Source(path, kind, {str(c): df[c].to_numpy() for c in df.columns})
    return _read_mat(path)


def _read_mat(path: Path) -> _Source:
    import scipy.io
    from scipy.io.matlab import MatlabOpaque

    try:
        data = scipy.io.loadmat(path, squeeze_me=True, simplify_cells=True)
    except NotImplementedError as e:  # v7.3 files are HDF5
        raise ImportTableError(
            f"{path}: a MATLAB v7.3 (HDF5) file, which scipy cannot read; in MATLAB save it "
            "with save(..., '-v7') or export the table with writetable(T, 'file.csv')"
        ) from e
    except Exception as e:
        raise ImportTableError(f"{path}: not a readable MATLAB .mat file ({e})") from e
    fields: dict[str, Any] = {}
    structs: list[str] = []
    opaque: list[str] = []
    for name, value in data.items():
        if name.startswith("__"):
            continue
        if isinstance(value, MatlabOpaque) or (
            isinstance(value, np.ndarray) and value.dtype.names and "s0" in value.dtype.names
        ):
            opaque.append(name)
        elif isinstance(value, dict):
            structs.append(name)
            for k, v in value.items():
                fields[f"{name}.{k}"] = v
        elif (
            isinstance(value, list | np.ndarray)
            and len(value)
            and all(isinstance(v, dict) for v in value)
        ):  # a struct array, e.g. from table2struct(T): one struct per row
            structs.append(name)
            for k in value[0]:
                fields[f"{name}.{k}"] = np.array([row.get(k, np.nan) for row in value])
        else:
            fields[name] = value
    if len(structs) == 1:  # the fields of a single struct by their bare names, too
        prefix = structs[0] + "."
        for k in [k for k in fields if k.startswith(prefix)]:
            fields.setdefault(k[len(prefix) :], fields[k])
    hint = ""
    if opaque:
        hint = (
            f" ({', '.join(opaque)}: MATLAB table or object, which scipy cannot read; in "
            "MATLAB: S = table2struct(T, 'ToScalar', true); save('file.mat', '-struct', 'S'))"
        )
    return _Source(path, "mat", fields, hint)


# --------------------------------------------------------------------------------------------
# Building the table


def _numeric(src: _Source, field_name: str, column: str, allow_nan: bool) -> np.ndarray:
    raw = src.get(field_name, column)
    if raw.dtype.kind in "biuf":
        values = raw.astype(np.float64)
        bad = np.zeros(len(values), dtype=bool)
    else:
        values = pd.to_numeric(pd.Series(raw), errors="coerce").to_numpy(np.float64)
        text = pd.Series(raw).astype("string").str.strip()
        empty = text.isna() | (text == "") | text.str.lower().isin(["nan", "na", "null"])
        bad = np.isnan(values) & ~empty.to_numpy(bool)
    if bad.any():
        i = int(np.argmax(bad))
        raise ImportTableError(
            f"{src.path}: field {field_name!r} ({column}) is not numeric: row {i + 1} is "
            f"{raw[i]!r} ({int(bad.sum())} such rows)"
        )
    if np.isinf(values).any():
        i = int(np.argmax(np.isinf(values)))
        raise ImportTableError(
            f"{src.path}: field {field_name!r} ({column}) is {raw[i]!r} at row {i + 1} "
            f"({int(np.isinf(values).sum())} such rows): values must be finite"
        )
    if not allow_nan and np.isnan(values).any():
        i = int(np.argmax(np.isnan(values)))
        raise ImportTableError(
            f"{src.path}: field {field_name!r} ({column}) has {int(np.isnan(values).sum())} "
            f"missing values (first at row {i + 1}); inputs must be present at every tick"
        )
    return values


def source_table(
    src: _Source, cfg: ImportSettings, warn: list[str]
) -> list[tuple[str, pd.DataFrame]]:
    """The sessions of one source as (session id, rows without session and split)."""
    m = cfg.mapping
    cols: dict[str, np.ndarray] = {}
    for column in ("pwm_a", "pwm_b", "skin_a", "skin_b"):
        if column in m:
            cols[column] = _numeric(src, m[column], column, allow_nan=False)
    if "curvature_deg" in m:
        cols["curvature_rad"] = np.radians(_numeric(src, m["curvature_deg"], "curvature_deg", True))
    else:
        cols["curvature_rad"] = _numeric(src, m["curvature_rad"], "curvature_rad", True)
    if "t_s" in m:
        cols["t_s"] = _numeric(src, m["t_s"], "t_s", allow_nan=False)
    valid = np.isfinite(cols["curvature_rad"])
    if "valid" in m:
        flag = src.get(m["valid"], "valid")
        if flag.dtype.kind == "b":
            valid &= flag
        else:
            valid &= np.nan_to_num(_numeric(src, m["valid"], "valid", True), nan=0.0) != 0
    session = src.get(m["session"], "session").astype(str) if "session" in m else None
    n = {k: len(v) for k, v in cols.items()}
    if session is not None:
        n["session"] = len(session)
    if len(set(n.values())) > 1:
        raise ImportTableError(f"{src.path}: mapped fields differ in length: {n}")
    rows = len(valid)
    if rows == 0:
        raise ImportTableError(f"{src.path}: no rows")
    for column in ("pwm_a", "pwm_b"):
        if column in cols:
            cols[column] = cols[column] / cfg.pwm_scale
            lo, hi = float(cols[column].min()), float(cols[column].max())
            if lo < 0 or hi > 1 + 1e-9:
                hint = f"; pass --pwm-scale {_guess_scale(hi)}" if hi > 1 else ""
                raise ImportTableError(
                    f"{src.path}: {column} ({m[column]}) ranges {lo:g} … {hi:g} after dividing by "
                    f"--pwm-scale {cfg.pwm_scale:g}: a duty must be within [0, 1]{hint}"
                )
    df = pd.DataFrame(
        {
            "pwm_a": cols["pwm_a"],
            "pwm_b": cols.get("pwm_b", np.full(rows, np.nan)),
            "skin_a": cols["skin_a"],
            "skin_b": cols.get("skin_b", np.full(rows, np.nan)),
            "curvature_rad": np.where(valid, cols["curvature_rad"], np.nan),
            "valid": valid,
        }
    )
    if "t_s" in cols:
        df.insert(0, "t_s", cols["t_s"])
    groups: list[tuple[str, np.ndarray]]
    if session is None:
        groups = [(src.path.stem, np.arange(rows))]
    else:
        _, first = np.unique(session, return_index=True)
        groups = [
            (f"{src.path.stem}-{session[i]}", np.flatnonzero(session == session[i]))
            for i in sorted(first)
        ]
    out = []
    period = 1.0 / cfg.rate_hz
    for sid, idx in groups:
        part = df.iloc[idx].reset_index(drop=True)
        if "t_s" in part:
            t = part["t_s"].to_numpy(np.float64)
            dt = np.diff(t)
            if (dt <= 0).any():
                i = int(np.argmax(dt <= 0))
                raise ImportTableError(
                    f"{src.path}: session {sid}: time ({m['t_s']}) does not increase at row "
                    f"{idx[i + 1] + 1}"
                )
            if len(dt) and not math.isclose(float(np.median(dt)), period, rel_tol=0.02):
                raise ImportTableError(
                    f"{src.path}: session {sid}: time ({m['t_s']}) steps by "
                    f"{float(np.median(dt)):.6g} s, i.e. {1 / float(np.median(dt)):.4g} Hz, "
                    f"not --rate {cfg.rate_hz:g} Hz"
                )
            gaps = int((dt > 1.5 * period).sum())
            if gaps:
                warn.append(f"{src.path}: session {sid}: {gaps} gaps in the time column")
            part["t_s"] = t - t[0]
        else:
            part.insert(0, "t_s", np.arange(len(part)) * period)
        if cfg.drop_first_s > 0:
            part = part.loc[part["t_s"] >= cfg.drop_first_s - 1e-9].reset_index(drop=True)
        if len(part):
            out.append((sid, part))
        else:
            warn.append(f"{src.path}: session {sid}: no rows after --drop-first-s")
    return out


def _guess_scale(hi: float) -> str:
    for scale in (100, 255, 1023, 4095, 65535):
        if hi <= scale:
            return str(scale)
    return "MAX"


def import_tables(
    paths: Sequence[str | Path], out: str | Path, settings: ImportSettings
) -> ImportResult:
    """Import ``paths`` into the dataset folder ``out`` (see the module docstring)."""
    cfg = settings
    out = Path(out)
    if (out / MANIFEST_FILE).exists() and not cfg.overwrite:
        raise ImportTableError(f"{out}: a dataset is already there (use --overwrite to replace it)")
    if not paths:
        raise ImportTableError("no files given")
    warn: list[str] = []
    sessions: list[tuple[str, pd.DataFrame, Path]] = []
    sources: list[tuple[Path, str]] = []
    for p in map(Path, paths):
        src = read_source(p)
        sources.append((p, hashlib.sha256(p.read_bytes()).hexdigest()))
        for sid, part in source_table(src, cfg, warn):
            if any(sid == s for s, _, _ in sessions):
                raise ImportTableError(f"two sessions named {sid!r} (rename one of the files)")
            sessions.append((sid, part, p))
    if not sessions:
        raise ImportTableError("no rows left to import")
    is_test = match_test([(sid, p) for sid, _, p in sessions], cfg.test)
    table = finish_table(
        [t for _, t, _ in sessions], [s for s, _, _ in sessions], is_test, cfg.fractions
    )
    counts, invalid_by_split = split_counts(table)
    digests = dict(sources)
    features = choose_features(table, cfg.features, str(out))
    unused = [c for c in ("pwm_b", "skin_b") if c in cfg.mapping and c not in features]
    if unused:
        why = "--features uni" if cfg.features == "uni" else "compartment B is never driven"
        warn.append(
            f"{', '.join(f'{c} ({cfg.mapping[c]})' for c in unused)}: mapped and kept in the "
            f"table, but not a model input ({why}; features {', '.join(features)})"
        )
    manifest = Manifest(
        name=cfg.name or out.name,
        rate_hz=cfg.rate_hz,
        features=features,
        counts=counts,
        invalid=int((~table["valid"]).sum()),
        sources=tuple(
            SourceFile(path=str(p), sha256=digests[p], session=sid, ticks=len(t))
            for sid, t, p in sessions
        ),
        settings={
            "builder": "skinlearn.data.importer",
            "map": dict(cfg.mapping),
            "pwm_scale": cfg.pwm_scale,
            "drop_first_s": cfg.drop_first_s,
            "fractions": list(cfg.fractions),
            "test_sessions": [sid for (sid, _, _), t in zip(sessions, is_test, strict=True) if t],
            "invalid_by_split": invalid_by_split,
            "time": "t_s from the mapped time column" if "t_s" in cfg.mapping else "row / rate_hz",
            "warnings": warn,
        },
    )
    write_dataset(out, table, manifest)
    return ImportResult(folder=out, table=table, manifest=manifest, warnings=warn)

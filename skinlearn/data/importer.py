"""Import recordings a lab already has — CSV, Parquet or MATLAB ``.mat`` tables — as datasets.

Every rule with its reason: ``docs/dataset.md`` (importing a lab's old recordings). Each
dataset channel is mapped to a source field with its unit: ``--input``, ``--sensor`` and
``--target NAME:UNIT=FIELD`` (:func:`parse_channel`; a target is an angle in ``rad`` or
``deg``, stored in rad; an input in ``duty`` is divided by ``pwm_scale`` and must lie in
[0, 1]), or ``--map`` with a recording's own names (:func:`parse_map`: ``pwm_X``,
``skin_X``, ``curvature_rad``/``curvature_deg`` and the optional ``t_s``, ``session``,
``valid``). A field is a CSV or Parquet column, a ``.mat`` variable ``NAME``, struct field
``S.FIELD`` (or ``FIELD`` in a file of one struct) or matrix column ``M(:,K)`` (1-based), or
a shell-style pattern matching exactly one of them in each file.

Time: row i is at i / rate_hz, or at the mapped ``t_s``, which must increase and step at
``rate_hz`` (median within 2 %) unless ``resample`` interpolates onto that grid
(:func:`resample`; never across a gap longer than ``max_gap_s``). Inputs and sensors must be
finite everywhere; targets are checked against their unit (:func:`check_target_unit`). The
table is split like a built one (:func:`skinlearn.data.build.assign_splits`).
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import fnmatch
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
    BuildSettings,
    SplitSettings,
    choose_features,
    finish_table,
    interpolate_valid,
    match_test,
    split_counts,
)
from skinlearn.data.schema import (
    ADC,
    DUTY,
    FEATURES_BI,
    MANIFEST_FILE,
    RAD,
    TARGET,
    Channel,
    ChannelKind,
    DatasetError,
    Manifest,
    SourceFile,
    check_channel_name,
)
from skinlearn.data.table import write_dataset

#: ``--map`` columns besides ``pwm_X`` and ``skin_X``.
META_MAP = ("t_s", "session", "valid")
CURVATURE_MAP = ("curvature_rad", "curvature_deg")
TARGET_UNITS = ("rad", "deg")
SUFFIXES = {".csv": "csv", ".tsv": "csv", ".txt": "csv", ".parquet": "parquet", ".pq": "parquet"}
SUFFIXES[".mat"] = "mat"
#: The longest interval between samples interpolated across when resampling (s): the build's.
MAX_GAP_S = BuildSettings.max_gap_s
_SAYS_DEG = re.compile(r"(?<![a-z])(deg|degree|degrees)(?![a-z])|deg$|^deg")
_SAYS_RAD = re.compile(r"(?<![a-z])(rad|rads|radian|radians)(?![a-z])")


class ImportTableError(DatasetError):
    """A source table cannot be imported; the message names the file and the field."""


@dataclass(frozen=True)
class ChannelMap:
    """A dataset channel and the source field (or field pattern) it is read from.

    ``unit`` is the source's unit: for a target ``rad`` or ``deg`` (stored in rad)."""

    name: str
    kind: ChannelKind
    field: str
    unit: str


def parse_channel(kind: ChannelKind, item: str) -> ChannelMap:
    """``--input/--sensor/--target NAME:UNIT=FIELD`` → a :class:`ChannelMap`."""
    option = f"--{kind}"
    left, sep, source = item.partition("=")
    name, colon, unit = left.partition(":")
    name, unit, source = name.strip(), unit.strip(), source.strip()
    if not sep or not name or not source:
        raise ImportTableError(f"{option} {item!r}: expected NAME:UNIT=FIELD, e.g. bicep:V=Fibre1")
    if not colon or not unit:
        raise ImportTableError(
            f"{option} {item!r}: give the unit, e.g. {name}:"
            f"{'deg' if kind == 'target' else 'V'}={source}"
        )
    try:
        check_channel_name(name)
    except DatasetError as e:
        raise ImportTableError(f"{option} {item!r}: {e}") from e
    if kind == "target" and unit not in TARGET_UNITS:
        raise ImportTableError(
            f"{option} {item!r}: a target is an angle in rad or deg, not {unit!r}"
        )
    return ChannelMap(name, kind, source, unit)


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


def _map_kind(column: str) -> tuple[ChannelKind, str] | None:
    """What a ``--map`` column is: (kind, unit), or None for t_s/session/valid."""
    if column in META_MAP:
        return None
    if column in CURVATURE_MAP:
        return "target", column.rsplit("_", 1)[1]
    for prefix, kind, unit in (("pwm_", "input", DUTY), ("skin_", "sensor", ADC)):
        if column.startswith(prefix) and len(column) > len(prefix):
            check_channel_name(column)
            return kind, unit  # type: ignore[return-value]
    raise KeyError(column)


def check_mapping(mapping: dict[str, str]) -> None:
    """``--map`` columns are ``pwm_X``, ``skin_X``, one curvature unit, t_s, session or valid."""
    for column in mapping:
        try:
            _map_kind(column)
        except (KeyError, DatasetError):
            known = ("pwm_a", "skin_a", *CURVATURE_MAP, *META_MAP)
            raise ImportTableError(
                f"--map: unknown column {column!r}{_did_you_mean(column, known)} (columns: "
                "pwm_X and skin_X for any letter or name X, curvature_rad, curvature_deg, "
                f"{', '.join(META_MAP)}; other channels: --input, --sensor, --target)"
            ) from None
    if all(c in mapping for c in CURVATURE_MAP):
        raise ImportTableError("--map: map curvature_rad or curvature_deg, not both")


def _did_you_mean(name: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True)
class ImportSettings(SplitSettings):
    """How to import tables (and split them: :class:`~skinlearn.data.build.SplitSettings`).

    Attributes:
        mapping: ``--map``: a recording's column name (or t_s, session, valid) → source field.
        rate_hz: the rows' sampling rate, or the rate to resample to, Hz.
        channels: ``--input``/``--sensor``/``--target`` channels (:class:`ChannelMap`).
        pwm_scale: the source's full-scale PWM value (1 for a duty, 100 for %, 255 for 8-bit).
        drop_first_s: seconds dropped at the start of each session (e.g. a warm-up), s.
        resample: interpolate irregular timestamps onto the ``rate_hz`` grid.
        max_gap_s: the longest interval between samples interpolated across, s.
    """

    mapping: dict[str, str] = field(default_factory=dict)
    rate_hz: float = 0.0
    channels: tuple[ChannelMap, ...] = ()
    pwm_scale: float = 1.0
    drop_first_s: float = 0.0
    resample: bool = False
    max_gap_s: float = MAX_GAP_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ImportTableError(f"--rate must be > 0 Hz, got {self.rate_hz}")
        if not (math.isfinite(self.pwm_scale) and self.pwm_scale > 0):
            raise ImportTableError(f"--pwm-scale must be > 0, got {self.pwm_scale}")
        if not self.drop_first_s >= 0:
            raise ImportTableError(f"--drop-first-s must be >= 0, got {self.drop_first_s}")
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise ImportTableError(f"--max-gap-s must be > 0 s, got {self.max_gap_s}")
        super().__post_init__()
        check_mapping(self.mapping)
        maps = self.channel_maps()
        names = [c.name for c in maps]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ImportTableError(f"channel {', '.join(twice)} is mapped twice")
        missing = [
            what
            for kind, what in (("sensor", "a sensor (--sensor or --map skin_X=FIELD)"),
                               ("target", "a target (--target or --map curvature_deg=FIELD)"))
            if not any(c.kind == kind for c in maps)
        ]  # fmt: skip
        if missing:
            raise ImportTableError(f"nothing mapped to {' and '.join(missing)}")
        if self.resample and "t_s" not in self.mapping:
            raise ImportTableError("--resample needs the time column (--map t_s=FIELD)")
        unmapped = [c for c in FEATURES_BI if c not in names]
        if self.features == "bi" and unmapped:
            raise ImportTableError(
                f"--features bi needs {' and '.join(unmapped)}: nothing is mapped to "
                f"{'them' if len(unmapped) > 1 else 'it'} (--map {unmapped[0]}=FIELD)"
            )

    def channel_maps(self) -> tuple[ChannelMap, ...]:
        """Every channel, ``--map``'s first (inputs, sensors, targets in the order given)."""
        legacy = []
        for column, source in self.mapping.items():
            kind = _map_kind(column)
            if kind is not None:
                name = TARGET if kind[0] == "target" else column
                legacy.append(ChannelMap(name, kind[0], source, kind[1]))
        both = [*legacy, *self.channels]
        return tuple(c for kind in ("input", "sensor", "target") for c in both if c.kind == kind)


@dataclass
class ImportResult:
    folder: Path
    table: pd.DataFrame
    manifest: Manifest
    warnings: list[str] = field(default_factory=list)
    resampled: dict[str, str] = field(default_factory=dict)  # session → what was done


# --------------------------------------------------------------------------------------------
# Reading source tables


class _Source:
    """A source file's fields by name, each a 1-D array (numbers or strings)."""

    def __init__(self, path: Path, fields: dict[str, Any], hint: str = "") -> None:
        self.path, self.fields, self.hint = path, fields, hint

    @property
    def names(self) -> list[str]:
        return [n for n in self.fields if not n.startswith("__")]

    def resolve(self, name: str, column: str) -> str:
        """The field a pattern (``Time*``) names in this file: exactly one must match."""
        if not any(ch in name for ch in "*?[") or name in self.fields:
            return name
        hits = fnmatch.filter(self.names, name)
        if len(hits) != 1:
            raise ImportTableError(
                f"{self.path}: pattern {name!r} for {column} matches "
                f"{', '.join(hits) if hits else 'no field'}: it must match exactly one "
                f"(fields: {', '.join(self.names) or 'none'})"
            )
        return hits[0]

    def get(self, name: str, column: str) -> np.ndarray:
        name = self.resolve(name, column)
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
        raise ImportTableError(
            f"{self.path}: no field {name!r} for {column}{_did_you_mean(name, self.names)}; "
            f"fields: {', '.join(self.names) or 'none'}{self.hint}"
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
        return _Source(path, {str(c).strip(): df[c].to_numpy() for c in df.columns})
    if kind == "parquet":
        try:
            df = pd.read_parquet(path)
        except Exception as e:  # pyarrow raises several types for a damaged file
            raise ImportTableError(f"{path}: not a readable Parquet file ({e})") from e
        return _Source(path, {str(c): df[c].to_numpy() for c in df.columns})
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
            fields.update({f"{name}.{k}": v for k, v in value.items()})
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
    return _Source(path, fields, hint)


# --------------------------------------------------------------------------------------------
# Building the table


def _numeric(src: _Source, field_name: str, column: str, allow_nan: bool) -> np.ndarray:
    field_name = src.resolve(field_name, column)
    raw = src.get(field_name, column)
    if raw.dtype.kind in "biuf":
        values = raw.astype(np.float64)
        bad = np.zeros(len(values), dtype=bool)
    else:
        values = pd.to_numeric(pd.Series(raw), errors="coerce").to_numpy(np.float64)
        text = pd.Series(raw).astype("string").str.strip()
        empty = text.isna() | (text == "") | text.str.lower().isin(["nan", "na", "null"])
        bad = np.isnan(values) & ~empty.to_numpy(bool)
    missing = np.isnan(values) if not allow_nan else np.zeros(len(values), dtype=bool)
    for rows, says in (
        (bad, "is not numeric: row {row} is {value} ({n} such rows)"),
        (np.isinf(values), "is {value} at row {row} ({n} such rows): values must be finite"),
        (
            missing,
            "is NaN at row {row} ({n} missing values): inputs and sensors must be present at "
            "every sample",
        ),
    ):
        if rows.any():
            i = int(np.argmax(rows))
            # the value as the file has it: inf, not numpy's np.float64(inf)
            value = raw[i].item() if isinstance(raw[i], np.generic) else raw[i]
            says = says.format(row=i + 1, value=repr(value), n=int(rows.sum()))
            raise ImportTableError(f"{src.path}: field {field_name!r} ({column}) {says}")
    return values


def check_target_unit(src: _Source, cm: ChannelMap, values: np.ndarray, warn: list[str]) -> None:
    """A target mapped as rad within ±2π, field names that say a unit agree with the mapping,
    and a warning for a target in deg that never leaves ±2π° (radians?)."""
    field_name = src.resolve(cm.field, cm.name).lower()
    finite = values[np.isfinite(values)]
    peak = float(np.max(np.abs(finite))) if len(finite) else 0.0
    fix = f"{cm.name}:{'deg' if cm.unit == 'rad' else 'rad'}={cm.field}"
    says, other = (_SAYS_DEG, "degrees") if cm.unit == "rad" else (_SAYS_RAD, "radians")
    if says.search(field_name):
        raise ImportTableError(
            f"{src.path}: field {cm.field!r} ({cm.name}) is mapped as {cm.unit} but its name "
            f"says {other}; map it as {fix}"
        )
    if cm.unit == "rad" and peak > 2 * math.pi:
        i = int(np.nanargmax(np.abs(values)))
        raise ImportTableError(
            f"{src.path}: field {cm.field!r} ({cm.name}, mapped as rad) reaches "
            f"{values[i]:g} at row {i + 1}: beyond ±2π rad, so not radians (degrees? map it "
            f"as {fix})"
        )
    if cm.unit == "deg" and 0 < peak <= 2 * math.pi:
        warn.append(
            f"{src.path}: field {cm.field!r} ({cm.name}, mapped as deg) stays within "
            f"±{peak:.3g}°: if it is in radians, map it as {fix}"
        )


@dataclass
class _Part:
    """One session of one source: its rows (``t_s``, channels, ``valid``)."""

    sid: str
    path: Path
    value: str | None  # the session column's value
    rows: pd.DataFrame
    note: str = ""


def resample(
    t_s: np.ndarray,
    columns: dict[str, np.ndarray],
    targets: Sequence[str],
    valid: np.ndarray,
    rate_hz: float,
    max_gap_s: float,
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Interpolate samples at increasing times ``t_s`` onto t₀ + k / ``rate_hz``.

    Inputs and sensors: linear interpolation between the bracketing samples when they are at
    most ``max_gap_s`` apart, else the last sample before the gap (held, the row invalid).
    Targets: linear interpolation between bracketing *valid* samples at most ``max_gap_s``
    apart (:func:`skinlearn.data.build.interpolate_valid`), NaN (invalid) elsewhere. Returns
    the grid times (from 0), the columns and the valid mask."""
    t_ns = np.round((t_s - t_s[0]) * 1e9).astype(np.int64)
    n = math.floor(float(t_ns[-1]) * 1e-9 * rate_hz + 1e-9) + 1
    grid_ns = np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    gap_ns = round(max_gap_s * 1e9)
    last = np.searchsorted(t_ns, grid_ns, side="right") - 1  # the sample at or before
    out: dict[str, np.ndarray] = {}
    covered = np.ones(n, dtype=bool)
    for name, v in columns.items():
        if name in targets:
            keep = valid & np.isfinite(v)
            out[name], hit = interpolate_valid(grid_ns, t_ns[keep], v[keep], gap_ns)
        else:
            y, hit = interpolate_valid(grid_ns, t_ns, v, gap_ns)
            out[name] = np.where(hit, y, v[last])
        covered &= hit
    return grid_ns * 1e-9, out, covered


def source_parts(src: _Source, cfg: ImportSettings, warn: list[str]) -> list[_Part]:
    """The sessions of one source (see the module docstring)."""
    m = cfg.mapping
    maps = cfg.channel_maps()
    raw = {cm.name: _numeric(src, cm.field, cm.name, cm.kind == "target") for cm in maps}
    cols: dict[str, np.ndarray] = {}
    for cm in maps:  # each field is read (and checked) before any is converted
        values = raw[cm.name]
        if cm.kind == "target":
            check_target_unit(src, cm, values, warn)
            values = np.radians(values) if cm.unit == "deg" else values
        elif cm.unit == DUTY:
            values = values / cfg.pwm_scale
            lo, hi = float(values.min()), float(values.max())
            if lo < 0 or hi > 1 + 1e-9:
                hint = f"; pass --pwm-scale {_guess_scale(hi)}" if hi > 1 else ""
                raise ImportTableError(
                    f"{src.path}: {cm.name} ({cm.field}) ranges {lo:g} … {hi:g} after dividing "
                    f"by --pwm-scale {cfg.pwm_scale:g}: a duty must be within [0, 1]{hint}"
                )
        cols[cm.name] = values
    targets = [cm.name for cm in maps if cm.kind == "target"]
    valid = np.all([np.isfinite(cols[t]) for t in targets], axis=0)
    if "valid" in m:
        flag = src.get(m["valid"], "valid")
        if flag.dtype.kind == "b":
            valid &= flag
        else:
            valid &= np.nan_to_num(_numeric(src, m["valid"], "valid", True), nan=0.0) != 0
    t_all = _numeric(src, m["t_s"], "t_s", allow_nan=False) if "t_s" in m else None
    session = src.get(m["session"], "session").astype(str) if "session" in m else None
    n = {k: len(v) for k, v in {**cols, "t_s": t_all, "session": session}.items() if v is not None}
    if len(set(n.values())) > 1:
        raise ImportTableError(f"{src.path}: mapped fields differ in length: {n}")
    rows = len(valid)
    if rows == 0:
        raise ImportTableError(f"{src.path}: no rows")
    groups: list[tuple[str, str | None, np.ndarray]]
    if session is None:
        groups = [(src.path.stem, None, np.arange(rows))]
    else:
        labels = list(dict.fromkeys(session.tolist()))  # in order of first appearance
        groups = [(f"{src.path.stem}-{v}", v, np.flatnonzero(session == v)) for v in labels]
    out = []
    for sid, value, idx in groups:
        part = {k: v[idx] for k, v in cols.items()}
        ok = valid[idx]
        note = ""
        if t_all is not None:
            t, part, ok, note = _timed(src, sid, t_all[idx], idx, part, targets, ok, cfg, warn)
        else:
            t = np.arange(len(idx)) / cfg.rate_hz
        masked = {name: np.where(ok, part[name], np.nan) for name in targets}
        df = pd.DataFrame({"t_s": t, **part, **masked, "valid": ok})
        if cfg.drop_first_s > 0:
            df = df.loc[df["t_s"] >= cfg.drop_first_s - 1e-9].reset_index(drop=True)
        bad = int((~df["valid"]).sum())
        if bad > 0.2 * len(df):
            hint = " (a longer --max-gap-s interpolates across more)" if cfg.resample else ""
            warn.append(
                f"{src.path}: session {sid}: {bad:,} of {len(df):,} rows "
                f"({100 * bad / len(df):.0f} %) have no ground truth{hint}"
            )
        if len(df):
            out.append(_Part(sid, src.path, value, df, note))
        else:
            warn.append(f"{src.path}: session {sid}: no rows after --drop-first-s")
    return out


def _timed(
    src: _Source,
    sid: str,
    t: np.ndarray,
    idx: np.ndarray,
    part: dict[str, np.ndarray],
    targets: list[str],
    ok: np.ndarray,
    cfg: ImportSettings,
    warn: list[str],
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, str]:
    """Check a session's time column; resample it onto the ``--rate`` grid if asked."""
    field_name = src.resolve(cfg.mapping["t_s"], "t_s")
    period = 1.0 / cfg.rate_hz
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0))
        raise ImportTableError(
            f"{src.path}: session {sid}: time ({field_name}) does not increase at row "
            f"{idx[i + 1] + 1} ({t[i]:.6g} s, then {t[i + 1]:.6g} s)"
        )
    median = float(np.median(dt)) if len(dt) else period
    steps = f"steps by {median:.6g} s, i.e. {1 / median:.4g} Hz" if len(dt) else "has one row"
    spread = f"median; steps {float(dt.min()):.3g}–{float(dt.max()):.3g} s" if len(dt) else ""
    if cfg.resample:
        if len(dt) and cfg.rate_hz > 2.0 / median:
            raise ImportTableError(
                f"{src.path}: session {sid}: time ({field_name}) {steps} ({spread}): --rate "
                f"{cfg.rate_hz:g} Hz is more than twice that, resampling would invent samples"
            )
        grid, part, covered = resample(t, part, targets, ok, cfg.rate_hz, cfg.max_gap_s)
        gaps = int((~covered).sum())
        note = (
            f"{len(t):,} samples ({steps}, {spread}) resampled to {len(grid):,} ticks at "
            f"{cfg.rate_hz:g} Hz; {gaps:,} inside gaps > {cfg.max_gap_s:g} s (invalid)"
        )
        return grid, part, covered, note
    if len(dt) and not math.isclose(median, period, rel_tol=0.02):
        raise ImportTableError(
            f"{src.path}: session {sid}: time ({field_name}) {steps}, not --rate "
            f"{cfg.rate_hz:g} Hz ({spread}; pass --resample to interpolate onto the --rate grid)"
        )
    gaps = int((dt > 1.5 * period).sum())
    if gaps:
        warn.append(
            f"{src.path}: session {sid}: {gaps} gaps in the time column (--resample marks "
            f"ticks in gaps > --max-gap-s invalid)"
        )
    return t - t[0], part, ok, ""


def _guess_scale(hi: float) -> str:
    return next((str(scale) for scale in (100, 255, 1023, 4095, 65535) if hi <= scale), "MAX")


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
    sessions: list[_Part] = []
    digests: dict[Path, str] = {}
    fields: dict[str, dict[str, str]] = {}
    maps = cfg.channel_maps()
    for p in map(Path, paths):
        src = read_source(p)
        digests[p] = hashlib.sha256(p.read_bytes()).hexdigest()
        fields[str(p)] = {cm.name: src.resolve(cm.field, cm.name) for cm in maps}
        for part in source_parts(src, cfg, warn):
            if any(part.sid == s.sid for s in sessions):
                raise ImportTableError(f"two sessions named {part.sid!r} (rename one of the files)")
            sessions.append(part)
    if not sessions:
        raise ImportTableError("no rows left to import")
    sids = [s.sid for s in sessions]
    is_test = match_test([(s.sid, s.path) for s in sessions], cfg.test, [s.value for s in sessions])
    table = finish_table([s.rows for s in sessions], sids, is_test, cfg.fractions, cfg.test_last)
    counts, invalid_by_split = split_counts(table)
    channels = tuple(
        Channel(
            cm.name, cm.kind, RAD if cm.kind == "target" else cm.unit, f"{cm.field} [{cm.unit}]"
        )
        for cm in maps
    )
    features = choose_features(table, cfg.features, str(out), channels)
    unused = [cm for cm in maps if cm.kind != "target" and cm.name not in features]
    if unused:
        if cfg.features == "auto":
            b_idle = any(c.name == "pwm_b" for c in unused)
            why = "compartment B is never driven" if b_idle else "constant throughout"
        else:
            why = f"--features {cfg.features}"
        warn.append(
            f"{', '.join(f'{c.name} ({c.field})' for c in unused)}: mapped and kept in the "
            f"table, but not a model input ({why}; features {', '.join(features)})"
        )
    resampled = {s.sid: s.note for s in sessions if s.note}
    manifest = Manifest(
        name=cfg.name or out.name,
        rate_hz=cfg.rate_hz,
        features=features,
        target=next(c.name for c in channels if c.kind == "target"),
        channels=channels,
        counts=counts,
        invalid=int((~table["valid"]).sum()),
        sources=tuple(
            SourceFile(str(s.path), digests[s.path], s.sid, len(s.rows)) for s in sessions
        ),
        settings={
            "builder": "skinlearn.data.importer",
            "map": dict(cfg.mapping),
            "channels": [dataclasses.asdict(cm) for cm in maps],
            "fields": fields,
            "pwm_scale": cfg.pwm_scale,
            "drop_first_s": cfg.drop_first_s,
            "fractions": list(cfg.fractions),
            "test_last": cfg.test_last,
            "test_sessions": [sid for sid, t in zip(sids, is_test, strict=True) if t],
            "invalid_by_split": invalid_by_split,
            "time": (
                f"resampled to {cfg.rate_hz:g} Hz (linear; gaps > {cfg.max_gap_s:g} s invalid)"
                if cfg.resample
                else "t_s from the mapped time column"
                if "t_s" in cfg.mapping
                else "row / rate_hz"
            ),
            "resampled": resampled,
            "warnings": warn,
        },
    )
    write_dataset(out, table, manifest)
    return ImportResult(
        folder=out, table=table, manifest=manifest, warnings=warn, resampled=resampled
    )

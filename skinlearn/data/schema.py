"""The training-table format: one Parquet row per control tick, plus manifest.json.

A dataset folder (``data/NAME/``) holds ``ticks.parquet`` and ``manifest.json``. Columns:

============== ========= ==========================================================
column          type      meaning
============== ========= ==========================================================
session         string    session id (the MCAP file's stem, or the imported file's)
t_s             float64   tick time since the session's first tick, s
*input* …       float32   one column per actuation input (a recorded compartment's
                          ``pwm_<c>``: the duty in force, [0, 1]; an import's
                          ``--input``: any unit, e.g. kPa or mL); none for a
                          sensor-only recording
*sensor* …      float32   one column per sensor channel (a skin's ``skin_<s>``: raw
                          ADC counts of the newest frame; an import's ``--sensor``:
                          any unit, e.g. V)
*target* …      float64   one or more ground-truth columns, rad (the first is
                          ``curvature_rad`` for a recording, base to tip; an n-segment
                          recording adds each segment's ``curvature_rad1`` …
                          ``curvature_rad<n>``; NaN where ``valid`` is false)
valid           bool      false where a ground truth is missing (tracking lost longer
                          than the alignment threshold, a gap in an import) or the
                          sensor reading is stale; such rows are kept for the sequence
                          but never trained on or scored
split           string    "train", "alpha", "beta" or "test"
============== ========= ==========================================================

Which columns a dataset has, what kind each is and its unit is the manifest's ``channels``
(:class:`Channel`). Rows are in time order within each session and sessions are contiguous.
The manifest (:class:`Manifest`) also records the sources, the rate, the feature names a model
should take (input and sensor channels, in model-input order), the target a model is trained
on (``target``, the first target by default; several, comma-separated, for a model with one
output each: an n-segment recording's ``curvature_rad1,…,curvature_rad<n>``), counts per
split and the alignment settings; its SHA-256 identifies the dataset in every model trained on it.

Version 1 manifests (before named channels) have no ``channels``: their table has the fixed
columns ``pwm_a, pwm_b, skin_a, skin_b, curvature_rad`` (:data:`LEGACY_CHANNELS`), which is
what :meth:`Manifest.from_json` fills in, so those datasets read unchanged.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

TABLE_FILE = "ticks.parquet"
MANIFEST_FILE = "manifest.json"
SPLITS = ("train", "alpha", "beta", "test")
FEATURES_UNI = ("pwm_a", "skin_a")
FEATURES_BI = ("pwm_a", "pwm_b", "skin_a", "skin_b")
TARGET = "curvature_rad"
#: Columns every table has besides its channels.
META_COLUMNS = ("session", "t_s", "valid", "split")
VERSION = 2

ChannelKind = Literal["input", "sensor", "target"]
KINDS: tuple[ChannelKind, ...] = ("input", "sensor", "target")
#: The units of a skinlearn recording's channels.
DUTY = "duty"
ADC = "ADC counts"
RAD = "rad"
_NAME = re.compile(r"[a-z][a-z0-9_]{0,47}")


class DatasetError(ValueError):
    """A dataset folder or its contents are malformed; the message names the file."""


@dataclass(frozen=True)
class Channel:
    """One column of the table: its name, what it is and its unit.

    Attributes:
        name: the column (lower case letters, digits and ``_``, starting with a letter).
        kind: ``input`` (actuation: a duty, a pressure, a volume …), ``sensor`` or
            ``target`` (ground truth, always rad in the table).
        unit: the column's unit as stored (``duty`` is a PWM duty in [0, 1]; ``ADC counts``
            the skin board's raw counts; targets ``rad``).
        source: where it came from (an imported file's field, a rig's skin channel), and
            the source's unit where it was converted (``Angle [deg]``).
    """

    name: str
    kind: ChannelKind
    unit: str
    source: str = ""

    def __post_init__(self) -> None:
        check_channel_name(self.name)
        if self.kind not in KINDS:
            raise DatasetError(f"channel {self.name}: kind {self.kind!r} is not one of {KINDS}")
        if self.kind == "target" and self.unit != RAD:
            raise DatasetError(f"channel {self.name}: a target is stored in rad, not {self.unit}")
        if not self.unit.strip():
            raise DatasetError(f"channel {self.name}: no unit")


def check_channel_name(name: str) -> str:
    """A channel name must be a plain lower-case identifier and not a meta column."""
    if not _NAME.fullmatch(name):
        raise DatasetError(
            f"channel name {name!r}: use lower-case letters, digits and _ (starting with a "
            "letter, at most 48 characters)"
        )
    if name in META_COLUMNS:
        raise DatasetError(f"channel name {name!r} is reserved (columns {', '.join(META_COLUMNS)})")
    return name


#: The fixed columns of version 1 datasets (and of a two-skin, two-compartment recording).
LEGACY_CHANNELS = (
    Channel("pwm_a", "input", DUTY),
    Channel("pwm_b", "input", DUTY),
    Channel("skin_a", "sensor", ADC),
    Channel("skin_b", "sensor", ADC),
    Channel(TARGET, "target", RAD),
)


def default_unit(name: str) -> str:
    """The unit a skinlearn recording gives a feature name: ``pwm_*`` duty, ``skin_*`` ADC
    counts (what models trained before named channels carry no units for)."""
    if name.startswith("pwm_"):
        return DUTY
    if name.startswith("skin_"):
        return ADC
    return "?"


@dataclass(frozen=True)
class SourceFile:
    path: str
    sha256: str
    session: str
    ticks: int


@dataclass(frozen=True)
class Manifest:
    """What a dataset is and how it was made (``manifest.json``)."""

    name: str
    rate_hz: float
    features: tuple[str, ...]
    target: str = TARGET
    counts: dict[str, int] = field(default_factory=dict)
    invalid: int = 0
    sources: tuple[SourceFile, ...] = ()
    settings: dict[str, Any] = field(default_factory=dict)
    channels: tuple[Channel, ...] = LEGACY_CHANNELS
    version: int = VERSION

    def __post_init__(self) -> None:
        names = [c.name for c in self.channels]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise DatasetError(f"manifest {self.name}: channel(s) {', '.join(twice)} twice")
        if not self.targets:
            raise DatasetError(f"manifest {self.name}: no target channel")
        wrong = [t for t in self.outputs if t not in self.targets]
        if wrong or not self.outputs or len(set(self.outputs)) != len(self.outputs):
            raise DatasetError(
                f"manifest {self.name}: target {self.target!r} is not one or more distinct "
                f"target channels ({', '.join(self.targets)})"
            )
        usable = set(self.inputs) | set(self.sensors)
        unknown = [f for f in self.features if f not in usable]
        if unknown:
            raise DatasetError(
                f"manifest {self.name}: features {', '.join(unknown)} are not input or sensor "
                f"channels ({', '.join(c for c in names if c in usable) or 'none'})"
            )

    def _of(self, kind: ChannelKind) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels if c.kind == kind)

    @property
    def inputs(self) -> tuple[str, ...]:
        return self._of("input")

    @property
    def sensors(self) -> tuple[str, ...]:
        return self._of("sensor")

    @property
    def targets(self) -> tuple[str, ...]:
        return self._of("target")

    @property
    def outputs(self) -> tuple[str, ...]:
        """The target channels a model trained on this dataset outputs, in order: ``target``
        split at commas (one for a single segment, ``curvature_rad1,curvature_rad2`` for a
        model with one output per segment)."""
        return tuple(t.strip() for t in self.target.split(","))

    def channel(self, name: str) -> Channel:
        for c in self.channels:
            if c.name == name:
                return c
        raise DatasetError(f"manifest {self.name}: no channel {name!r}")

    def units(self, names: tuple[str, ...] | None = None) -> dict[str, str]:
        """Channel name → unit (of ``names``, default every channel)."""
        return {c.name: c.unit for c in self.channels if names is None or c.name in names}

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str = MANIFEST_FILE) -> Manifest:
        """Parse a manifest; a version 1 one (no ``channels``) gets :data:`LEGACY_CHANNELS`."""
        try:
            data = json.loads(text)
            data["features"] = tuple(data["features"])
            data["sources"] = tuple(SourceFile(**s) for s in data.get("sources", ()))
            if "channels" in data:
                data["channels"] = tuple(Channel(**c) for c in data["channels"])
            else:
                data["channels"] = LEGACY_CHANNELS
            return cls(**data)
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise DatasetError(f"{where}: not a skinlearn manifest ({e})") from e
        except DatasetError as e:
            raise DatasetError(f"{where}: {e}") from e


def manifest_hash(folder: str | Path) -> str:
    """SHA-256 of a dataset's manifest.json bytes: the dataset's identity in model artifacts."""
    return hashlib.sha256((Path(folder) / MANIFEST_FILE).read_bytes()).hexdigest()

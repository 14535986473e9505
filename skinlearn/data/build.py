"""Build a training table from session files: decode, align on the tick timeline, split.

Three stages, each a pure function, joined by :func:`build_dataset` (each rule and the
reasoning behind it: ``docs/dataset.md``):

1. **Decode** (:func:`read_streams`): the file is read once into memory and walked by the
   session-file reader (:mod:`skinlearn.record.reader`: a damaged record is skipped and
   reading resumed at the next valid one, a truncated file yields every complete chunk);
   only the messages on :data:`BUILD_TOPICS` are kept, recognised by channel id, and each
   topic is decoded in bulk (the all-integer ``/tick`` and ``/skin`` by one numpy parse,
   :func:`parse_int_objects`; the others by one ``json.loads`` over a joined array). An
   empty file, a file that is not MCAP and a file without ticks, skin or motion capture
   raise :class:`BuildError`; what was skipped or cut short is a warning each.
2. **Align** (:func:`align_session`, vectorised with ``numpy.searchsorted``): one row per
   ``/tick`` after the warm-up (the ``warmup_end`` event, else the session metadata's
   ``warmup_end_s``); ticks that had read no skin frame yet are dropped.

   - ``t_s``: the tick's *scheduled* time since the session's first tick, s;
   - ``pwm_<c>``, ``skin_<s>``: the train/deploy contract (:mod:`skinlearn.record.contract`):
     tick k−1's ``/pwm`` duty (0 before any) and the ``/skin`` frame ``/tick``'s
     ``skin_seq`` names, in ADC counts, mapped by the ``/skin`` channel's ``channels``
     metadata; one lost with a damaged record is replaced by the newest earlier one, and
     the row is invalid;
   - ``curvature_rad``: the valid ``/curvature`` frames, each at its pose time
     ``log_time − latency_s``, linearly interpolated to the tick's ``log_time``; NaN and
     invalid where no frames bracket it or the brackets are more than ``max_gap_s`` apart;
   - ``valid``: false as above, or where the skin frame is more than ``max_skin_age_s``
     older than the tick.
3. **Split** (:func:`assign_splits`): within each session contiguous train → α → β blocks
   with exact totals (:func:`split_blocks`), or a chronological hold-out
   (:func:`chronological_labels`); sessions named in ``test`` are held out whole.
"""

from __future__ import annotations

import gc
import hashlib
import itertools
import json
import math
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from skinlearn.data.schema import (
    ADC,
    DUTY,
    FEATURES_BI,
    FEATURES_UNI,
    MANIFEST_FILE,
    RAD,
    SPLITS,
    TARGET,
    Channel,
    DatasetError,
    Manifest,
    SourceFile,
)
from skinlearn.data.table import write_dataset
from skinlearn.record import contract
from skinlearn.record import schema as rec
from skinlearn.record.reader import Damage, McapRead, SessionFileError, read_bytes, scan_mcap

#: The topics a build reads; every other channel is skipped by id without being decoded.
BUILD_TOPICS = (rec.TICK.name, rec.PWM.name, rec.SKIN.name, rec.CURVATURE.name, rec.EVENTS.name)
#: Read as well, and decoded only for a rig of n > 1 segments: the mocap frames, whose ring
#: bodies give each segment's curvature (``curvature_rad1`` … ``curvature_rad<n>``).
SEGMENT_TOPIC = rec.MOCAP.name

SplitFractions = tuple[float, float, float]
#: ``auto``, ``uni``, ``bi``, ``all`` or a comma-separated list of channel names.
FeatureChoice = str
FEATURE_PRESETS = ("auto", "uni", "bi", "all")


class BuildError(DatasetError):
    """A session file cannot be built into a dataset; the message names the file."""


class DatasetWarning(UserWarning):
    """Something in the input was used only in part (a truncated file, a skipped session)."""


# --------------------------------------------------------------------------------------------
# Settings and results


@dataclass(frozen=True)
class SplitSettings:
    """How a build or an import splits, names and writes its dataset.

    Attributes:
        fractions: (train, α, β) shares of the non-test ticks; each ≥ 0, summing to 1.
        test: sessions held out whole as ``split="test"``, by session id (file stem), file
            name or path (or an import's session column's value).
        test_last: a chronological hold-out: the last share of the whole recording (the
            non-test sessions in order) is ``split="test"``, and ``fractions`` are shares of
            the whole too, summing to 1 − ``test_last`` (see :func:`chronological_labels`).
        features: the model inputs written to the manifest: ``auto``, ``uni``, ``bi``,
            ``all`` or a list (:func:`choose_features`).
        name: the dataset's name in the manifest (default: the output folder's name).
        overwrite: replace an existing dataset in the output folder.
    """

    fractions: SplitFractions = (0.70, 0.15, 0.15)
    test: tuple[str, ...] = ()
    test_last: float = 0.0
    features: FeatureChoice = "auto"
    name: str = ""
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_fractions(self.fractions, self.test_last)
        check_feature_choice(self.features)


@dataclass(frozen=True)
class BuildSettings(SplitSettings):
    """How to build a dataset (and split it: :class:`SplitSettings`).

    Attributes:
        max_gap_s: the longest interval (s, between pose times) across which the curvature is
            interpolated; ticks inside a longer gap between valid frames are invalid.
        max_skin_age_s: a tick whose newest skin frame is older than this (s) is invalid.
        drop_warmup: drop the ticks of the warm-up cycles.
    """

    max_gap_s: float = 0.1
    max_skin_age_s: float = 0.1
    drop_warmup: bool = True

    def __post_init__(self) -> None:
        if not self.max_gap_s > 0:
            raise BuildError(f"max_gap_s must be > 0 s, got {self.max_gap_s}")
        if not self.max_skin_age_s > 0:
            raise BuildError(f"max_skin_age_s must be > 0 s, got {self.max_skin_age_s}")
        super().__post_init__()

    def alignment(self) -> dict[str, Any]:
        """The alignment rules and thresholds, as stored in the manifest."""
        return {
            "max_gap_s": self.max_gap_s,
            "max_skin_age_s": self.max_skin_age_s,
            "drop_warmup": self.drop_warmup,
            "time": "t_s = /tick scheduled_ns - first tick's, s",
            "pwm": "tick k-1's /pwm command (skinlearn.record.contract), 0 before any",
            "skin": "the /skin frame /tick's skin_seq names (the newest the tick read)",
            "curvature": "linear interpolation of valid /curvature frames at log_time - "
            "latency_s to the tick's log_time; invalid across gaps > max_gap_s",
        }


@dataclass
class SessionStreams:
    """The decoded streams of one session file (all times int64 ns on the host clock).

    Attributes:
        tick, tick_log_ns, tick_scheduled_ns, tick_skin_seq: ``/tick`` number, when it ran,
            when it was due, and the sequence number of the newest skin frame it read (−1:
            none yet).
        pwm_tick, pwm_duty: ``/pwm`` commands: the tick that sent them, duty [0, 1] per
            compartment (columns in ``compartments`` order).
        skin_log_ns, skin_seq, skin_adc: ``/skin`` receive times, sequence numbers (u16) and
            raw ADC counts (columns in ``skin_channels`` order).
        curv_log_ns, curv_rad, curv_valid, curv_latency_s: ``/curvature`` receive times, the
            degree of curvature (rad; NaN where null), the tracking-valid flag, and the mocap
            latency (s; 0 where the source gave none).
        seg_log_ns, seg_rad, seg_valid, seg_latency_s: for a rig of n > 1 segments (its
            metadata's ring ``bodies``), each ``/mocap`` frame's receive time, every segment's
            curvature from consecutive ring bodies (F × n, rad), whether every ring body was
            tracked, and the latency; empty (n = 0 columns) for one segment.
        events: ``/events`` as (log_time ns, kind, message).
        complete: the file was finished; otherwise ``ending`` says where reading stopped.
        damage: the damaged records the reader skipped (:class:`~skinlearn.record.reader.
            Damage`); ``problem``: both, one line each joined by "; " ("" for a sound file).
        messages: every message record in the part that was read; ``decoded``: those on the
            build's topics.
    """

    path: Path
    session: str
    sha256: str
    complete: bool
    problem: str
    ending: str
    damage: list[Damage]
    rate_hz: float
    warmup_end_s: float
    skin_channels: tuple[str, ...]
    compartments: tuple[str, ...]
    tick: np.ndarray
    tick_log_ns: np.ndarray
    tick_scheduled_ns: np.ndarray
    tick_skin_seq: np.ndarray
    pwm_tick: np.ndarray
    pwm_duty: np.ndarray
    skin_log_ns: np.ndarray
    skin_seq: np.ndarray
    skin_adc: np.ndarray
    curv_log_ns: np.ndarray
    curv_rad: np.ndarray
    curv_valid: np.ndarray
    curv_latency_s: np.ndarray
    events: list[tuple[int, str, str]]
    messages: int
    decoded: int
    chunks: int
    notes: list[str] = field(default_factory=list)
    seg_log_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    seg_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    seg_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    seg_latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def segments(self) -> int:
        """Segments with a curvature of their own (0: one segment, base to tip only)."""
        return int(self.seg_rad.shape[1])


@dataclass
class SessionReport:
    """What a build did with one session (also stored in the manifest's settings)."""

    session: str
    path: str
    sha256: str
    complete: bool
    problem: str
    ticks_read: int
    warmup_dropped: int
    no_skin_dropped: int
    rows: int
    invalid_mocap: int
    invalid_skin: int
    invalid_lost: int
    messages: int
    decoded: int
    duration_s: float
    splits: dict[str, int] = field(default_factory=dict, init=False)

    @property
    def invalid(self) -> int:
        return self.invalid_mocap + self.invalid_skin + self.invalid_lost

    def as_dict(self) -> dict[str, Any]:
        """The manifest's entry: every field but the session id, hash and message counts."""
        d = {k: v for k, v in asdict(self).items() if k not in _NOT_IN_MANIFEST}
        return {**d, "duration_s": round(self.duration_s, 6)}


_NOT_IN_MANIFEST = ("session", "sha256", "messages", "decoded")


@dataclass
class BuildResult:
    """The dataset that was written, and the figures of its build."""

    folder: Path
    table: pd.DataFrame
    manifest: Manifest
    sessions: list[SessionReport]
    warnings: list[str]
    messages: int
    decoded: int
    decode_s: float
    align_s: float
    write_s: float

    @property
    def total_s(self) -> float:
        return self.decode_s + self.align_s + self.write_s


# --------------------------------------------------------------------------------------------
# Decode


def _bulk_json(topic: str, items: list[bytes], where: str) -> list[Any]:
    """Decode a topic's JSON payloads with one ``json.loads`` over a joined array."""
    if not items:
        return []
    try:
        values = json.loads(b"[" + b",".join(items) + b"]")
        if len(values) == len(items):
            return list(values)
    except (json.JSONDecodeError, UnicodeDecodeError):
        pass
    for i, item in enumerate(items):  # find the culprit to name it
        try:
            json.loads(item)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise BuildError(f"{where}: {topic} message #{i} is not valid JSON ({e})") from e
    raise BuildError(f"{where}: {topic} messages do not each hold one JSON value")


_NUMBER_CHARS = b"0123456789-"
_NUMBERS_ONLY = bytes(c if c in _NUMBER_CHARS else 0x20 for c in range(256))


def parse_int_objects(
    items: list[bytes],
) -> tuple[np.ndarray, dict[str, tuple[slice, bool]]] | None:
    """Parse JSON objects whose values are all integers or lists of integers, laid out alike
    (what the ``/tick`` and ``/skin`` encoders write), in bulk with numpy.

    Returns the (messages × numbers) int64 table and, per key, its columns and whether it is
    a list; None where the messages are not of that kind (then decode them with
    ``json.loads``). The result equals JSON decoding: the first message must decode to such
    an object and parse to the same numbers; every message, with its digits and minus signs
    deleted, must read exactly like the first (same keys, order, list lengths, spacing); and
    the count of numbers must be the layout's times the messages.
    """
    if not items:
        return None
    try:
        first = json.loads(items[0])
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(first, dict):
        return None
    layout: dict[str, tuple[slice, bool]] = {}
    flat: list[int] = []
    for key, value in first.items():
        values = value if isinstance(value, list) else [value]
        if not all(type(v) is int for v in values):
            return None
        layout[key] = (slice(len(flat), len(flat) + len(values)), isinstance(value, list))
        flat.extend(values)
    joined = b",".join(items)
    skeleton = items[0].translate(None, _NUMBER_CHARS)
    if not flat or joined.translate(None, _NUMBER_CHARS) != b",".join([skeleton] * len(items)):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (and stops) at text it cannot parse
        try:
            numbers = np.fromstring(joined.translate(_NUMBERS_ONLY), dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if numbers.size != len(flat) * len(items):
        return None
    table = numbers.reshape(len(items), len(flat))
    if table[0].tolist() != flat:
        return None
    return table, layout


def _payloads(raw: McapRead, topic: str) -> tuple[np.ndarray, list[bytes]]:
    """The log times (int64 ns) and undecoded payloads of the messages on ``topic``."""
    s = raw.topic(topic)
    return (s.log_ns, s.data) if s is not None else (np.zeros(0, np.int64), [])


def _decode_fields(topic: str, raw: McapRead, where: str, **dtypes: Any) -> list[np.ndarray]:
    """The named fields of every message on ``topic``, each an array of its dtype (``list``:
    a float64 matrix, one row per message): from :func:`parse_int_objects` where it applies,
    else from one bulk ``json.loads`` (a JSON null becomes NaN in a float field)."""
    items = _payloads(raw, topic)[1]
    parsed = parse_int_objects(items)
    try:
        if parsed is None:
            values = _bulk_json(topic, items, where)
            columns: list[Any] = [[v[name] for v in values] for name in dtypes]
        else:
            table, layout = parsed
            where_in = [layout[name] for name in dtypes]  # (columns, is a list)
            columns = [table[:, c] if is_list else table[:, c.start] for c, is_list in where_in]
    except (KeyError, TypeError) as e:
        raise BuildError(
            f"{where}: {topic} messages lack the field {e} (not a skinlearn session?)"
        ) from e
    return [
        _matrix(topic, column, name, where) if dtype is list else np.asarray(column, dtype)
        for column, (name, dtype) in zip(columns, dtypes.items(), strict=True)
    ]


def _matrix(topic: str, rows: Any, name: str, where: str) -> np.ndarray:
    if not len(rows):
        return np.zeros((0, 0))
    try:
        arr = np.asarray(rows, dtype=np.float64)
    except (ValueError, TypeError) as e:
        raise BuildError(f"{where}: {topic} messages have {name} lists of different lengths") from e
    if arr.ndim != 2:
        raise BuildError(f"{where}: {topic} {name} is not a list of numbers")
    return arr


def _names(value: str | None) -> tuple[str, ...]:
    return tuple(x.strip() for x in value.split(",") if x.strip()) if value else ()


def read_streams(path: str | Path) -> SessionStreams:
    """Read and decode the build's topics of one session file (see the module docstring).

    The cyclic garbage collector is paused meanwhile: decoding allocates ~10⁵ small acyclic
    dicts and lists per file, and the collector's passes over them would cost as much as the
    decoding."""
    path = Path(path)
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        data = read_bytes(path)
        raw = scan_mcap(data, str(path), (*BUILD_TOPICS, SEGMENT_TOPIC))
        return decode_streams(raw, path, hashlib.sha256(data).hexdigest())
    except SessionFileError as e:  # the reader's: an empty file, not MCAP, no such file
        raise BuildError(str(e)) from e
    finally:
        if was_enabled:
            gc.enable()


def decode_streams(raw: McapRead, path: Path, sha256: str) -> SessionStreams:
    """Turn the undecoded messages of the build's topics into arrays, checking what a build
    needs."""
    where = str(path)
    stopped = f" (reading stopped: {raw.ending})" if raw.ending else ""
    if not raw.streams:
        raise BuildError(f"{where}: no skinlearn channels could be read{stopped}")
    notes: list[str] = []
    log_ns = {t: _payloads(raw, t)[0] for t in BUILD_TOPICS}
    channel_metadata = raw.channel_metadata()
    for topic, what in (
        (rec.TICK.name, "no ticks (/tick)"),
        (rec.SKIN.name, "no skin frames (/skin)"),
        (rec.CURVATURE.name, "no motion capture (/curvature): there is no ground truth"),
    ):
        if not len(log_ns[topic]):
            raise BuildError(f"{where}: {what}{stopped}")

    i64, f64 = np.int64, np.float64
    tick, sched, tick_skin_seq = _decode_fields(
        rec.TICK.name, raw, where, tick=i64, scheduled_ns=i64, skin_seq=i64
    )
    pwm_tick, pwm_duty = _decode_fields(rec.PWM.name, raw, where, tick=i64, duty=list)
    skin_seq, skin_adc = _decode_fields(rec.SKIN.name, raw, where, seq=i64, adc=list)
    q, valid, lat = _decode_fields(
        rec.CURVATURE.name, raw, where, curvature_rad=f64, valid=bool, latency_s=f64
    )
    events = _bulk_json(rec.EVENTS.name, _payloads(raw, rec.EVENTS.name)[1], where)

    session_md = raw.session_metadata()
    rig = session_md.get("rig")
    rig = rig if isinstance(rig, dict) else {}
    skin_channels = _names(channel_metadata.get(rec.SKIN.name, {}).get("channels")) or tuple(
        rig.get("skin_channels", ())
    )
    compartments = _names(channel_metadata.get(rec.PWM.name, {}).get("compartments")) or tuple(
        rig.get("compartments", ())
    )
    if not skin_channels:
        raise BuildError(
            f"{where}: the /skin channel does not say which skin each ADC channel reads"
        )
    if skin_adc.shape[1] != len(skin_channels):
        raise BuildError(
            f"{where}: /skin frames hold {skin_adc.shape[1]} ADC values but the channel names "
            f"{len(skin_channels)} skins ({', '.join(skin_channels)})"
        )
    if not compartments:
        compartments = ("A", "B")[: pwm_duty.shape[1]] if pwm_duty.size else ("A", "B")
        notes.append("no compartment names in the file: assumed " + ",".join(compartments))
    if pwm_duty.size and pwm_duty.shape[1] != len(compartments):
        raise BuildError(
            f"{where}: /pwm commands hold {pwm_duty.shape[1]} duties for "
            f"{len(compartments)} compartments"
        )
    if not pwm_duty.size:
        pwm_duty = np.zeros((0, len(compartments)))

    rate = _float_or_nan(session_md.get("rate_hz"))
    if not math.isfinite(rate) or rate <= 0:
        if len(sched) < 2:
            raise BuildError(f"{where}: no rate_hz in the session metadata and too few ticks")
        rate = 1e9 / float(np.median(np.diff(sched)))
        notes.append(f"no rate_hz in the session metadata: {rate:.4g} Hz from the tick times")
    warmup = _float_or_nan(session_md.get("warmup_end_s"))
    no_latency = int(np.isnan(lat).sum())
    if no_latency:
        notes.append(f"{no_latency} mocap frames without latency_s: taken as 0")
    seg = _segment_streams(raw, rig, where)
    return SessionStreams(
        path=path,
        session=path.stem,
        sha256=sha256,
        complete=raw.complete,
        problem="; ".join(raw.problems),
        ending=raw.ending,
        damage=raw.damage,
        rate_hz=rate,
        warmup_end_s=warmup if math.isfinite(warmup) else 0.0,
        skin_channels=skin_channels,
        compartments=compartments,
        tick=tick,
        tick_log_ns=log_ns[rec.TICK.name],
        tick_scheduled_ns=sched,
        tick_skin_seq=tick_skin_seq,
        pwm_tick=pwm_tick,
        pwm_duty=pwm_duty,
        skin_log_ns=log_ns[rec.SKIN.name],
        skin_seq=skin_seq,
        skin_adc=skin_adc,
        curv_log_ns=log_ns[rec.CURVATURE.name],
        curv_rad=q,
        curv_valid=valid,
        curv_latency_s=np.nan_to_num(lat, nan=0.0),
        events=[
            (t, str(e.get("kind", "")), str(e.get("message", "")))
            for t, e in zip(log_ns[rec.EVENTS.name].tolist(), events, strict=True)
            if isinstance(e, dict)
        ],
        messages=raw.messages,
        decoded=sum(map(len, log_ns.values())),
        chunks=raw.chunks,
        notes=notes,
        **seg,
    )


def _segment_streams(raw: McapRead, rig: dict[str, Any], where: str) -> dict[str, np.ndarray]:
    """Each segment's curvature per ``/mocap`` frame, for a rig whose metadata names n + 1 > 2
    ring bodies (``bodies``, base to tip); {} for one segment. A frame where a ring body is
    missing, untracked or not finite is invalid (its curvatures NaN)."""
    bodies = [str(b) for b in rig.get("bodies") or ()]
    if len(bodies) <= 2:
        return {}
    log_ns, items = _payloads(raw, SEGMENT_TOPIC)
    frames = _bulk_json(SEGMENT_TOPIC, items, where)
    quats = np.full((len(frames), len(bodies), 4), np.nan)
    tracked = np.zeros(len(frames), bool)
    latency = np.zeros(len(frames))
    index = {b: i for i, b in enumerate(bodies)}
    for f, frame in enumerate(frames):
        try:
            seen = 0
            for b in frame["bodies"]:
                i = index.get(b["name"])
                if i is not None and b["valid"] and None not in b["orientation"]:
                    quats[f, i] = b["orientation"]
                    seen += 1
            tracked[f] = seen == len(bodies)
            latency[f] = frame.get("latency_s") or 0.0
        except (KeyError, TypeError, ValueError) as e:
            raise BuildError(f"{where}: {SEGMENT_TOPIC} frame #{f} is malformed ({e})") from e
    normal = np.asarray(rig.get("normal_in_base") or (0.0, 0.0, 1.0), dtype=np.float64)
    q = segment_curvatures_np(quats, normal)
    ok = tracked & np.isfinite(q).all(axis=1)
    q[~ok] = np.nan
    return {
        "seg_log_ns": np.asarray(log_ns, dtype=np.int64),
        "seg_rad": q,
        "seg_valid": ok,
        "seg_latency_s": np.nan_to_num(latency, nan=0.0),
    }


def segment_curvatures_np(quats: np.ndarray, normal_in_base: np.ndarray) -> np.ndarray:
    r""":func:`skinlearn.kinematics.segment_curvatures` over many frames at once: ring-body
    orientations (F, n + 1, 4) as (x, y, z, w) → each segment's curvature (F, n) in rad,
    :math:`\theta_i = 2\,\mathrm{atan2}(\mathbf v_i \cdot n, w_i)` of the relative rotation
    :math:`r_i = q_i^{-1} q_{i+1} = (\mathbf v_i, w_i)`, taken with :math:`w_i \ge 0`."""
    a, b = quats[:, :-1], quats[:, 1:]
    av, aw = -a[..., :3], a[..., 3:]  # the conjugate of a
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + np.cross(av, bv)
    w = (aw * bw - (av * bv).sum(-1, keepdims=True))[..., 0]
    s = np.where(w < 0, -1.0, 1.0)
    return 2.0 * np.arctan2(s * (v @ normal_in_base), s * w)


def _float_or_nan(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


# --------------------------------------------------------------------------------------------
# Align


def _sorted_by(keys: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    if len(keys) > 1 and np.any(np.diff(keys) < 0):
        order = np.argsort(keys, kind="stable")
        return (keys[order], *(a[order] for a in arrays))
    return (keys, *arrays)


def interpolate_valid(
    t_ns: np.ndarray, frame_ns: np.ndarray, value: np.ndarray, max_gap_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolate ``value`` (at sorted times ``frame_ns``) to the times ``t_ns``.

    A time is covered when frames bracket it (frame[j−1] ≤ t < frame[j]) no more than
    ``max_gap_ns`` apart, or when it falls exactly on a frame (which then gives the value).
    Returns the values (NaN where not covered) and the covered mask. Times are int64 ns;
    differences are taken in integers before the division, so ns-scale times lose no
    precision.
    """
    out = np.full(len(t_ns), np.nan)
    n = len(frame_ns)
    if n == 0:
        return out, np.zeros(len(t_ns), dtype=bool)
    j = np.searchsorted(frame_ns, t_ns, side="right")
    inside = (j > 0) & (j < n)
    lo = np.clip(j - 1, 0, n - 1)
    hi = np.clip(j, 0, n - 1)
    gap = frame_ns[hi] - frame_ns[lo]
    ok = inside & (gap <= max_gap_ns)
    w = (t_ns[ok] - frame_ns[lo[ok]]) / gap[ok].astype(np.float64)
    out[ok] = value[lo[ok]] + w * (value[hi[ok]] - value[lo[ok]])
    exact = (j > 0) & (frame_ns[lo] == t_ns)
    out[exact] = value[lo[exact]]
    return out, ok | exact


def warmup_end_ns(s: SessionStreams) -> int | None:
    """The log time at which the warm-up ended, or None if the session has none."""
    ends = [t for t, kind, _ in s.events if kind == "warmup_end"]
    if ends:
        return min(ends)
    if s.warmup_end_s > 0 and len(s.tick_scheduled_ns):
        # the recorder's rule: the first tick whose scheduled time is at or past warmup_end_s
        due = s.tick_scheduled_ns - s.tick_scheduled_ns[0] >= round(s.warmup_end_s * 1e9)
        if not due.any():
            return int(s.tick_log_ns.max()) + 1
        return int(s.tick_log_ns[np.argmax(due)])
    return None


def _at_pose_times(
    t_ns: np.ndarray,
    s_log_ns: np.ndarray,
    latency_s: np.ndarray,
    ok: np.ndarray,
    value: np.ndarray,
    max_gap_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interpolate_valid` of the frames where ``ok``, each at its pose time (log time
    − latency)."""
    pose_ns = s_log_ns[ok] - np.round(latency_s[ok] * 1e9).astype(np.int64)
    pose_ns, v = _sorted_by(pose_ns, value[ok])
    return interpolate_valid(t_ns, pose_ns, v, round(max_gap_s * 1e9))


def align_session(s: SessionStreams, cfg: BuildSettings) -> tuple[pd.DataFrame, dict[str, int]]:
    """One row per tick of ``s`` after the warm-up, aligned as the module docstring says
    (without ``session`` and ``split``), and what was dropped (:class:`SessionReport`'s
    counts)."""
    tick, log_ns, sched_ns, skin_seq = _sorted_by(
        s.tick, s.tick_log_ns, s.tick_scheduled_ns, s.tick_skin_seq
    )
    if len(tick) > 1 and np.any(np.diff(tick) == 0):
        raise BuildError(f"{s.path}: the same tick number appears twice in /tick")
    t_s = (sched_ns - sched_ns[0]) * 1e-9

    # The contract (skinlearn.record.contract): tick k−1's command, the frame tick k read.
    duty, duty_known = contract.duty_in_force(tick, s.pwm_tick, s.pwm_duty)
    k = contract.skin_frame_of_tick(skin_seq, log_ns, s.skin_seq, s.skin_log_ns)
    # inputs lost with a damaged record: the newest earlier command or frame, and invalid
    skin_lost = (skin_seq >= 0) & (k < 0)
    if skin_lost.any():
        k[skin_lost] = _newest_before(s.skin_log_ns, log_ns[skin_lost])
    lost = skin_lost | ~duty_known
    has_skin = k >= 0
    skin_ns = s.skin_log_ns[np.maximum(k, 0)]
    stale = has_skin & (log_ns - skin_ns > round(cfg.max_skin_age_s * 1e9))

    # Curvature: valid frames at their pose time, interpolated to when the tick ran; every
    # segment's (n > 1 segments) the same way from the ring bodies' frames.
    ok = s.curv_valid & np.isfinite(s.curv_rad)
    q, covered = _at_pose_times(
        log_ns, s.curv_log_ns, s.curv_latency_s, ok, s.curv_rad, cfg.max_gap_s
    )
    targets = {TARGET: q}
    for i in range(s.segments):
        targets[segment_target(i)], cov_i = _at_pose_times(
            log_ns, s.seg_log_ns, s.seg_latency_s, s.seg_valid, s.seg_rad[:, i], cfg.max_gap_s
        )
        covered &= cov_i

    keep = np.ones(len(tick), dtype=bool)
    end = warmup_end_ns(s) if cfg.drop_warmup else None
    if end is not None:
        keep &= log_ns >= end
    warmup_dropped = int((~keep).sum())
    no_skin = keep & ~has_skin
    keep &= has_skin
    valid = covered & ~stale & ~lost

    names = [
        c.name for c in recording_channels(s.compartments, s.skin_channels) if c.kind != "target"
    ]
    sources = contract.feature_sources(names, s.compartments, s.skin_channels)
    x = contract.feature_matrix(duty[keep], s.skin_adc[k[keep]], sources)
    v = valid[keep]
    cols = {
        "t_s": t_s[keep],
        **{column: x[:, i].astype(np.float32) for i, column in enumerate(names)},
        **{name: np.where(v, qi[keep], np.nan) for name, qi in targets.items()},
        "valid": v,
    }
    return pd.DataFrame(cols), {
        "ticks_read": len(tick),
        "warmup_dropped": warmup_dropped,
        "no_skin_dropped": int(no_skin.sum()),
        "invalid_mocap": int((keep & ~covered).sum()),
        "invalid_skin": int((keep & covered & stale & ~lost).sum()),
        "invalid_lost": int((keep & covered & lost).sum()),
    }


def _newest_before(frame_ns: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """Index of the newest frame received at or before each time (−1: none)."""
    order = np.argsort(frame_ns, kind="stable")
    j = np.searchsorted(frame_ns[order], t_ns, side="right") - 1
    return np.where(j >= 0, order[np.maximum(j, 0)], -1)


# --------------------------------------------------------------------------------------------
# Split


def _exact(x: float) -> Fraction:
    """``x`` as the decimal it was written as (0.15 → 3/20, not the nearest binary double)."""
    return Fraction(Decimal(repr(x)))


def _share(f: float, n: int) -> int:
    """round(f·n), computed exactly and rounded half up."""
    return math.floor(_exact(f) * n + Fraction(1, 2))


def check_fractions(fractions: Sequence[float], test_last: float = 0.0) -> SplitFractions:
    """Check (train, α, β) shares: three numbers ≥ 0, training > 0, summing to 1 — or, with a
    chronological hold-out of ``test_last`` (a share of the whole), to 1 − ``test_last``."""
    if len(fractions) != 3:
        raise BuildError(f"split needs three shares (train, alpha, beta), got {list(fractions)}")
    f = tuple(float(x) for x in fractions)
    if any(not math.isfinite(x) or x < 0 for x in f) or f[0] <= 0:
        raise BuildError(f"split shares must be >= 0 with training > 0, got {list(f)}")
    if not (math.isfinite(test_last) and 0 <= test_last < 1):
        raise BuildError(f"the test share must be in [0, 1), got {test_last}")
    total = sum((_exact(x) for x in f), Fraction(0)) + _exact(test_last)
    if abs(total - 1) > Fraction(1, 10**9):
        shares = [*f, test_last] if test_last else list(f)
        raise BuildError(f"split shares must sum to 1 (100 %), got {shares}")
    return f[0], f[1], f[2]


def parse_split_arg(text: str) -> tuple[SplitFractions, float]:
    """``--split``: ``70/15/15`` (train/α/β of the non-test sessions, each session split in
    proportion) or ``70/7.5/7.5/15`` (train/α/β/test of the whole recording, cut in time
    order over the sessions in order: the last 15 % is the test set); percent summing to 100
    or decimals summing to 1. Returns the (train, α, β) shares and the test share (0 for
    three parts)."""
    parts = text.replace(",", "/").replace(":", "/").split("/")
    try:
        values = [Decimal(p.strip()) for p in parts]
    except ArithmeticError as e:
        raise BuildError(
            f"split {text!r}: expected TRAIN/ALPHA/BETA, e.g. 70/15/15, or "
            "TRAIN/ALPHA/BETA/TEST, e.g. 70/7.5/7.5/15"
        ) from e
    if len(values) not in (3, 4):
        raise BuildError(
            f"split {text!r}: three shares (train/alpha/beta) or four (train/alpha/beta/test)"
        )
    if sum(values) == 100:
        values = [v / 100 for v in values]
    test_last = float(values[3]) if len(values) == 4 else 0.0
    if len(values) == 4 and not test_last > 0:
        raise BuildError(f"split {text!r}: the fourth share (test) must be > 0")
    return check_fractions([float(v) for v in values[:3]], test_last), test_last


def chronological_labels(
    lengths: Sequence[int], fractions: Sequence[float], test_last: float
) -> list[np.ndarray]:
    """Split labels of sessions of ``lengths`` rows as one timeline in their order: the first
    round(f_train·N) rows train, then α, β, and the last round(f_test·N) test, each total
    rounded half up, exactly, over the N rows in all (training takes what rounding leaves)."""
    f = check_fractions(fractions, test_last)
    n = sum(lengths)
    alpha, beta, test = (_share(x, n) for x in (f[1], f[2], test_last))
    train = n - test - alpha - beta
    if train <= 0:
        raise BuildError(f"no training rows left of {n} with split {[*f, test_last]}")
    timeline = _labels([train, alpha, beta, test])
    edges = np.cumsum([0, *lengths])
    return [timeline[a:b] for a, b in itertools.pairwise(edges)]


def _labels(counts: Sequence[int]) -> np.ndarray:
    """A split column: ``counts[i]`` rows of each of :data:`SPLITS` in turn."""
    return np.repeat(np.array(SPLITS[: len(counts)], dtype=object), counts)


def split_totals(n: int, fractions: Sequence[float] = (0.70, 0.15, 0.15)) -> tuple[int, int, int]:
    """(train, α, β) tick counts of ``n`` ticks: α = round(f_α·n), β = round(f_β·n) (half up,
    exact), training the rest. The paper's 115,410 → (80,786, 17,312, 17,312)."""
    f = check_fractions(fractions)
    alpha, beta = _share(f[1], n), _share(f[2], n)
    return n - alpha - beta, alpha, beta


def _largest_remainder(
    quotas: Sequence[Fraction], total: int, capacity: Sequence[int]
) -> list[int]:
    """``total`` shared out: floor(quota) each (at most its capacity), then one more each to
    the largest remainders (ties to the earlier), round after round while any is left."""
    counts = [min(math.floor(q), c) for q, c in zip(quotas, capacity, strict=True)]
    order = sorted(range(len(quotas)), key=lambda i: (-(quotas[i] - math.floor(quotas[i])), i))
    missing = total - sum(counts)
    while missing > 0:
        room = [i for i in order if counts[i] < capacity[i]][:missing]
        if not room:
            raise BuildError(f"cannot place {total} ticks in sessions of {list(capacity)}")
        for i in room:
            counts[i] += 1
        missing -= len(room)
    return counts


def split_blocks(
    lengths: Sequence[int], fractions: Sequence[float] = (0.70, 0.15, 0.15)
) -> list[tuple[int, int, int]]:
    """Per-session (train, α, β) block lengths for sessions of ``lengths`` ticks.

    The totals are :func:`split_totals` of ``sum(lengths)``; each session's α and β are its
    share f·nᵢ rounded down, with the remaining ticks going to the largest remainders (ties
    to the earlier session), so every session contributes to every split in proportion.
    """
    f = check_fractions(fractions)
    _, alpha_total, beta_total = split_totals(sum(lengths), f)
    fa, fb = _exact(f[1]), _exact(f[2])
    alpha = _largest_remainder([fa * n for n in lengths], alpha_total, list(lengths))
    beta = _largest_remainder(
        [fb * n for n in lengths], beta_total, [n - a for n, a in zip(lengths, alpha, strict=True)]
    )
    return [(n - a - b, a, b) for n, a, b in zip(lengths, alpha, beta, strict=True)]


def assign_splits(
    tables: Sequence[pd.DataFrame],
    is_test: Sequence[bool],
    fractions: Sequence[float],
    test_last: float = 0.0,
) -> list[np.ndarray]:
    """Split labels for each session's table (test sessions all ``"test"``): per session
    (:func:`split_blocks`), or with ``test_last`` > 0 in time order over the other sessions
    (:func:`chronological_labels`)."""
    lengths = [len(t) for t, test in zip(tables, is_test, strict=True) if not test]
    if test_last:
        labels = iter(chronological_labels(lengths, fractions, test_last))
    else:
        labels = (_labels(b) for b in split_blocks(lengths, fractions))
    return [
        np.full(len(t), "test", dtype=object) if test else next(labels)
        for t, test in zip(tables, is_test, strict=True)
    ]


def match_test(
    sessions: Sequence[tuple[str, Path]],
    test: Iterable[str],
    values: Sequence[str | None] | None = None,
) -> list[bool]:
    """Which sessions ``test`` names (by session id, file name or path, or — for an import
    with a session column — that column's value, ``values[i]``); unknown names fail."""
    flags = [False] * len(sessions)
    values = values if values is not None else [None] * len(sessions)
    for name in test:
        hits = [
            i
            for i, ((sid, path), value) in enumerate(zip(sessions, values, strict=True))
            if name in (sid, value, path.name, path.stem) or _same_path(name, path)
        ]
        if not hits:
            known = ", ".join(sid for sid, _ in sessions)
            raise BuildError(f"--test {name}: no such session (sessions: {known})")
        for i in hits:
            flags[i] = True
    return flags


def _same_path(name: str, path: Path) -> bool:
    try:
        return Path(name).resolve() == path.resolve()
    except OSError:
        return False


def segment_target(i: int) -> str:
    """The target column of segment ``i`` (0-based) of an n-segment recording:
    ``curvature_rad1`` …, the segment number appended as to its compartments' ``pwm_a1``."""
    return f"{TARGET}{i + 1}"


def recording_channels(
    compartments: Sequence[str], skin_channels: Sequence[str], segments: int = 0
) -> tuple[Channel, ...]:
    """A recording's columns: ``pwm_<c>`` (duty) per compartment, ``skin_<s>`` (ADC counts)
    per skin channel, in the rig's order, then the target ``curvature_rad`` (base to tip)
    and, for ``segments`` = n > 1, every segment's ``curvature_rad1`` … ``curvature_rad<n>``
    (from the ring bodies of ``/mocap``)."""
    return (
        *(Channel(f"pwm_{c.lower()}", "input", DUTY, f"compartment {c}") for c in compartments),
        *(Channel(f"skin_{c.lower()}", "sensor", ADC, f"skin {c}") for c in skin_channels),
        Channel(TARGET, "target", RAD, "/curvature"),
        *(
            Channel(segment_target(i), "target", RAD, f"/mocap ring bodies {i}-{i + 1}")
            for i in range(segments)
        ),
    )


def check_feature_choice(choice: str) -> str:
    """A preset (:data:`FEATURE_PRESETS`) or a comma-separated list of names."""
    if choice in FEATURE_PRESETS or (choice.strip() and "," in choice) or choice.isidentifier():
        return choice
    raise BuildError(
        f"features must be {', '.join(FEATURE_PRESETS)} or a comma-separated list of "
        f"channels, got {choice!r}"
    )


def choose_features(
    table: pd.DataFrame,
    choice: FeatureChoice,
    where: str,
    channels: Sequence[Channel],
) -> tuple[str, ...]:
    """The manifest's feature names of the ``channels``, model-input order: inputs, then
    sensors.

    - ``all``: every input and sensor channel;
    - ``auto``: for the two-compartment, two-skin layout (``pwm_a``, ``pwm_b``, ``skin_a``,
      ``skin_b``) the paper's rule — ``uni`` if compartment B is never commanded, else
      ``bi`` (``pwm_a, pwm_b, skin_a`` without skin B); for any other layout every input that
      varies (a constant one carries nothing) and every sensor;
    - ``uni`` (pwm_a, skin_a), ``bi`` (all four): the paper's two models;
    - ``a,b,c``: those channels, in that order.
    """
    inputs = [c.name for c in channels if c.kind == "input"]
    sensors = [c.name for c in channels if c.kind == "sensor"]
    present = [*inputs, *sensors]
    if choice in ("uni", "bi"):
        want = FEATURES_UNI if choice == "uni" else FEATURES_BI
        lacking = [f for f in want if f not in present]
        if lacking:
            raise BuildError(
                f"{where}: {choice} features need {', '.join(lacking)}, which the recording "
                f"lacks (channels {', '.join(present)}; use --features all or a list)"
            )
        return want
    if choice == "all":
        return tuple(present)
    if choice == "auto":
        paper = set(inputs) <= {"pwm_a", "pwm_b"} and set(sensors) <= {"skin_a", "skin_b"}
        if paper and "pwm_a" in inputs and "skin_a" in sensors:  # the paper's two-skin rule
            uses_b = "pwm_b" in inputs and bool((table["pwm_b"].fillna(0.0) > 0).any())
            if not uses_b:
                return FEATURES_UNI
            if "skin_b" not in sensors:
                return ("pwm_a", "pwm_b", "skin_a")
            return FEATURES_BI
        varies = [c for c in inputs if table[c].nunique(dropna=True) > 1]
        return (*varies, *sensors)
    names = tuple(n.strip() for n in choice.split(",") if n.strip())
    unknown = [n for n in names if n not in present]
    if unknown or len(set(names)) != len(names) or not names:
        raise BuildError(
            f"{where}: --features {choice}: "
            + (f"no channel {', '.join(unknown)}" if unknown else "each channel once")
            + f" (input and sensor channels: {', '.join(present) or 'none'})"
        )
    return names


def split_counts(table: pd.DataFrame) -> tuple[dict[str, int], dict[str, int]]:
    """Rows and invalid rows per split."""
    split = table["split"].to_numpy(object)
    invalid = ~table["valid"].to_numpy(bool)
    counts = {s: int((split == s).sum()) for s in SPLITS}
    bad = {s: int((invalid & (split == s)).sum()) for s in SPLITS}
    return counts, bad


# --------------------------------------------------------------------------------------------
# Build


def expand_inputs(paths: Iterable[str | Path]) -> list[Path]:
    """Input paths, with a directory standing for the ``*.mcap`` files in it (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise BuildError(f"{p}: no .mcap files in this directory")
            out.extend(found)
        else:
            out.append(p)
    if not out:
        raise BuildError("no session files given")
    return out


def _check_compatible(streams: Sequence[SessionStreams]) -> None:
    first = streams[0]
    for s in streams[1:]:
        if not math.isclose(s.rate_hz, first.rate_hz, rel_tol=1e-6):
            raise BuildError(
                f"sessions recorded at different rates: {first.path.name} at "
                f"{first.rate_hz:g} Hz, {s.path.name} at {s.rate_hz:g} Hz (build them separately)"
            )
        if s.segments != first.segments:
            raise BuildError(
                f"sessions of different robots: {first.path.name} has "
                f"{max(first.segments, 1)} segment(s), {s.path.name} {max(s.segments, 1)}"
            )
        for what, a, b in (
            ("skin channels", first.skin_channels, s.skin_channels),
            ("compartments", first.compartments, s.compartments),
        ):
            if set(a) != set(b):
                raise BuildError(
                    f"sessions with different {what}: {first.path.name} has {','.join(a)}, "
                    f"{s.path.name} has {','.join(b) or 'none'}"
                )


def finish_table(
    tables: Sequence[pd.DataFrame],
    sessions: Sequence[str],
    is_test: Sequence[bool],
    fractions: Sequence[float],
    test_last: float = 0.0,
) -> pd.DataFrame:
    """Join per-session tables, adding the ``session`` and ``split`` columns."""
    labels = assign_splits(tables, is_test, fractions, test_last)
    table = pd.concat(tables, ignore_index=True)
    table.insert(0, "session", np.repeat(np.array(sessions, object), [len(t) for t in tables]))
    table["split"] = np.concatenate(labels)
    return table


def build_dataset(
    paths: Iterable[str | Path],
    out: str | Path,
    settings: BuildSettings | None = None,
    on_file: Callable[[int, int, Path], None] | None = None,
    on_warning: Callable[[str], None] | None = None,
) -> BuildResult:
    """Build the dataset folder ``out`` from session files ``paths``.

    ``on_file(done, total, path)`` is called after each file is decoded; ``on_warning``
    receives each warning (default: :func:`warnings.warn` with :class:`DatasetWarning`).
    Raises :class:`BuildError` for input that cannot be built (each message names the file).
    """
    cfg = settings or BuildSettings()
    out = Path(out)
    if (out / MANIFEST_FILE).exists() and not cfg.overwrite:
        raise BuildError(f"{out}: a dataset is already there (use --overwrite to replace it)")
    files = expand_inputs(paths)
    seen: dict[str, Path] = {}
    for p in files:
        if p.stem in seen:
            raise BuildError(f"two sessions named {p.stem!r}: {seen[p.stem]} and {p}")
        seen[p.stem] = p
    is_test = match_test([(p.stem, p) for p in files], cfg.test)
    warn_list: list[str] = []

    def warn(message: str) -> None:
        warn_list.append(message)
        if on_warning is None:
            warnings.warn(message, DatasetWarning, stacklevel=3)
        else:
            on_warning(message)

    t0 = time.perf_counter()
    streams: list[SessionStreams] = []
    by_hash: dict[str, Path] = {}
    for i, p in enumerate(files):
        s = read_streams(p)
        if s.sha256 in by_hash:
            raise BuildError(f"the same recording twice: {by_hash[s.sha256]} and {p}")
        by_hash[s.sha256] = p
        first_ns = int(s.tick_log_ns.min()) if len(s.tick_log_ns) else 0
        for d in s.damage:
            warn(f"{p}: {d.describe(first_ns)}; read on from the next record")
        if not s.complete:
            warn(
                f"{p}: not finished ({s.ending}); using its {s.chunks} complete chunks "
                f"({len(s.tick)} ticks)"
            )
        for note in s.notes:
            warn(f"{p}: {note}")
        streams.append(s)
        if on_file is not None:
            on_file(i + 1, len(files), p)
    _check_compatible(streams)
    t1 = time.perf_counter()

    tables, reports, kept_test, kept_ids = [], [], [], []
    for s, test in zip(streams, is_test, strict=True):
        if not (s.curv_valid & np.isfinite(s.curv_rad)).any():
            raise BuildError(f"{s.path}: no valid motion-capture frame (tracking lost throughout)")
        aligned, counts = align_session(s, cfg)
        rows = len(aligned)
        r = SessionReport(
            session=s.session,
            path=str(s.path),
            sha256=s.sha256,
            complete=s.complete,
            problem=s.problem,
            rows=rows,
            messages=s.messages,
            decoded=s.decoded,
            duration_s=rows / s.rate_hz,
            **counts,
        )
        reports.append(r)
        if r.invalid_lost:
            warn(
                f"{s.path}: {r.invalid_lost} ticks whose skin frame or previous command was lost "
                "with a damaged record are invalid"
            )
        if rows == 0:
            warn(f"{s.path}: no ticks after the warm-up; session left out")
            continue
        if r.invalid > 0.2 * rows:
            warn(
                f"{s.path}: {r.invalid} of {rows} ticks ({100 * r.invalid / rows:.0f} %) have "
                "no ground truth"
            )
        tables.append(aligned)
        kept_test.append(test)
        kept_ids.append(s.session)
    if not tables:
        raise BuildError("no ticks left to build a dataset from")
    if all(kept_test):
        warn("every session is held out for test: no training data")
    table = finish_table(tables, kept_ids, kept_test, cfg.fractions, cfg.test_last)
    for r in reports:
        sub = table.loc[table["session"] == r.session]
        r.splits = {k: int(v) for k, v in sub["split"].value_counts().items()}
    t2 = time.perf_counter()

    counts, invalid_by_split = split_counts(table)
    n_seg = streams[0].segments
    channels = recording_channels(streams[0].compartments, streams[0].skin_channels, n_seg)
    manifest = Manifest(
        name=cfg.name or out.name,
        rate_hz=streams[0].rate_hz,
        features=choose_features(table, cfg.features, str(out), channels),
        target=",".join(segment_target(i) for i in range(n_seg)) if n_seg else TARGET,
        channels=channels,
        counts=counts,
        invalid=int((~table["valid"]).sum()),
        sources=tuple(
            SourceFile(path=r.path, sha256=r.sha256, session=r.session, ticks=r.rows)
            for r in reports
            if r.rows
        ),
        settings={
            **cfg.alignment(),
            "builder": "skinlearn.data.build",
            "fractions": list(cfg.fractions),
            "test_last": cfg.test_last,
            "test_sessions": [sid for sid, t in zip(kept_ids, kept_test, strict=True) if t],
            "invalid_by_split": invalid_by_split,
            "skin_channels": list(streams[0].skin_channels),
            "compartments": list(streams[0].compartments),
            "sessions": {r.session: r.as_dict() for r in reports},
            "warnings": warn_list,
        },
    )
    write_dataset(out, table, manifest)
    t3 = time.perf_counter()
    return BuildResult(
        folder=out,
        table=table,
        manifest=manifest,
        sessions=reports,
        warnings=warn_list,
        messages=sum(s.messages for s in streams),
        decoded=sum(s.decoded for s in streams),
        decode_s=t1 - t0,
        align_s=t2 - t1,
        write_s=t3 - t2,
    )

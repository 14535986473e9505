"""Summarise a dataset folder, and plot a session the way the paper's figures show one.

:func:`dataset_info` gives counts per split and per session, durations (s, rows / rate),
the range of every channel in its unit (the manifest's ``channels``: a duty, ADC counts, V,
mL …; targets in degrees) and the fraction of invalid rows. :func:`plot_session` draws panels
over time — the sensors, the actuation inputs (none for a sensor-only recording) and the
targets in degrees — with the split blocks shaded and invalid ticks marked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skinlearn.data.schema import SPLITS, Channel, DatasetError, Manifest, manifest_hash
from skinlearn.data.table import read_dataset


@dataclass(frozen=True)
class SplitInfo:
    split: str
    rows: int
    invalid: int
    duration_s: float
    sessions: int


@dataclass(frozen=True)
class SessionInfo:
    session: str
    rows: int
    invalid: int
    duration_s: float
    start_s: float
    end_s: float
    splits: dict[str, int]


@dataclass(frozen=True)
class ColumnRange:
    column: str
    unit: str
    low: float
    high: float
    missing: int


@dataclass
class DatasetInfo:
    """What :func:`dataset_info` reports."""

    folder: Path
    manifest: Manifest
    manifest_sha256: str
    rows: int
    invalid: int
    splits: list[SplitInfo] = field(default_factory=list)
    sessions: list[SessionInfo] = field(default_factory=list)
    ranges: list[ColumnRange] = field(default_factory=list)

    @property
    def invalid_fraction(self) -> float:
        return self.invalid / self.rows if self.rows else 0.0

    @property
    def duration_s(self) -> float:
        return self.rows / self.manifest.rate_hz


def _range(values: np.ndarray, c: Channel) -> ColumnRange:
    """A channel's range in its unit; a target's in degrees."""
    values, unit = (np.degrees(values), "deg") if c.kind == "target" else (values, c.unit)
    finite = values[np.isfinite(values)]
    low, high = (float(finite.min()), float(finite.max())) if len(finite) else (math.nan,) * 2
    return ColumnRange(c.name, unit, low, high, len(values) - len(finite))


def dataset_info(folder: str | Path) -> DatasetInfo:
    """Counts, durations, ranges and the invalid fraction of a dataset folder."""
    folder = Path(folder)
    table, manifest = read_dataset(folder)
    rate = manifest.rate_hz
    invalid = ~table["valid"].to_numpy(bool)
    info = DatasetInfo(
        folder=folder,
        manifest=manifest,
        manifest_sha256=manifest_hash(folder),
        rows=len(table),
        invalid=int(invalid.sum()),
    )
    split = table["split"].to_numpy(object)
    for s in SPLITS:
        mask = split == s
        info.splits.append(
            SplitInfo(
                split=s,
                rows=int(mask.sum()),
                invalid=int((mask & invalid).sum()),
                duration_s=float(mask.sum()) / rate,
                sessions=int(table.loc[mask, "session"].nunique()),
            )
        )
    for sid, sub in table.groupby("session", sort=False):
        t = sub["t_s"].to_numpy(float)
        info.sessions.append(
            SessionInfo(
                session=str(sid),
                rows=len(sub),
                invalid=int((~sub["valid"].to_numpy(bool)).sum()),
                duration_s=len(sub) / rate,
                start_s=float(t[0]),
                end_s=float(t[-1]),
                splits={str(k): int(v) for k, v in sub["split"].value_counts(sort=False).items()},
            )
        )
    info.ranges = [_range(table[c.name].to_numpy(float), c) for c in manifest.channels]
    return info


_SPLIT_COLOURS = {"train": "#ffffff", "alpha": "#dbe9f6", "beta": "#fde3c8", "test": "#e2f0d9"}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, stop) where ``mask`` is true."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def plot_session(
    folder: str | Path, out: str | Path, session: str | None = None, title: str = ""
) -> Path:
    """Write a PNG of one session of the dataset in ``folder`` (default: the first).

    Panels, sharing the time axis (s): the sensor channels (raw, in their unit), the
    actuation inputs (a duty in %, else their unit; no panel for a sensor-only recording),
    and the targets (deg). The train / α / β / test blocks are shaded and invalid ticks are
    marked in red under the target.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    folder = Path(folder)
    table, manifest = read_dataset(folder)
    sessions = list(dict.fromkeys(table["session"].tolist()))
    sid = session if session is not None else sessions[0]
    if sid not in sessions:
        raise DatasetError(f"{folder}: no session {sid!r} (sessions: {', '.join(sessions)})")
    sub = table.loc[table["session"] == sid]
    t = sub["t_s"].to_numpy(float)
    split = sub["split"].to_numpy(object)
    valid = sub["valid"].to_numpy(bool)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    by_kind = {k: [c for c in manifest.channels if c.kind == k] for k in ("sensor", "input")}
    panels = [k for k in ("sensor", "input") if by_kind[k]]
    fig, axes = plt.subplots(
        len(panels) + 1, 1, figsize=(11, 2.5 * (len(panels) + 1)), sharex=True,
        constrained_layout=True, squeeze=False,
    )  # fmt: skip
    axes = axes[:, 0]
    for ax in axes:
        for s in SPLITS[1:]:  # train is left white
            for a, b in _runs(split == s):
                ax.axvspan(t[a], t[b - 1], color=_SPLIT_COLOURS[s], lw=0, zorder=0)
    for ax, kind in zip(axes, panels, strict=False):
        units = sorted({c.unit for c in by_kind[kind]})
        for i, c in enumerate(by_kind[kind]):
            v = sub[c.name].to_numpy(float)
            scale = 100.0 if c.unit == "duty" else 1.0
            label = c.name if len(units) == 1 else f"{c.name} [{c.unit}]"
            draw = ax.step if kind == "input" else ax.plot
            kw = {"where": "post"} if kind == "input" else {}
            draw(t, scale * v, lw=0.7, color=f"C{i % 10}", label=label, **kw)
        unit = ("% duty" if units == ["duty"] else units[0]) if len(units) == 1 else "mixed"
        ax.set_ylabel(f"{'sensors' if kind == 'sensor' else 'inputs'} [{unit}]")
        ax.legend(loc="upper right", fontsize=8, ncol=max(1, len(by_kind[kind]) // 4))
    ax = axes[-1]
    first = manifest.outputs[0]
    q = np.degrees(sub[first].to_numpy(float))
    ax.plot(t, q, lw=0.8, color="k", label=first.removesuffix("_rad"))
    for i, name in enumerate(n for n in manifest.targets if n != first):
        ax.plot(t, np.degrees(sub[name].to_numpy(float)), lw=0.8, color=f"C{i}", label=name)
    if (~valid).any():
        low = np.nanmin(q) if np.isfinite(q).any() else 0.0
        ax.plot(t[~valid], np.full(int((~valid).sum()), low), "|", color="red", ms=6,
                label=f"invalid ({int((~valid).sum())} ticks)")  # fmt: skip
    ax.set_ylabel("target [deg]")
    ax.set_xlabel("time [s]")
    handles, labels = ax.get_legend_handles_labels()
    present = [s for s in SPLITS if (split == s).any()]
    handles += [Patch(facecolor=_SPLIT_COLOURS[s], edgecolor="0.7") for s in present]
    labels += [{"alpha": "α-validation", "beta": "β-validation"}.get(s, s) for s in present]
    ax.legend(handles, labels, loc="upper right", fontsize=8, ncol=2)
    fig.suptitle(title or f"{manifest.name}: session {sid} ({manifest.rate_hz:g} Hz)")
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out

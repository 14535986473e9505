"""Dataset folders for tests, made by the real pipeline on the twin.

Each session is recorded with :func:`skinlearn.record.session.record` from a :class:`SimRig`
into MCAP, and the folder is built by :func:`skinlearn.data.build.build_dataset`, so the tests
train on exactly what ``skinlearn record`` + ``skinlearn dataset build`` produce (alignment,
PWM in force at each tick, warm-up dropped, exact α/β split totals, test sessions held out).

:func:`cached` builds a folder once under ``/tmp`` and reuses it (keyed by every argument), so
the paper-scale sets (:func:`paper_uni`, :func:`paper_bi`) cost their recording time once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from skinlearn.data.build import BuildSettings, FeatureChoice, build_dataset
from skinlearn.record.patterns import PatternConfig, PatternKind, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig

CACHE = Path("/tmp/skinlearn-twin-data")
MAX_GAP_S = 0.1


@dataclass(frozen=True)
class TwinDataSpec:
    """What to simulate. Session ``i`` uses twin and pattern seed ``seed + i``; test session
    ``j`` uses ``seed + 1000 + j`` (so it is recorded separately, with other noise)."""

    kind: str = "uni"
    sessions: int = 8
    duration_s: float = 150.0
    rate_hz: float = 85.0
    test_sessions: int = 1
    test_duration_s: float = 120.0
    seed: int = 0
    warmup: bool = True

    def key(self) -> str:
        text = json.dumps(self.__dict__, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


def _record(
    folder: Path, name: str, kind: str, duration_s: float, rate_hz: float, seed: int, warmup: bool
) -> Path:
    pattern = PatternConfig(
        kind=cast(PatternKind, kind), duration_s=duration_s, seed=seed, warmup=warmup
    )
    path = folder / f"{name}.mcap"
    record(SimRig(TwinConfig(seed=seed)), generate(pattern), path, SessionConfig(rate_hz=rate_hz))
    return path


def build(folder: str | Path, spec: TwinDataSpec) -> Path:
    """Record ``spec``'s sessions on the twin and build the dataset folder from them."""
    folder = Path(folder)
    raw = folder.parent / f"{folder.name}-raw"
    raw.mkdir(parents=True, exist_ok=True)
    paths = [
        _record(
            raw,
            f"{spec.kind}-{spec.seed + i:04d}",
            spec.kind,
            spec.duration_s,
            spec.rate_hz,
            spec.seed + i,
            spec.warmup,
        )
        for i in range(spec.sessions)
    ]
    tests = []
    for j in range(spec.test_sessions):
        seed = spec.seed + 1000 + j
        name = f"{spec.kind}-test-{seed:04d}"
        paths.append(
            _record(raw, name, spec.kind, spec.test_duration_s, spec.rate_hz, seed, spec.warmup)
        )
        tests.append(name)
    settings = BuildSettings(
        test=tuple(tests), features=cast(FeatureChoice, spec.kind), name=folder.name
    )
    build_dataset(paths, folder, settings, on_warning=lambda w: None)
    return folder


def cached(spec: TwinDataSpec, name: str | None = None) -> Path:
    """The dataset folder for ``spec`` under /tmp, built on first use."""
    name = name or f"twin-{spec.kind}"
    folder = CACHE / spec.key() / name
    if not (folder / "manifest.json").exists():
        # build beside it under the same name, then move into place (safe with pytest -n 2)
        tmp = folder.parent / f".partial-{os.getpid()}" / name
        shutil.rmtree(tmp.parent, ignore_errors=True)
        build(tmp, spec)
        with contextlib.suppress(OSError):  # another process finished first
            tmp.rename(folder)
        shutil.rmtree(tmp.parent, ignore_errors=True)
    return folder


def paper_uni() -> Path:
    """Paper-scale uni-directional set: 8 × 150 s at 85 Hz, plus a 120 s test session."""
    return cached(TwinDataSpec(kind="uni", sessions=8, duration_s=150.0, rate_hz=85.0), "uni")


def paper_bi() -> Path:
    """Paper-scale bi-directional set: 7 sessions, 30 min in total at 60 Hz, plus a test."""
    spec = TwinDataSpec(kind="bi", sessions=7, duration_s=1800.0 / 7, rate_hz=60.0)
    return cached(spec, "bi")


def small(kind: str = "uni", seed: int = 0) -> Path:
    """A small set for unit tests: 3 × 24 s sessions without warm-up, a 12 s test session."""
    spec = TwinDataSpec(
        kind=kind,
        sessions=3,
        duration_s=24.0,
        rate_hz=85.0 if kind == "uni" else 60.0,
        test_duration_s=12.0,
        seed=seed,
        warmup=False,
    )
    return cached(spec, f"small-{kind}")

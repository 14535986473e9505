"""Decode throughput of ``skinlearn dataset build`` against a plain mcap reading loop.

On the paper-scale uni-directional set (8 twin sessions of 150 s at 85 Hz, 40 s of warm-up
each; recorded once and cached), in one process, interleaved and repeated so that the ratios
hold on a noisy machine:

- ``mcap loop``: the mcap library's ``make_reader(f, decoder_factories=[JSON]).
  iter_decoded_messages(topics=…)`` over the *same topics* the build reads, once in log-time
  order (its default) and once in file order (``log_time_order=False``, its fastest mode);
- ``build decode``: :func:`skinlearn.data.build.read_streams` over the same files — every
  message decoded into the arrays the alignment uses;
- ``whole build``: :func:`skinlearn.data.build.build_dataset` — decode, align, split and
  write the Parquet table and manifest.

Figures are messages on the build's topics per second (the files also hold mocap poses and
the twin's truth, which neither side decodes). Goal (issue 5): the build's decode ≥ 200k
messages/s and ahead of the mcap loop. Also checks the split totals and that no tick is in two
splits.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema

from skinlearn.data.build import (
    BUILD_TOPICS,
    BuildSettings,
    build_dataset,
    read_streams,
    split_totals,
)
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig


class JsonDecoderFactory(DecoderFactory):
    """What a user of the mcap library writes for skinlearn's JSON channels."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


def recordings(folder: Path, sessions: int, pattern_s: float, rate_hz: float) -> list[Path]:
    """The benchmark's session files, recorded on first use (about 4 s of wall time each)."""
    folder = folder / f"uni-{sessions}x{pattern_s:g}s-{rate_hz:g}hz"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in range(sessions):
        path = folder / f"uni-{seed:02d}.mcap"
        if not path.exists():
            partial = path.with_suffix(".partial")
            schedule = generate(PatternConfig(kind="uni", duration_s=pattern_s, seed=seed))
            record(SimRig(TwinConfig(seed=seed)), schedule, partial, SessionConfig(rate_hz=rate_hz))
            partial.rename(path)
        paths.append(path)
    return paths


def mcap_loop(paths: list[Path], log_time_order: bool) -> int:
    n = 0
    for path in paths:
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[JsonDecoderFactory()])
            for _schema, _channel, _message, decoded in reader.iter_decoded_messages(
                topics=list(BUILD_TOPICS), log_time_order=log_time_order
            ):
                n += decoded is not None
    return n


def build_decode(paths: list[Path]) -> int:
    return sum(read_streams(p).decoded for p in paths)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--pattern-s", type=float, default=110.0, help="after the 40 s warm-up")
    ap.add_argument("--rate", type=float, default=85.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/skinlearn-bench"))
    args = ap.parse_args()

    t = time.perf_counter()
    paths = recordings(args.cache, args.sessions, args.pattern_s, args.rate)
    print(f"{len(paths)} sessions in {paths[0].parent} ({time.perf_counter() - t:.1f} s to get)")
    out = Path(tempfile.mkdtemp(prefix="skinlearn-bench-"))
    settings = BuildSettings(overwrite=True)
    counts: dict[str, int] = {}
    times: dict[str, list[float]] = {}
    runs: dict[str, Callable[[], int]] = {
        "mcap loop, log-time order": lambda: mcap_loop(paths, True),
        "mcap loop, file order": lambda: mcap_loop(paths, False),
        "build decode": lambda: build_decode(paths),
        "whole build": lambda: build_dataset(paths, out / "uni", settings).decoded,
    }
    cpu: dict[str, list[float]] = {}
    for _ in range(args.repeat):
        for name, fn in runs.items():
            t, c = time.perf_counter(), time.process_time()
            counts[name] = fn()
            times.setdefault(name, []).append(time.perf_counter() - t)
            cpu.setdefault(name, []).append(time.process_time() - c)
    if len(set(counts.values())) != 1:
        raise SystemExit(f"the runs decoded different message counts: {counts}")
    n = counts["build decode"]
    best = {name: min(ts) for name, ts in times.items()}
    baseline = min(best["mcap loop, log-time order"], best["mcap loop, file order"])
    print(f"\n{n:,} messages on {', '.join(BUILD_TOPICS)}; best and median of {args.repeat}")
    print("(wall-clock msg/s; 'per CPU s' counts this process's CPU time, which other load")
    print(" on a shared machine disturbs less)")
    header = f"{'':28}{'best msg/s':>12}{'median msg/s':>14}{'per CPU s':>12}"
    print(header + f"{'vs fastest mcap loop':>22}")
    for name, ts in times.items():
        print(
            f"{name:28}{n / best[name]:>12,.0f}{n / statistics.median(ts):>14,.0f}"
            f"{n / min(cpu[name]):>12,.0f}{baseline / best[name]:>21.2f}×"
        )
    decode = n / best["build decode"]
    goal = decode >= 200_000 and best["build decode"] < baseline
    verdict = "met" if goal else "MISSED"
    print(f"\ngoal: build decode >= 200,000 msg/s and ahead of the mcap loop: {verdict}")

    import pandas as pd

    table = pd.read_parquet(out / "uni" / "ticks.parquet")
    manifest = json.loads((out / "uni" / "manifest.json").read_text())
    c = manifest["counts"]
    expect = split_totals(c["train"] + c["alpha"] + c["beta"])
    overlap = table.duplicated(["session", "t_s"]).sum()
    order = {"train": 0, "alpha": 1, "beta": 2}
    blocks_ok = all(
        (g["split"].map(order).diff().dropna() >= 0).all() for _, g in table.groupby("session")
    )
    print(
        f"splits: train {c['train']:,} / alpha {c['alpha']:,} / beta {c['beta']:,} "
        f"(expected {expect[0]:,} / {expect[1]:,} / {expect[2]:,}); ticks in two splits: "
        f"{overlap}; contiguous train→α→β blocks in every session: {blocks_ok}"
    )


if __name__ == "__main__":
    main()

"""The benchmarks' machine baselines: matching late ticks with stalls, and the steal counter."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1] / "bench"))
import common

MS = 1_000_000


def test_a_late_tick_matches_a_stall_it_overlaps_and_no_other() -> None:
    ticks = np.array([[100 * MS, 105 * MS], [200 * MS, 203 * MS], [300 * MS, 302 * MS]])
    stalls = np.array([[101 * MS, 104 * MS], [203 * MS + MS // 2, 210 * MS], [400 * MS, 450 * MS]])
    # the first overlaps, the second starts within the 1 ms margin, the third has no stall
    assert common.coinciding(ticks, stalls) == 2
    assert common.coinciding(ticks, stalls, margin_ns=0) == 1
    assert common.coinciding(ticks[:0], stalls) == 0
    assert common.coinciding(ticks, stalls[:0]) == 0


def test_the_idle_watcher_saves_due_and_woke_pairs(tmp_path: Path) -> None:
    out = tmp_path / "stalls.npy"
    common.watch(0.05, out)
    stalls = np.load(out)
    assert stalls.ndim == 2 and stalls.shape[1] == 2
    assert (stalls[:, 1] - stalls[:, 0] > common.WATCH_LATE_NS).all()


def test_steal_is_read_from_proc_stat_as_a_growing_counter() -> None:
    first = common.steal_ms()
    if first is None:  # not Linux
        return
    assert first >= 0.0
    second = common.steal_ms()
    assert second is not None and second >= first

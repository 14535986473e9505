"""Splits: the paper's exact totals, per-session contiguous blocks, no tick in two splits."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from skinlearn.data.build import (
    BuildError,
    BuildSettings,
    assign_splits,
    build_dataset,
    parse_split_arg,
    split_blocks,
    split_totals,
)
from skinlearn.data.table import read_dataset
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import SessionConfig, record
from skinlearn.rig.sim import SimRig
from skinlearn.sim.config import TwinConfig


def test_paper_totals() -> None:
    # sources §1: uni 115,410 points → 80,786 / 17,312 / 17,312; bi 107,090 → 74,962 / 16,064 ×2
    assert split_totals(115_410) == (80_786, 17_312, 17_312)
    assert split_totals(107_090) == (74_962, 16_064, 16_064)
    # 0.15 × 115,410 = 17,311.5 exactly: half up, and no binary rounding of 0.15 in the way
    assert split_totals(115_410, (0.7, 0.15, 0.15)) == split_totals(
        115_410, parse_split_arg("70/15/15")[0]
    )


def test_paper_totals_spread_over_sessions() -> None:
    lengths = [14_000, 15_210, 13_900, 14_800, 14_100, 15_000, 14_300, 14_100]  # 8 sessions
    assert sum(lengths) == 115_410
    blocks = split_blocks(lengths)
    assert [sum(b[i] for b in blocks) for i in range(3)] == [80_786, 17_312, 17_312]
    for n, (train, alpha, beta) in zip(lengths, blocks, strict=True):
        assert train + alpha + beta == n
        assert abs(alpha - 0.15 * n) < 1 and abs(beta - 0.15 * n) < 1


def test_largest_remainder_gets_the_extra_ticks() -> None:
    # shares 1.5, 3.0, 1.95 → floors 1, 3, 1; total round(6.45) = 6: one extra, to 1.95
    assert split_blocks([10, 20, 13]) == [(8, 1, 1), (14, 3, 3), (9, 2, 2)]
    # ties go to the earlier session: 4 × 1402.5 → 4 of 8 sessions get 1403
    blocks = split_blocks([9350] * 8)
    assert [b[1] for b in blocks] == [1403] * 4 + [1402] * 4


def test_custom_fractions() -> None:
    assert split_totals(1000, parse_split_arg("80/10/10")[0]) == (800, 100, 100)
    assert split_totals(1000, parse_split_arg("0.6/0.3/0.1")[0]) == (600, 300, 100)
    assert split_totals(7, (0.7, 0.3, 0.0)) == (5, 2, 0)
    for bad in ("70/15", "70/20/20", "0/50/50", "a/b/c", "-10/60/50"):
        with pytest.raises(BuildError):
            parse_split_arg(bad)


@given(
    st.lists(st.integers(min_value=0, max_value=50_000), min_size=1, max_size=12),
    st.sampled_from([(0.70, 0.15, 0.15), (0.8, 0.1, 0.1), (0.5, 0.25, 0.25), (0.9, 0.1, 0.0)]),
)
def test_split_blocks_properties(lengths: list[int], fractions: tuple[float, float, float]) -> None:
    blocks = split_blocks(lengths, fractions)
    n = sum(lengths)
    assert tuple(sum(b[i] for b in blocks) for i in range(3)) == split_totals(n, fractions)
    assert split_totals(n, fractions)[1] == int(np.floor(fractions[1] * n + 0.5 + 1e-9))
    for length, (train, alpha, beta) in zip(lengths, blocks, strict=True):
        assert min(train, alpha, beta) >= 0 and train + alpha + beta == length
        assert abs(alpha - fractions[1] * length) < 1 + 1e-9


def test_assign_splits_holds_test_sessions_out() -> None:
    tables = [pd.DataFrame({"x": np.zeros(n)}) for n in (100, 40, 60)]
    labels = assign_splits(tables, [False, True, False], (0.7, 0.15, 0.15))
    assert (labels[1] == "test").all()
    # N = 160 without the test session: α = β = 24, as 15 + 9
    assert [list(lab).count("alpha") for lab in labels] == [15, 0, 9]
    assert list(labels[0]) == ["train"] * 70 + ["alpha"] * 15 + ["beta"] * 15


# --- the paper-scale uni set: 8 twin sessions of 150 s at 85 Hz ----------------------------

CACHE = Path("/tmp/skinlearn-bench/uni-8x110s-85hz")  # shared with bench/dataset_build.py


def paper_uni_sessions() -> list[Path]:
    CACHE.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in range(8):
        path = CACHE / f"uni-{seed:02d}.mcap"
        if not path.exists():
            partial = CACHE / f".uni-{seed:02d}.{os.getpid()}.partial"
            schedule = generate(PatternConfig(kind="uni", duration_s=110.0, seed=seed))
            record(SimRig(TwinConfig(seed=seed)), schedule, partial, SessionConfig(rate_hz=85.0))
            partial.rename(path)
        paths.append(path)
    return paths


@pytest.mark.slow
def test_paper_scale_uni_build(tmp_path: Path) -> None:
    paths = paper_uni_sessions()
    result = build_dataset(paths, tmp_path / "uni", BuildSettings(), on_warning=lambda _: None)
    assert result.warnings == []
    table, manifest = read_dataset(tmp_path / "uni")
    n = 8 * 110 * 85  # the warm-up's 40 s dropped from each 150 s session
    assert len(table) == n == 74_800
    assert manifest.counts == {"train": 52_360, "alpha": 11_220, "beta": 11_220, "test": 0}
    assert (manifest.counts["train"], manifest.counts["alpha"], manifest.counts["beta"]) == (
        split_totals(n)
    )
    assert not table.duplicated(["session", "t_s"]).any()  # no tick in two splits
    order = {"train": 0, "alpha": 1, "beta": 2}
    for _, g in table.groupby("session"):
        codes = g["split"].map(order).to_numpy()
        assert (np.diff(codes) >= 0).all()  # contiguous train → α → β
        assert set(codes) == {0, 1, 2}  # every session contributes to every split
        assert np.allclose(np.diff(g["t_s"].to_numpy()), 1 / 85, atol=1e-9)
    assert 0 < manifest.invalid < 0.02 * n
    assert manifest.features == ("pwm_a", "skin_a")
    # ticks, commands (and the vent on exit), skin, curvature, events
    assert result.decoded == 8 * 81_000

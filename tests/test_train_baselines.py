"""The two scikit-learn baselines: lagging, fitting, choosing on β, scoring."""

import numpy as np
import pytest
from twin_data import small

from skinlearn.train.baselines import lag, n_poly_features, run_baselines
from skinlearn.train.data import Block, blocks, load
from skinlearn.train.loop import split_blocks


def test_lag_shifts_columns_and_repeats_the_first_row() -> None:
    x = np.arange(10.0).reshape(5, 2)  # rows [0, 1], [2, 3], ...
    out = lag(x, (0, 1, 3))
    assert out.shape == (5, 6)
    np.testing.assert_array_equal(out[:, 0], [0, 2, 4, 6, 8])
    np.testing.assert_array_equal(out[:, 2], [0, 0, 2, 4, 6])
    np.testing.assert_array_equal(out[:, 4], [0, 0, 0, 0, 2])
    np.testing.assert_array_equal(lag(x[:2], (5,))[:, 0], [0, 0])
    assert n_poly_features(12, 3) == 454  # C(15, 3) - 1


def synthetic(split: str, n: int, rng: np.random.Generator) -> Block:
    """y = 0.01·u(t) + 0.02·u(t−1)² with u a random input: exactly a degree-2 lagged model."""
    u = rng.uniform(-1, 1, size=n)
    x = np.stack([u, rng.uniform(-1, 1, size=n)], axis=1).astype(np.float32)
    u = x[:, 0].astype(np.float64)
    prev = np.r_[u[0], u[:-1]]
    y = 0.01 * u + 0.02 * prev**2
    return Block("s", split, np.arange(n) / 100.0, x, y, np.ones(n, bool))


def test_lagged_ridge_recovers_a_lagged_polynomial_and_static_cannot() -> None:
    rng = np.random.default_rng(0)
    split = {s: [synthetic(s, 3000, rng)] for s in ("train", "alpha", "beta", "test")}
    static, narx = run_baselines(split, rate_hz=20.0)  # lags 0, 1, 2, 4, 8, 16 rows
    assert narx.setting.startswith("degree 2")
    assert narx.test_rmse_deg is not None and narx.test_rmse_deg < 0.01
    assert static.test_rmse_deg is not None and static.test_rmse_deg > 0.3


def test_baselines_on_twin_data() -> None:
    data = small()
    table, manifest = load(data)
    split = split_blocks(table, tuple(manifest.features), str(data))
    results = run_baselines(split, manifest.rate_hz)
    assert [r.name for r in results] == ["static polynomial", "lagged ridge (NARX)"]
    for r in results:
        assert 0.2 < r.beta_rmse_deg < 5.0 and r.test_rmse_deg is not None
        assert r.to_dict()["beta_rmse_deg"] == r.beta_rmse_deg
        assert len(r.predictions["test"][0]) == len(split["test"][0])
    # the NARX model sees the lags and should not be worse than the static one on β
    assert results[1].beta_rmse_deg <= results[0].beta_rmse_deg * 1.05
    assert blocks(table, tuple(manifest.features), "beta")  # scored split exists


@pytest.mark.parametrize("kind", ["bi"])
def test_baselines_on_bidirectional_twin_data(kind: str) -> None:
    data = small(kind)
    table, manifest = load(data)
    split = split_blocks(table, tuple(manifest.features), str(data))
    static, narx = run_baselines(split, manifest.rate_hz)
    assert narx.setting.startswith("degree 2")  # degree 3 of 24 lagged inputs is too wide
    assert static.test_rmse_deg is not None and static.test_rmse_deg < 5.0


def test_lagged_ridge_label_counts_the_distinct_lags() -> None:
    """At 10 Hz the lag times 0 and 0.05 s are both row 0: five lags, not six (issue 13)."""
    rng = np.random.default_rng(1)
    split = {s: [synthetic(s, 400, rng)] for s in ("train", "alpha", "beta", "test")}
    _, narx = run_baselines(split, rate_hz=10.0)
    assert narx.setting.endswith(", 5 lags (0, 1, 2, 4, 8 rows) to 0.8 s"), narx.setting
    _, narx = run_baselines(split, rate_hz=85.0)
    assert narx.setting.endswith(", 6 lags (0, 4, 8, 17, 34, 68 rows) to 0.8 s"), narx.setting

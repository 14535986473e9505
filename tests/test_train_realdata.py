"""The options that make the estimator win on the real juneduke recordings (docs/training.md
"Real data"): the linear path started at the least-squares line (a residual model), early
stopping and the choice of hidden size on α and β pooled (``--stop-on alpha+beta``)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from installed_cli import skinlearn
from twin_data import small

from skinlearn.train.config import TrainConfig
from skinlearn.train.data import Block, blocks, fit_normalisation, load
from skinlearn.train.loop import init_linear_path, train
from skinlearn.train.model import CurvatureLSTM
from skinlearn.train.score import predict, rmse_deg

TINY = TrainConfig(hidden=6, window=64, batch=6, max_epochs=4, val_every=1, patience=50)


def test_linear_path_starts_at_the_least_squares_line() -> None:
    """On rows whose target is exactly linear in the inputs the initialised model reproduces
    it before any training: q = 0.3 + 0.2·x₀ − 0.001·x₁ rad, to float32 precision."""
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0, 1, 500), rng.uniform(200, 900, 500)]).astype(np.float32)
    y = 0.3 + 0.2 * x[:, 0].astype(np.float64) - 0.001 * x[:, 1]
    valid = np.ones(500, bool)
    block = Block("s", "train", np.arange(500) / 50.0, x, y, valid)
    norm = fit_normalisation([block], ("a", "b"))
    torch.manual_seed(0)
    model = CurvatureLSTM(2, 5, dropout=0.0, linear_path=True)
    model.set_normalisation(norm)
    init_linear_path(model, [block], norm)
    assert model.linear is not None and not model.head.weight.detach().any()
    q, _ = model(torch.from_numpy(x)[None])
    assert np.abs(q[0].detach().double().numpy() - y).max() < 1e-5


def test_pooled_stopping_judges_alpha_and_beta_together() -> None:
    """With ``stop_on="alpha+beta"`` every validation scores α and β pooled, and the kept
    weights are the best pooled ones; with the default α alone."""
    data = small()
    r = train(replace(TINY, stop_on="alpha+beta"), data)
    table, manifest = load(data)
    f = tuple(manifest.features)
    pooled = blocks(table, f, "alpha", context=True) + blocks(table, f, "beta", context=True)
    best = min(v.alpha_rmse_deg for v in r.history)
    assert rmse_deg(pooled, predict(r.model, pooled)) == pytest.approx(best, rel=1e-4)
    assert r.metrics["alpha_beta_rmse_deg"] == pytest.approx(best, rel=1e-4)
    a = train(TINY, data)
    assert min(v.alpha_rmse_deg for v in a.history) == pytest.approx(
        a.metrics["alpha_rmse_deg"], rel=1e-4
    )
    assert a.metrics["alpha_rmse_deg"] != pytest.approx(a.metrics["alpha_beta_rmse_deg"])


def test_config_refuses_an_unknown_stopping_split() -> None:
    with pytest.raises(ValueError, match="stop_on"):
        TrainConfig(stop_on="beta")  # type: ignore[arg-type]


def test_cli_chooses_the_hidden_size_on_the_pooled_rmse(tmp_path: Path) -> None:
    """``skinlearn train --stop-on alpha+beta --linear-path``: the candidates' figures in
    metrics.json are their pooled α+β RMSE and the smallest is chosen; a bad value is one
    line, exit 2."""
    out = tmp_path / "m"
    args = ("--hidden", "4,6", "--stop-on", "alpha+beta", "--linear-path", "--max-epochs", "3",
            "--val-every", "1", "--batch", "4", "--window", "64", "--jobs", "1",
            "--no-baselines", "--out", out)  # fmt: skip
    proc = skinlearn("train", small(), *args, "--json")
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["chosen_on"] == "alpha_beta_rmse_deg"
    each = {
        h: json.loads((out / "candidates" / f"h{h}" / "metrics.json").read_text())
        for h in ("4", "6")
    }
    assert m["candidates"] == pytest.approx({h: e["alpha_beta_rmse_deg"] for h, e in each.items()})
    assert str(m["chosen_hidden"]) == min(m["candidates"], key=m["candidates"].get)
    bad = skinlearn("train", small(), "--stop-on", "gamma", "--out", tmp_path / "x")
    assert bad.returncode == 2 and "stop_on must be" in bad.stderr

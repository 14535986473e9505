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
from skinlearn.train.data import Block, Normalisation, blocks, fit_normalisation, load
from skinlearn.train.loop import init_linear_path, least_squares_line, line_beats_the_mean, train
from skinlearn.train.model import CurvatureLSTM
from skinlearn.train.score import predict, rmse_deg

TINY = TrainConfig(hidden=6, window=64, batch=6, max_epochs=4, val_every=1, patience=50)


def _linear_block(split: str, lo: float, hi: float, seed: int, bend: float = 0.0) -> Block:
    """500 rows whose target is q = 0.3 + 0.2·x₀ − 0.001·x₁ rad, plus ``bend``·x₀² (x₀ in
    [lo, hi]): exactly linear for bend 0."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(lo, hi, 500)
    x = np.column_stack([x0, rng.uniform(200, 900, 500)]).astype(np.float32)
    y = 0.3 + 0.2 * x[:, 0].astype(np.float64) - 0.001 * x[:, 1] + bend * x[:, 0] ** 2
    return Block("s", split, np.arange(500) / 50.0, x, y, np.ones(500, bool))


def _model(norm: Normalisation) -> CurvatureLSTM:
    torch.manual_seed(0)
    model = CurvatureLSTM(2, 5, dropout=0.0, linear_path=True)
    model.set_normalisation(norm)
    return model


def test_linear_path_starts_at_the_least_squares_line() -> None:
    """On rows whose target is exactly linear in the inputs the model started with
    ``linear_init="lstsq"`` reproduces it before any training, to float32 precision."""
    train = _linear_block("train", 0, 1, 0)
    split = {"train": [train], "alpha": [_linear_block("alpha", 0, 1, 1)], "beta": []}
    norm = fit_normalisation([train], ("a", "b"))
    model = _model(norm)
    assert init_linear_path(model, split, norm, "lstsq") == "lstsq"
    assert model.linear is not None and not model.head.weight.detach().any()
    q, _ = model(torch.from_numpy(train.x)[None])
    assert np.abs(q[0].detach().double().numpy() - train.y_rad).max() < 1e-5
    zero = _model(norm)
    assert zero.linear is not None
    before = zero.linear.weight.detach().clone()
    assert init_linear_path(zero, split, norm, "zero") == "zero"
    assert torch.equal(zero.linear.weight.detach(), before)  # left as initialised
    assert "auto" in TrainConfig.__doc__ and TrainConfig().linear_init == "auto"


def test_auto_start_takes_the_line_only_where_validation_says_it_beats_the_mean() -> None:
    """Trained on x₀ in [0, 1] of a curved target: on validation rows in the same range the
    line beats the train mean (start "lstsq"); on rows far outside it (x₀ in [−3, −2], where
    the square turns back up and the line keeps going down) it does not (start "zero")."""
    train = _linear_block("train", 0, 1, 0, bend=0.6)
    norm = fit_normalisation([train], ("a", "b"))
    coef = least_squares_line([train], norm)
    near = [_linear_block("alpha", 0, 1, 1, bend=0.6)]
    far = [_linear_block("alpha", -3, -2, 1, bend=0.6)]
    assert line_beats_the_mean(coef, near, norm)
    assert not line_beats_the_mean(coef, far, norm)
    assert (
        init_linear_path(_model(norm), {"train": [train], "alpha": near, "beta": []}, norm)
        == "lstsq"
    )
    assert (
        init_linear_path(_model(norm), {"train": [train], "alpha": far, "beta": []}, norm) == "zero"
    )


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

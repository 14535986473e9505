"""The training loop: determinism, early-stopping semantics, best kept apart from last, modes."""

import math
from dataclasses import replace

import pytest
import torch
from twin_data import small

from skinlearn.train.config import TrainConfig
from skinlearn.train.data import blocks, load
from skinlearn.train.loop import EarlyStopping, train
from skinlearn.train.score import predict, rmse_deg

TINY = TrainConfig(hidden=8, window=64, batch=6, max_epochs=6, val_every=1, patience=50)
# MATLAB's stopping rule on the raw weights, for the tests of its semantics
PLAIN = TrainConfig(
    hidden=8, window=64, batch=6, val_every=1, min_delta=0.0, ema=0.0, burn_in=0, lr_drops=0
)


def test_early_stopping_on_a_scripted_loss_sequence() -> None:
    stop = EarlyStopping(patience=3)
    losses = [5.0, 4.0, 4.0, 3.0, 3.5, 3.0, 2.9, 3.0, 2.9, 2.95]
    improved, left, stopped_at = [], [], None
    for i, loss in enumerate(losses):
        improved.append(stop.update(loss))
        left.append(stop.left)
        if stop.stop:
            stopped_at = i
            break
    # an equal loss (4.0 after 4.0, 3.0 after 3.0) is not better
    assert improved == [True, True, False, True, False, False, True, False, False, False]
    assert left == [3, 3, 2, 3, 2, 1, 3, 2, 1, 0]
    assert stopped_at == 9 and stop.best == 2.9


def test_min_delta_needs_a_real_improvement_but_keeps_every_best() -> None:
    stop = EarlyStopping(patience=3, min_delta=0.1)
    seen = []
    for loss in [10.0, 9.5, 9.2, 9.05, 8.0, 7.9, 7.8, 7.7]:
        seen.append((stop.update(loss), stop.left))
    # 9.5, 9.2 and 9.05 are new bests but none is 10 % below 10, so patience runs out; 8.0 is
    # (< 9.0) and resets it; 7.9, 7.8, 7.7 are not 10 % below 8.0
    assert seen == [(True, left) for left in (3, 2, 1, 0, 3, 2, 1, 0)]
    assert stop.stop and stop.best == 7.7


def test_same_seed_same_result_other_seed_differs() -> None:
    data = small()
    a = train(TINY, data)
    b = train(TINY, data)
    c = train(replace(TINY, seed=1), data)
    assert a.metrics["beta_rmse_deg"] == pytest.approx(b.metrics["beta_rmse_deg"], abs=1e-6)
    assert a.losses == b.losses
    assert abs(a.metrics["beta_rmse_deg"] - c.metrics["beta_rmse_deg"]) > 1e-4


def test_stops_after_patience_and_keeps_best_apart_from_last() -> None:
    data = small()
    cfg = replace(PLAIN, max_epochs=400, patience=3)
    r = train(cfg, data)
    m = r.metrics
    assert m["stopped"] == "early_stop"
    alphas = [v.alpha_rmse_deg for v in r.history]
    best_i = min(range(len(alphas)), key=lambda i: (alphas[i], i))
    # the best is the first minimum; training stopped exactly `patience` validations later,
    # and every validation after the best was >= it
    assert len(alphas) == best_i + 1 + cfg.patience
    assert all(a >= alphas[best_i] for a in alphas[best_i + 1 :])
    assert m["best_iteration"] == r.history[best_i].iteration
    assert [v.patience_left for v in r.history[best_i:]] == [3, 2, 1, 0]
    # the returned model is the best one, not the last one
    table, manifest = load(data)
    alpha = blocks(table, tuple(manifest.features), "alpha", context=True)
    assert rmse_deg(alpha, predict(r.model, alpha)) == pytest.approx(alphas[best_i], rel=1e-5)
    assert m["alpha_rmse_deg"] == pytest.approx(alphas[best_i], rel=1e-5)
    last = {k: v for k, v in r.last_state.items()}
    best = r.model.state_dict()
    assert any(not torch.equal(last[k], best[k]) for k in best)
    assert m["iterations"] == r.history[-1].iteration > m["best_iteration"]


def test_validation_every_n_iterations() -> None:
    cfg = replace(PLAIN, val_every=7, max_epochs=3, val_unit="iteration", patience=100)
    r = train(cfg, small())
    its = [v.iteration for v in r.history]
    per_epoch = r.metrics["iterations_per_epoch"]
    assert per_epoch == math.ceil(714 / 64)  # 6 pieces of 714 rows side by side, 64-step windows
    assert its[:-1] == list(range(7, 3 * per_epoch + 1, 7))
    assert its[-1] == 3 * per_epoch  # the last weights are always scored


def test_matlab_mode_is_one_iteration_per_epoch() -> None:
    cfg = TrainConfig.paper(hidden=8, max_epochs=12, val_every=4, patience=100)
    r = train(cfg, small())
    assert r.metrics["iterations"] == r.metrics["epochs"] == 12
    assert [v.iteration for v in r.history] == [4, 8, 12]
    assert r.metrics["iterations_per_epoch"] == 1


def test_learning_rate_drop_continues_from_the_best() -> None:
    cfg = replace(PLAIN, max_epochs=400, patience=2, lr=1e-3, lr_drop=0.1, lr_drops=1)
    r = train(cfg, small())
    rates = [v.lr for v in r.history]
    assert rates[0] == 1e-3 and rates[-1] == pytest.approx(1e-4)
    first_low = next(i for i, r in enumerate(rates) if r < 1e-3)
    # the drop came when patience first ran out: two validations after the best before it
    before = [v.alpha_rmse_deg for v in r.history[:first_low]]
    assert r.history[first_low - 1].patience_left == 0
    assert min(before) == before[-3]
    assert r.metrics["stopped"] == "early_stop"

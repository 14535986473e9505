"""The training loop: config → data → model → iterate (validate on α, stop early, keep the best
apart from the last) → score. :func:`train` trains one model; :mod:`skinlearn.train.sweep`
trains one per hidden size and saves the chosen one.

Read :func:`train` top to bottom; every option is explained in :mod:`skinlearn.train.config`.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from skinlearn.data.schema import TARGET, manifest_hash
from skinlearn.train import TrainError
from skinlearn.train.config import TrainConfig
from skinlearn.train.data import (
    Block,
    Normalisation,
    Padded,
    Piece,
    blocks,
    cut_pieces,
    fit_normalisation,
    load,
    pad,
    whole,
)
from skinlearn.train.model import (
    CurvatureEnsemble,
    CurvatureLSTM,
    Estimator,
    State,
    calibrate_sigma,
)
from skinlearn.train.score import coverage, predict, predict_spread, rmse_deg, torch_settings

if TYPE_CHECKING:  # scikit-learn is for the driver's baselines: a worker that trains skips it
    from skinlearn.train.baselines import BaselineResult


@dataclass
class EarlyStopping:
    """MATLAB's ValidationPatience, with an optional minimum improvement.

    ``best`` is the smallest loss so far (its weights are kept). With ``min_delta`` = 0, a loss
    that is not smaller than ``best`` (≥ counts) uses up one unit of patience and a smaller one
    resets it — exactly MATLAB's rule. With ``min_delta`` > 0, patience is reset only by a loss
    below ``ref · (1 − min_delta)``, where ``ref`` is the loss at the last reset, so a curve that
    still creeps down by less than that over ``patience`` validations stops. ``stop`` once
    ``patience`` validations in a row did not reset it.
    """

    patience: int
    min_delta: float = 0.0
    best: float = math.inf
    ref: float = math.inf
    bad: int = 0

    def update(self, loss: float) -> bool:
        """Record one validation loss; True if it is a new best."""
        improved = loss < self.best
        if improved:
            self.best = loss
        if loss < self.ref * (1 - self.min_delta):
            self.ref, self.bad = loss, 0
        else:
            self.bad += 1
        return improved

    @property
    def stop(self) -> bool:
        return self.bad >= self.patience

    @property
    def left(self) -> int:
        return self.patience - self.bad


@dataclass(frozen=True)
class Validation:
    """One α validation: when, how good, and the state of early stopping after it."""

    iteration: int
    epoch: int
    alpha_rmse_deg: float
    train_loss: float  # mean half-MSE (normalised units) since the previous validation
    best: bool
    patience_left: int
    lr: float
    wall_s: float


@dataclass
class Status:
    """What the progress display shows; updated in place after every iteration."""

    iteration: int = 0
    epoch: int = 0
    loss: float = math.nan
    alpha_rmse_deg: float = math.nan
    best_rmse_deg: float = math.nan
    patience_left: int = 0
    iterations_per_epoch: int = 0
    max_iterations: int = 0
    done: bool = False  # the candidate has finished (fit's last call for it)


@dataclass
class TrainResult:
    """A trained model (the best-α weights) and everything measured on the way."""

    config: TrainConfig
    features: tuple[str, ...]
    normalisation: Normalisation
    model: Estimator  # best α weights (an ensemble's: every member's)
    last_state: dict[str, torch.Tensor]  # weights at the last iteration
    history: list[Validation]
    losses: list[float]  # training half-MSE per iteration
    metrics: dict[str, Any]
    predictions: dict[str, list[np.ndarray]] = field(default_factory=dict)
    blocks: dict[str, list[Block]] = field(default_factory=dict)
    baselines: list[BaselineResult] = field(default_factory=list)  # set by fit()
    members: list[TrainResult] = field(default_factory=list)  # an ensemble's members
    sigmas: dict[str, list[np.ndarray]] = field(default_factory=dict)  # an ensemble's σ̂, rad


SCORED = ("train", "alpha", "beta", "test")
EACH = (*(f"{s}_rmse_deg" for s in SCORED), "iterations", "stopped")  # an ensemble's, per member


def split_blocks(
    table: Any, features: tuple[str, ...], where: str, target: str = TARGET
) -> dict[str, list[Block]]:
    """The train, α, β and test blocks; errors name what is missing. α, β and test blocks
    carry their session's earlier rows as unscored context (see ``data.blocks``)."""
    out = {s: blocks(table, features, s, context=s != "train", target=target) for s in SCORED}
    if not any(out[s] for s in ("train", "alpha", "beta")):
        raise TrainError(
            f"{where}: has no train/alpha/beta splits (only {sorted(set(table['split']))}); "
            "build it with splits, or use it with `skinlearn evaluate`"
        )
    if not any(b.valid.any() for b in out["train"]):  # no block at all, or none valid
        raise TrainError(f"{where}: the training split is empty (no valid train rows)")
    for s, need in (("alpha", "early stopping"), ("beta", "model selection")):
        if not any(b.valid.any() for b in out[s]):
            raise TrainError(f"{where}: no valid rows in the {s} split ({need} needs it)")
    return out


def scores(
    split: dict[str, list[Block]], preds: dict[str, list[np.ndarray]], target: str
) -> dict[str, Any]:
    """RMSE in degrees on each split (``test_rmse_deg`` None without a test split) and on α
    and β pooled (``alpha_beta_rmse_deg``, what ``stop_on="alpha+beta"`` judges). For a model
    with n > 1 outputs also ``<split>_rmse_deg_per_output``: each output's RMSE per split,
    keyed by its target (``curvature_rad1`` …)."""
    rmse = {s: rmse_deg(split[s], preds[s]) for s in split}
    pooled = rmse_deg(split["alpha"] + split["beta"], preds["alpha"] + preds["beta"])
    out: dict[str, Any] = {
        "alpha_rmse_deg": rmse["alpha"],
        "beta_rmse_deg": rmse["beta"],
        "alpha_beta_rmse_deg": pooled,
        "test_rmse_deg": rmse["test"] if split["test"] else None,
        "train_rmse_deg": rmse["train"],
    }
    names = target.split(",")
    for s, bs in split.items() if len(names) > 1 else ():
        out[f"{s}_rmse_deg_per_output"] = (
            {
                name: rmse_deg(bs, [p[:, i] for p in preds[s]], [b.y_rad[:, i] for b in bs])
                for i, name in enumerate(names)
            }
            if bs
            else None
        )
    return out


def init_like_matlab(model: CurvatureLSTM) -> None:
    """MATLAB's default initialisers (lstmLayer, fullyConnectedLayer): Glorot-uniform input
    weights, orthogonal recurrent weights (per gate), unit forget-gate bias, zero other biases;
    Glorot-uniform head, zero head bias."""
    w_ih, w_hh, b_ih, b_hh = model.lstm.all_weights[0]
    h = model.hidden
    with torch.no_grad():
        for g in range(4):
            torch.nn.init.xavier_uniform_(w_ih[g * h : (g + 1) * h])
            torch.nn.init.orthogonal_(w_hh[g * h : (g + 1) * h])
        b_ih.zero_()
        b_hh.zero_()
        b_ih[h : 2 * h] = 1.0  # gate order i, f, g, o
        torch.nn.init.xavier_uniform_(model.head.weight)
        model.head.bias.zero_()
        if model.linear is not None:  # the linear path starts off
            model.linear.weight.zero_()


def _normalised_rows(bs: list[Block], norm: Normalisation) -> tuple[np.ndarray, np.ndarray]:
    """The valid rows of ``bs``: normalised inputs z (N, F) and the target y (rad)."""
    x = np.concatenate([b.x[b.valid] for b in bs]).astype(np.float64)
    y = np.concatenate([b.y_rad[b.valid] for b in bs])
    return (x - np.asarray(norm.mean)) / np.asarray(norm.std), y


def least_squares_line(train: list[Block], norm: Normalisation) -> np.ndarray:
    """The line through the valid train rows in normalised units: (v, b) minimising
    :math:`\\sum_t (v^\\top z_t + b - y_t)^2` with z the normalised inputs and y the
    normalised target; returns the F + 1 coefficients v, b."""
    z, y = _normalised_rows(train, norm)
    zy = (y - norm.target_mean) / norm.target_std
    design = np.column_stack([z, np.ones(len(z))])
    return np.asarray(np.linalg.lstsq(design, zy, rcond=None)[0])


def line_beats_the_mean(coef: np.ndarray, val: list[Block], norm: Normalisation) -> bool:
    """Whether the line ``coef`` (:func:`least_squares_line`) predicts the valid rows of
    ``val`` with a smaller RMSE than the train rows' mean (``norm.target_mean``) does."""
    z, y = _normalised_rows(val, norm)
    line = norm.target_mean + norm.target_std * (z @ coef[:-1] + coef[-1])
    return bool(np.mean((line - y) ** 2) < np.mean((norm.target_mean - y) ** 2))


def init_linear_path(
    model: CurvatureLSTM,
    split: dict[str, list[Block]],
    norm: Normalisation,
    how: str = "auto",
) -> str:
    """Start the linear path (``TrainConfig.linear_init``): "lstsq" sets it to the
    least-squares line through the train rows and the head's weights to zero, so the model
    starts as the static linear fit and the LSTM learns only what the history adds (a
    residual model; the head's gradient is not zero, so the LSTM starts learning at once);
    "zero" leaves it off (as :func:`init_like_matlab` set it); "auto" takes the line when it
    predicts α and β pooled better than the train mean. Returns the start taken."""
    assert model.linear is not None
    coef = least_squares_line(split["train"], norm)
    if how == "auto":
        how = "lstsq" if line_beats_the_mean(coef, split["alpha"] + split["beta"], norm) else "zero"
    if how == "lstsq":
        with torch.no_grad():
            model.linear.weight.copy_(torch.from_numpy(coef[None, :-1]))
            model.head.weight.zero_()
            model.head.bias.fill_(float(coef[-1]))
    return how


def make_optimizer(model: CurvatureLSTM, cfg: TrainConfig, lr: float) -> torch.optim.Adam:
    """Adam with coupled L2 on the weights only (MATLAB's BiasL2Factor is 0; the learned
    initial state is not decayed either)."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    decayed = {"params": [p for n, p in named if "weight" in n], "weight_decay": cfg.weight_decay}
    others = {"params": [p for n, p in named if "weight" not in n], "weight_decay": 0.0}
    return torch.optim.Adam([decayed, others], lr=lr)


def masked_half_mse(pred: torch.Tensor, z: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """½ · the mean squared error over the rows of mask ``m`` (S, L) and, for n outputs
    ((S, L, n) predictions), over every output."""
    if pred.dim() == m.dim():
        return 0.5 * ((pred - z) ** 2 * m).sum() / m.sum()
    return 0.5 * ((pred - z) ** 2 * m[..., None]).sum() / (m.sum() * pred.shape[-1])


@torch.no_grad()
def alpha_rmse_deg(
    model: CurvatureLSTM, batch: Padded, target_std: float | tuple[float, ...]
) -> float:
    """RMSE on α in degrees, full sequences from a zero state, dropout off (n outputs: over
    every output's errors in rad)."""
    model.eval()
    err = model.forward_z(batch.x)[0] - batch.z
    model.train()
    if isinstance(target_std, tuple | list):  # each output in rad before pooling
        err, target_std = err * torch.tensor(target_std, dtype=err.dtype), 1.0
    mse = 2 * float(masked_half_mse(err, torch.zeros(()), batch.mask))
    return math.degrees(math.sqrt(mse) * target_std)


def train(
    cfg: TrainConfig,
    data: str | Path,
    progress: Callable[[Status], None] | None = None,
    on_validate: Callable[[CurvatureLSTM, Validation], bool | None] | None = None,
    features: tuple[str, ...] | None = None,
    target: str | None = None,
) -> TrainResult:
    """Train one model on the dataset folder ``data``. ``progress`` is called after every
    iteration; ``on_validate`` after every α validation with the scored weights (its own time
    is not counted; if it returns True, training stops there). Runs with ``cfg.threads``
    torch threads and deterministic kernels, and restores the caller's settings after.
    ``features`` and ``target`` replace the manifest's (a per-segment model of an n-segment
    dataset: that segment's channels and its ``curvature_rad<i>``); the model has one output
    per comma-separated target.

    Raises :class:`TrainError` as soon as the training loss is not finite (the model has
    diverged: nothing of it is worth keeping)."""
    with torch_settings(cfg.threads, deterministic=True):
        # ---- data ----------------------------------------------------------------------------
        table, manifest = load(data)
        features = tuple(features or manifest.features)
        target = target or manifest.target
        missing = [c for c in (*features, *target.split(",")) if c not in table.columns]
        if missing:
            raise TrainError(f"{data}: no column {', '.join(missing)} in the dataset")
        outputs = len(target.split(","))
        split = split_blocks(table, features, str(data), target)
        norm = fit_normalisation(split["train"], features)
        stop_blocks = split["alpha"] + (split["beta"] if cfg.stop_on == "alpha+beta" else [])
        alpha = pad(whole(stop_blocks), norm)  # what early stopping judges
        if cfg.mode == "matlab":
            pieces = whole(split["train"])
            per_group, window = len(pieces), None  # one batch, full-sequence BPTT
        else:
            pieces = cut_pieces(split["train"], cfg.batch, cfg.burn_in)
            per_group, window = cfg.batch, cfg.window
        fixed = [pad(pieces, norm)] if len(pieces) <= per_group else None  # one batch, every epoch

        # ---- model ---------------------------------------------------------------------------
        torch.manual_seed(cfg.seed)  # weights, dropout
        rng = np.random.default_rng(cfg.seed)  # piece order
        model = CurvatureLSTM(len(features), cfg.hidden, cfg.dropout, cfg.linear_path, outputs)
        if cfg.init == "matlab":
            init_like_matlab(model)
        model.set_normalisation(norm)
        linear_start = None
        if cfg.linear_path:
            linear_start = init_linear_path(model, split, norm, cfg.linear_init)
        model.h0.requires_grad_(cfg.learn_init)
        model.c0.requires_grad_(cfg.learn_init)

        # ---- loop ----------------------------------------------------------------------------
        run = _Run(cfg, model, alpha, norm.target_std, progress, on_validate)
        model.train()
        while run.epoch < cfg.max_epochs and run.stop_reason is None:
            state: State | None = None
            groups = fixed or _shuffled_groups(pieces, per_group, rng, norm)
            for group, a, b in _windows(groups, window):
                if a == 0:
                    state = _start_state(model, group)
                assert state is not None
                state = run.step(group.x[:, a:b], group.z[:, a:b], group.mask[:, a:b], state)
                if run.stop_reason is not None:
                    break
            run.end_epoch()
        if not run.history or run.history[-1].iteration != run.iteration:
            run.validate(final=True)  # the last weights are always scored once
        train_s = time.perf_counter() - run.t0 - run.callback_s
        train_cpu_s = time.process_time() - run.cpu0
        last_state = copy.deepcopy(run.scored.state_dict())
        model.load_state_dict(run.best_state)
        model.eval()

        # ---- score ---------------------------------------------------------------------------
        preds = {s: predict(model, bs) for s, bs in split.items()}
        metrics: dict[str, Any] = {
            **scores(split, preds, target),
            "iterations": run.iteration,
            "epochs": run.epoch,
            "iterations_per_epoch": run.status.iterations_per_epoch,
            "best_iteration": run.best_iteration,
            "best_epoch": run.best_epoch,
            "validations": len(run.history),
            "stopped": run.stop_reason or "max_epochs",
            "train_wall_s": train_s,
            "train_cpu_s": train_cpu_s,  # process CPU time, callbacks included
            "samples_per_s": run.samples / train_s if train_s > 0 else math.nan,
            "dataset": str(Path(data).resolve()),
            "dataset_name": manifest.name,
            "rate_hz": manifest.rate_hz,
            "manifest_sha256": manifest_hash(data),
            "features": list(features),
            "units": manifest.units(features),
            "inputs": [f for f in features if f in manifest.inputs],
            "target": target,
            "rows": {s: int(sum(len(b) - b.n_context for b in bs)) for s, bs in split.items()},
            "linear_start": linear_start,  # "lstsq" or "zero" with a linear path
        }
        return TrainResult(
            config=cfg,
            features=features,
            normalisation=norm,
            model=model,
            last_state=last_state,
            history=run.history,
            losses=run.losses,
            metrics=metrics,
            predictions=preds,
            blocks=split,
        )


def ensemble(members: list[TrainResult]) -> TrainResult:
    """K trained members (one hidden size, seeds ``seed … seed + K − 1``, one dataset) as one
    :class:`CurvatureEnsemble`: σ̂'s scale fitted on α (95 % of the α errors within ±2σ̂),
    then α, β, train and test scored on the mean and the ±2σ̂ coverage of each split."""
    first = members[0]
    if any(m.config.hidden != first.config.hidden for m in members):
        raise TrainError("ensemble members must share their hidden size")
    models = [m.model for m in members]
    assert all(isinstance(m, CurvatureLSTM) for m in models)
    with torch.no_grad():
        model = CurvatureEnsemble(cast(list[CurvatureLSTM], models)).eval()
        split, alpha = first.blocks, first.blocks["alpha"]
        mean, raw = predict_spread(model, alpha)
        err = [torch.from_numpy((p - b.y_rad)[b.valid]) for b, p in zip(alpha, mean, strict=True)]
        spread = [torch.from_numpy(r[b.valid]) for b, r in zip(alpha, raw, strict=True)]
        scale = calibrate_sigma(torch.cat(err), torch.cat(spread))
        model.sigma_scale.fill_(scale)
        last = {"sigma_scale": model.sigma_scale.clone()} | {  # and the members' last weights
            f"members.{i}.{k}": v for i, m in enumerate(members) for k, v in m.last_state.items()
        }
        preds, sigmas = {}, {}
        for s, bs in split.items():
            preds[s], sigmas[s] = predict_spread(model, bs)
    cover = {s: coverage(split[s], preds[s], sigmas[s]) for s in split if split[s]}
    m0 = first.metrics
    metrics: dict[str, Any] = {
        **m0,
        **scores(split, preds, str(m0["target"])),
        # the members trained one after the other: their sums
        **{
            k: sum(m.metrics[k] for m in members)
            for k in ("iterations", "epochs", "train_wall_s", "train_cpu_s")
        },
        "samples_per_s": float(np.mean([m.metrics["samples_per_s"] for m in members])),
        "stopped": ",".join(sorted({m.metrics["stopped"] for m in members})),
        "best_iteration": None,
        "best_epoch": None,
        "ensemble": len(members),
        "sigma_scale": scale,
        "sigma_coverage_2": cover,
        "members": [{"seed": m.config.seed, **{k: m.metrics[k] for k in EACH}} for m in members],
    }
    return replace(  # the first member's features, normalisation, history and blocks
        first,
        config=replace(first.config, ensemble=len(members)),
        model=model,
        last_state=last,
        metrics=metrics,
        predictions=preds,
        baselines=[],
        members=members,
        sigmas=sigmas,
    )


def _shuffled_groups(
    pieces: list[Piece], per_group: int, rng: np.random.Generator, norm: Normalisation
) -> list[Padded]:
    """One epoch's batches: ``per_group`` pieces each, in a new random order every epoch."""
    order = rng.permutation(len(pieces))
    return [
        pad([pieces[i] for i in order[g : g + per_group]], norm)
        for g in range(0, len(pieces), per_group)
    ]


def _windows(groups: list[Padded], window: int | None) -> Iterator[tuple[Padded, int, int]]:
    """(batch, first step, end step) of every TBPTT window of an epoch, batch by batch; a
    window of None is the whole sequence."""
    for group in groups:
        length = group.x.shape[1]
        step = window or length
        for a in range(0, length, step):
            yield group, a, min(a + step, length)


def _start_state(model: CurvatureLSTM, group: Padded) -> State:
    """The state a batch starts from: sequences that begin a session start from the model's
    initial state (learned or zero), the others from a copy that passes no gradient back."""
    h0, c0 = model.initial_state(group.x.shape[0])
    first = group.session_start[:, None]
    return (
        torch.where(first, h0, h0.detach())[None],
        torch.where(first, c0, c0.detach())[None],
    )


class _Run:
    """What changes while one model trains: the counters, the optimiser and its rate, early
    stopping and the best weights so far. :meth:`step` is one iteration, :meth:`validate` one
    α validation; ``stop_reason`` is set when training should stop."""

    def __init__(
        self,
        cfg: TrainConfig,
        model: CurvatureLSTM,
        alpha: Padded,
        target_std: float | tuple[float, ...],
        progress: Callable[[Status], None] | None,
        on_validate: Callable[[CurvatureLSTM, Validation], bool | None] | None,
    ) -> None:
        self.cfg, self.model, self.alpha, self.target_std = cfg, model, alpha, target_std
        self.progress, self.on_validate = progress, on_validate
        self.lr = cfg.lr
        self.opt = make_optimizer(model, cfg, self.lr)
        # the weights that are validated and kept: the trained ones, or their moving average
        self.scored = copy.deepcopy(model) if cfg.ema > 0 else model
        self.stopper = EarlyStopping(cfg.patience, cfg.min_delta)
        self.drops_left = cfg.lr_drops if cfg.lr_drop < 1 else 0
        self.best_state = copy.deepcopy(self.scored.state_dict())
        self.best_iteration = self.best_epoch = 0
        self.iteration = self.epoch = self.since_val = self.samples = 0
        self.history: list[Validation] = []
        self.losses: list[float] = []
        self.status = Status(patience_left=cfg.patience)
        self.stop_reason: str | None = None  # "early_stop" or "callback"; None: max_epochs
        self.callback_s = 0.0
        self.t0, self.cpu0 = time.perf_counter(), time.process_time()

    def step(self, x: torch.Tensor, z: torch.Tensor, m: torch.Tensor, state: State) -> State:
        """One TBPTT iteration on a window: half-MSE on the masked rows, Adam step, the moving
        average; returns the (detached) state to carry into the next window. A window with
        no row in the loss (burn-in, padding) only carries the state."""
        model, cfg = self.model, self.cfg
        n = m.sum()
        if n == 0:
            with torch.no_grad():
                _, state = model.forward_z(x, state)
            return state
        pred, (h, c) = model.forward_z(x, state)
        loss = masked_half_mse(pred, z, m)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        self.opt.step()
        if self.scored is not model:  # exponential moving average, warmed up
            decay = min(cfg.ema, (1 + self.iteration) / (10 + self.iteration))
            with torch.no_grad():
                for pe, p in zip(self.scored.parameters(), model.parameters(), strict=True):
                    pe.lerp_(p, 1 - decay)
        self.iteration += 1
        self.since_val += 1
        self.samples += int(n)
        value = float(loss.detach())
        if not math.isfinite(value):
            raise TrainError(
                f"training diverged: the loss is {value} at iteration {self.iteration} "
                f"(learning rate {self.lr:g}); no model is kept"
            )
        self.losses.append(value)
        self.status.iteration, self.status.loss = self.iteration, value
        if self.progress is not None:
            self.progress(self.status)
        if cfg.val_unit == "iteration" and self.iteration % cfg.val_every == 0:
            self.validate()
        return (h.detach(), c.detach())

    def end_epoch(self) -> None:
        self.epoch += 1
        self.status.epoch = self.epoch
        if self.epoch == 1:
            self.status.iterations_per_epoch = self.iteration
            self.status.max_iterations = self.iteration * self.cfg.max_epochs
        due = self.cfg.val_unit == "epoch" and self.epoch % self.cfg.val_every == 0
        if self.stop_reason is None and due:
            self.validate()

    def validate(self, final: bool = False) -> None:
        """Score α and update early stopping; sets ``stop_reason`` when training should stop
        (never for the ``final`` scoring of the last weights). When the patience runs out
        and a rate drop is left, continue from the best weights at the smaller rate."""
        cfg, stopper = self.cfg, self.stopper
        rmse = alpha_rmse_deg(self.scored, self.alpha, self.target_std)
        improved = stopper.update(rmse)
        if improved:
            self.best_state = copy.deepcopy(self.scored.state_dict())
            self.best_iteration, self.best_epoch = self.iteration, self.epoch
        recent = self.losses[len(self.losses) - self.since_val :] if self.since_val else [math.nan]
        record = Validation(
            iteration=self.iteration,
            epoch=self.epoch,
            alpha_rmse_deg=rmse,
            train_loss=float(np.mean(recent)),
            best=improved,
            patience_left=stopper.left,
            lr=self.lr,
            wall_s=time.perf_counter() - self.t0 - self.callback_s,
        )
        self.history.append(record)
        self.since_val = 0
        self.status.alpha_rmse_deg, self.status.best_rmse_deg = rmse, stopper.best
        self.status.patience_left = stopper.left
        if self.on_validate is not None:
            tc = time.perf_counter()
            halt = self.on_validate(self.scored, record)
            self.callback_s += time.perf_counter() - tc
            if halt and not final:
                self.stop_reason = "callback"
                return
        if final or not stopper.stop:
            return
        if self.drops_left > 0:  # continue from the best weights with a smaller rate
            self.drops_left -= 1
            self.lr *= cfg.lr_drop
            self.model.load_state_dict(self.best_state)
            self.scored.load_state_dict(self.best_state)
            self.opt = make_optimizer(self.model, cfg, self.lr)
            stopper.bad = 0
            self.status.patience_left = stopper.left
            return
        self.stop_reason = "early_stop"

"""The training loop: config → data → model → iterate (validate on α, stop early, keep the best
apart from the last) → score. :func:`train` trains one model; :func:`fit` trains one per hidden
size, adds the baselines, picks the smallest β RMSE and saves ``models/NAME/``.

Read :func:`train` top to bottom; every option is explained in :mod:`skinlearn.train.config`.
"""

from __future__ import annotations

import contextlib
import copy
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from queue import Empty
from typing import Any

import numpy as np
import torch

from skinlearn.data.schema import manifest_hash
from skinlearn.train import TrainError
from skinlearn.train.baselines import BaselineResult, run_baselines
from skinlearn.train.config import TrainConfig
from skinlearn.train.data import (
    Block,
    Normalisation,
    Padded,
    blocks,
    cut_pieces,
    fit_normalisation,
    load,
    pad,
    whole,
)
from skinlearn.train.evaluate import predict, rmse_deg, torch_settings
from skinlearn.train.model import CurvatureLSTM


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
    model: CurvatureLSTM  # best α weights
    last_state: dict[str, torch.Tensor]  # weights at the last iteration
    history: list[Validation]
    losses: list[float]  # training half-MSE per iteration
    metrics: dict[str, Any]
    predictions: dict[str, list[np.ndarray]] = field(default_factory=dict)
    blocks: dict[str, list[Block]] = field(default_factory=dict)
    baselines: list[BaselineResult] = field(default_factory=list)  # set by fit()


def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch (weights, dropout) and numpy (piece order)."""
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


SCORED = ("train", "alpha", "beta", "test")


def split_blocks(table: Any, features: tuple[str, ...], where: str) -> dict[str, list[Block]]:
    """The train, α, β and test blocks; errors name what is missing. α, β and test blocks
    carry their session's earlier rows as unscored context (see ``data.blocks``)."""
    out = {s: blocks(table, features, s, context=s != "train") for s in SCORED}
    if not any(out[s] for s in ("train", "alpha", "beta")):
        raise TrainError(
            f"{where}: has no train/alpha/beta splits (only {sorted(set(table['split']))}); "
            "build it with splits, or use it with `skinlearn evaluate`"
        )
    if not out["train"] or not any(b.valid.any() for b in out["train"]):
        raise TrainError(f"{where}: the training split is empty (no valid train rows)")
    for s in ("alpha", "beta"):
        if not out[s] or not any(b.valid.any() for b in out[s]):
            raise TrainError(
                f"{where}: no valid rows in the {s} split "
                f"({'early stopping' if s == 'alpha' else 'model selection'} needs it)"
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


def make_optimizer(model: CurvatureLSTM, cfg: TrainConfig, lr: float) -> torch.optim.Adam:
    """Adam with coupled L2 on the weights only (MATLAB's BiasL2Factor is 0; the learned
    initial state is not decayed either)."""
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    weights = [p for n, p in named if "weight" in n]
    others = [p for n, p in named if "weight" not in n]
    return torch.optim.Adam(
        [
            {"params": weights, "weight_decay": cfg.weight_decay},
            {"params": others, "weight_decay": 0.0},
        ],
        lr=lr,
    )


@torch.no_grad()
def alpha_rmse_deg(model: CurvatureLSTM, batch: Padded, target_std: float) -> float:
    """RMSE on α in degrees, full sequences from a zero state, dropout off."""
    model.eval()
    z, _ = model.forward_z(batch.x)
    model.train()
    mse = float(((z - batch.z) ** 2 * batch.mask).sum() / batch.mask.sum())
    return math.degrees(math.sqrt(mse) * target_std)


def train(
    cfg: TrainConfig,
    data: str | Path,
    progress: Callable[[Status], None] | None = None,
    on_validate: Callable[[CurvatureLSTM, Validation], bool | None] | None = None,
) -> TrainResult:
    """Train one model on the dataset folder ``data``. ``progress`` is called after every
    iteration; ``on_validate`` after every α validation with the scored weights (its own time
    is not counted; if it returns True, training stops there). Runs with ``cfg.threads``
    torch threads and deterministic kernels, and restores the caller's settings after."""
    with torch_settings(cfg.threads, deterministic=True):
        return _train(cfg, data, progress, on_validate)


def _train(
    cfg: TrainConfig,
    data: str | Path,
    progress: Callable[[Status], None] | None,
    on_validate: Callable[[CurvatureLSTM, Validation], bool | None] | None,
) -> TrainResult:
    # ---- data -------------------------------------------------------------------------
    table, manifest = load(data)
    features = tuple(manifest.features)
    missing = [f for f in features if f not in table.columns]
    if missing:
        raise TrainError(f"{data}: manifest features {missing} are not table columns")
    split = split_blocks(table, features, str(data))
    norm = fit_normalisation(split["train"], features)
    alpha = pad(whole(split["alpha"]), norm)
    if cfg.mode == "matlab":
        pieces = whole(split["train"])
        per_group, window = len(pieces), None  # one batch, full-sequence BPTT
    else:
        pieces = cut_pieces(split["train"], cfg.batch, cfg.burn_in)
        per_group, window = cfg.batch, cfg.window
    fixed_groups = [pad(pieces, norm)] if len(pieces) <= per_group else None
    n_groups = math.ceil(len(pieces) / per_group)

    # ---- model ------------------------------------------------------------------------
    rng = seed_everything(cfg.seed)
    model = CurvatureLSTM(len(features), cfg.hidden, cfg.dropout)
    if cfg.init == "matlab":
        init_like_matlab(model)
    model.set_normalisation(norm)
    model.h0.requires_grad_(cfg.learn_init)
    model.c0.requires_grad_(cfg.learn_init)
    lr = cfg.lr
    opt = make_optimizer(model, cfg, lr)
    # the weights that are validated and kept: the trained ones, or their moving average
    scored = copy.deepcopy(model) if cfg.ema > 0 else model

    # ---- loop -------------------------------------------------------------------------
    stopper = EarlyStopping(cfg.patience, cfg.min_delta)
    drops_left = cfg.lr_drops if cfg.lr_drop < 1 else 0
    best_state = copy.deepcopy(scored.state_dict())
    best_iteration, best_epoch = 0, 0
    history: list[Validation] = []
    losses: list[float] = []
    status = Status(patience_left=cfg.patience)
    iteration, epoch, since_val, samples = 0, 0, 0, 0
    stop_reason = "max_epochs"
    callback_s = 0.0
    t0, cpu0 = time.perf_counter(), time.process_time()

    def validate(final: bool = False) -> bool:
        """Score α, update early stopping; True when training should stop."""
        nonlocal best_state, best_iteration, best_epoch, lr, opt, drops_left, since_val
        nonlocal callback_s, stop_reason
        rmse = alpha_rmse_deg(scored, alpha, norm.target_std)
        improved = stopper.update(rmse)
        if improved:
            best_state = copy.deepcopy(scored.state_dict())
            best_iteration, best_epoch = iteration, epoch
        recent = losses[len(losses) - since_val :] if since_val else [math.nan]
        record = Validation(
            iteration=iteration,
            epoch=epoch,
            alpha_rmse_deg=rmse,
            train_loss=float(np.mean(recent)),
            best=improved,
            patience_left=stopper.left,
            lr=lr,
            wall_s=time.perf_counter() - t0 - callback_s,
        )
        history.append(record)
        since_val = 0
        status.alpha_rmse_deg, status.best_rmse_deg = rmse, stopper.best
        status.patience_left = stopper.left
        if on_validate is not None:
            tc = time.perf_counter()
            halt = on_validate(scored, record)
            callback_s += time.perf_counter() - tc
            if halt and not final:
                stop_reason = "callback"
                return True
        if final or not stopper.stop:
            return False
        if drops_left > 0:  # continue from the best weights with a smaller rate
            drops_left -= 1
            lr *= cfg.lr_drop
            model.load_state_dict(best_state)
            scored.load_state_dict(best_state)
            opt = make_optimizer(model, cfg, lr)
            stopper.bad = 0
            status.patience_left = stopper.left
            return False
        stop_reason = "early_stop"
        return True

    model.train()
    stop = False
    while epoch < cfg.max_epochs and not stop:
        if fixed_groups is not None:
            groups = fixed_groups
        else:
            order = rng.permutation(len(pieces))
            groups = [
                pad([pieces[i] for i in order[g * per_group : (g + 1) * per_group]], norm)
                for g in range(n_groups)
            ]
        for group in groups:
            length = group.x.shape[1]
            step = window or length
            # sequences that begin a session start from the model's initial state (learned or
            # zero); the others from a copy that passes no gradient back to it
            h0, c0 = model.initial_state(group.x.shape[0])
            first = group.session_start[:, None]
            state = (
                torch.where(first, h0, h0.detach())[None],
                torch.where(first, c0, c0.detach())[None],
            )
            for s in range(0, length, step):
                x, z, m = (
                    group.x[:, s : s + step],
                    group.z[:, s : s + step],
                    group.mask[:, s : s + step],
                )
                n = m.sum()
                if n == 0:  # only burn-in or padding here: carry the state, no update
                    with torch.no_grad():
                        _, state = model.forward_z(x, state)
                    continue
                pred, (h, c) = model.forward_z(x, state)
                state = (h.detach(), c.detach())
                loss = 0.5 * ((pred - z) ** 2 * m).sum() / n
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()
                if scored is not model:  # exponential moving average, warmed up
                    decay = min(cfg.ema, (1 + iteration) / (10 + iteration))
                    with torch.no_grad():
                        for pe, p in zip(scored.parameters(), model.parameters(), strict=True):
                            pe.lerp_(p, 1 - decay)
                iteration += 1
                since_val += 1
                samples += int(n)
                losses.append(float(loss.detach()))
                status.iteration, status.loss = iteration, losses[-1]
                if progress is not None:
                    progress(status)
                if cfg.val_unit == "iteration" and iteration % cfg.val_every == 0 and validate():
                    stop = True
                    break
            if stop:
                break
        epoch += 1
        status.epoch = epoch
        if epoch == 1:
            status.iterations_per_epoch = iteration
            status.max_iterations = iteration * cfg.max_epochs
        if not stop and cfg.val_unit == "epoch" and epoch % cfg.val_every == 0 and validate():
            stop = True
    if not history or history[-1].iteration != iteration:
        validate(final=True)  # the last weights are always scored once
    train_s = time.perf_counter() - t0 - callback_s
    train_cpu_s = time.process_time() - cpu0
    last_state = copy.deepcopy(scored.state_dict())
    model.load_state_dict(best_state)
    model.eval()

    # ---- score ------------------------------------------------------------------------
    preds = {s: predict(model, bs) for s, bs in split.items()}
    rmse = {s: rmse_deg(split[s], preds[s]) for s in split}
    metrics: dict[str, Any] = {
        "alpha_rmse_deg": rmse["alpha"],
        "beta_rmse_deg": rmse["beta"],
        "test_rmse_deg": rmse["test"] if split["test"] else None,
        "train_rmse_deg": rmse["train"],
        "iterations": iteration,
        "epochs": epoch,
        "iterations_per_epoch": status.iterations_per_epoch,
        "best_iteration": best_iteration,
        "best_epoch": best_epoch,
        "validations": len(history),
        "stopped": stop_reason,
        "train_wall_s": train_s,
        "train_cpu_s": train_cpu_s,  # process CPU time, callbacks included
        "samples_per_s": samples / train_s if train_s > 0 else math.nan,
        "dataset": str(data),
        "dataset_name": manifest.name,
        "rate_hz": manifest.rate_hz,
        "manifest_sha256": manifest_hash(data),
        "features": list(features),
        "rows": {s: int(sum(len(b) - b.n_context for b in bs)) for s, bs in split.items()},
    }
    return TrainResult(
        config=cfg,
        features=features,
        normalisation=norm,
        model=model,
        last_state=last_state,
        history=history,
        losses=losses,
        metrics=metrics,
        predictions=preds,
        blocks=split,
    )


@dataclass
class FitReport:
    """The result of ``skinlearn train``: every candidate, the baselines, the choice."""

    out: Path
    candidates: list[TrainResult]
    chosen: TrainResult
    baselines: list[BaselineResult]
    wall_s: float


def _done(r: TrainResult) -> Status:
    m = r.metrics
    last = r.history[-1] if r.history else None
    return Status(
        iteration=m["iterations"],
        epoch=m["epochs"],
        alpha_rmse_deg=last.alpha_rmse_deg if last is not None else math.nan,
        best_rmse_deg=min((v.alpha_rmse_deg for v in r.history), default=math.nan),
        patience_left=last.patience_left if last is not None else 0,
        iterations_per_epoch=m["iterations_per_epoch"],
        max_iterations=m["iterations"],
        done=True,
    )


def _train_in_child(cfg: TrainConfig, data: str | Path, queue: Any) -> TrainResult:
    """One candidate in a worker process; its progress goes to ``queue`` four times a second."""
    last = [0.0]

    def report(s: Status) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.25:
            last[0] = now
            queue.put((cfg.hidden, replace(s)))

    return train(cfg, data, report if queue is not None else None)


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _train_parallel(
    configs: list[TrainConfig],
    data: str | Path,
    progress: Callable[[int, Status], None] | None,
    jobs: int,
) -> list[TrainResult]:
    """Train ``configs`` in ``jobs`` spawned processes; results in the order of ``configs``.

    The first error (a worker's, or the progress callback's) cancels the candidates not yet
    started, stops waiting for the running ones and is raised at once. Spawned workers
    re-import the caller's main module: scripts that call this need the usual
    ``if __name__ == "__main__":`` guard."""
    ctx = multiprocessing.get_context("spawn")  # not fork: torch's thread pools do not survive it
    with contextlib.ExitStack() as stack:
        queue: Any = None
        if progress is not None:
            queue = stack.enter_context(ctx.Manager()).Queue()
        pool = ProcessPoolExecutor(jobs, mp_context=ctx)
        try:
            futures = [pool.submit(_train_in_child, c, data, queue) for c in configs]
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                while progress is not None:
                    try:
                        h, st = queue.get_nowait()
                    except Empty:
                        break
                    progress(h, st)
                for f in finished:
                    r = f.result()  # a worker's error is raised here
                    if progress is not None:
                        progress(r.config.hidden, _done(r))
        except BaseException:
            # a running candidate would otherwise train on for minutes, and the interpreter
            # waits for it at exit; the executor has no public way to stop a running call
            workers = getattr(pool, "_processes", None) or {}
            for worker in list(workers.values()):
                worker.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
        return [f.result() for f in futures]


def fit(
    data: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    hidden: Sequence[int] | None = None,
    progress: Callable[[int, Status], None] | None = None,
    baselines: bool = True,
    jobs: int = 1,
) -> FitReport:
    """Train one model per hidden size (default: ``cfg.hidden`` alone), pick the smallest β
    RMSE, run the baselines, save the chosen model in ``out`` (and each candidate in
    ``out/candidates/hH`` when there are several). ``progress(hidden, status)`` follows
    training; its last call for a candidate has ``status.done``.

    ``jobs``: how many candidates train at once, each in its own process with ``cfg.threads``
    torch threads; 1 (the default) trains them one after the other in this process, 0 takes
    one per CPU this process may use (the CLI's default). A candidate's result does not depend
    on ``jobs``: each is seeded alone and runs the same kernels with the same thread count.
    """
    from skinlearn.train import artifacts

    hidden = (cfg.hidden,) if hidden is None else tuple(hidden)
    if not hidden:
        raise TrainError("no hidden sizes given")
    if jobs < 0:
        raise TrainError(f"jobs must be >= 0 (0: one per CPU), got {jobs}")
    jobs = min(len(hidden), jobs or _usable_cpus())
    t0 = time.perf_counter()
    configs = [replace(cfg, hidden=h) for h in hidden]
    if jobs == 1:
        results = []
        for c in configs:
            cb = None if progress is None else (lambda s, h=c.hidden: progress(h, s))
            results.append(train(c, data, cb))
            if progress is not None:
                progress(c.hidden, _done(results[-1]))
    else:
        results = _train_parallel(configs, data, progress, jobs)
    chosen = min(results, key=lambda r: (r.metrics["beta_rmse_deg"], r.config.hidden))
    base = run_baselines(chosen.blocks, chosen.metrics["rate_hz"]) if baselines else []
    wall = time.perf_counter() - t0
    out = Path(out)
    for r in results:
        r.metrics["chosen_hidden"] = chosen.config.hidden
        r.metrics["candidates"] = {
            str(c.config.hidden): c.metrics["beta_rmse_deg"] for c in results
        }
        r.metrics["baselines"] = {b.name: b.to_dict() for b in base}
        r.baselines = base
        r.metrics["fit_wall_s"] = wall
    if len(results) > 1:
        for r in results:
            artifacts.save(out / "candidates" / f"h{r.config.hidden}", r)
    artifacts.save(out, chosen)
    return FitReport(out=out, candidates=results, chosen=chosen, baselines=base, wall_s=wall)

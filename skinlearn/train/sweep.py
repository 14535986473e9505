"""``skinlearn train``'s model selection: one model per hidden size, the baselines, the choice.

:func:`fit` trains a candidate per hidden size (:func:`skinlearn.train.loop.train`) — with
``ensemble`` K > 1, K members per hidden size from K seeds, combined by
:func:`skinlearn.train.loop.ensemble` — one after the other or in a pool of worker processes,
keeps the smallest β RMSE (an ensemble's: of its mean), fits the two baselines on the same
blocks and saves the chosen model in ``models/NAME/``. A run's result does not depend on how
many train at once: each is seeded alone and runs the same kernels with the same thread count
(tested bit for bit).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from queue import Empty
from typing import Any

from skinlearn.train import TrainError, artifacts
from skinlearn.train.baselines import BaselineResult, run_baselines
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status, TrainResult, ensemble, train

Progress = Callable[[str, Status], None]  # (run label, status)


def label(cfg: TrainConfig) -> str:
    """A training run's label in progress displays: ``H=30``, or ``H=30 s2`` for the
    ensemble member trained from seed 2."""
    return f"H={cfg.hidden}" if cfg.ensemble == 1 else f"H={cfg.hidden} s{cfg.seed}"


@dataclass
class FitReport:
    """The result of ``skinlearn train``: every candidate, the baselines, the choice."""

    out: Path
    candidates: list[TrainResult]
    chosen: TrainResult
    baselines: list[BaselineResult]
    wall_s: float


def fit(
    data: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    hidden: Sequence[int] | None = None,
    progress: Progress | None = None,
    baselines: bool = True,
    jobs: int = 1,
) -> FitReport:
    """Train one model (``cfg.ensemble`` > 1: one ensemble) per hidden size (default:
    ``cfg.hidden`` alone), pick the smallest β RMSE, run the baselines, save the chosen model
    in ``out`` (and each candidate in ``out/candidates/hH`` when there are several).
    ``progress(label, status)`` follows training (:func:`label`); its last call for a run has
    ``status.done``.

    ``jobs``: how many runs (members) train at once, each in its own process with
    ``cfg.threads`` torch threads; 1 (the default) trains them one after the other in this
    process, 0 takes one per CPU this process may use (the CLI's default).
    """
    hidden = (cfg.hidden,) if hidden is None else tuple(hidden)
    if not hidden:
        raise TrainError("no hidden sizes given")
    if jobs < 0:
        raise TrainError(f"jobs must be >= 0 (0: one per CPU), got {jobs}")
    k = cfg.ensemble
    configs = [replace(cfg, hidden=h, seed=cfg.seed + i) for h in hidden for i in range(k)]
    jobs = min(len(configs), jobs or usable_cpus())
    t0 = time.perf_counter()
    if jobs == 1:
        runs = [_train_here(c, data, progress) for c in configs]
    else:
        runs = _train_parallel(configs, data, progress, jobs)
    results = runs if k == 1 else [ensemble(runs[i : i + k]) for i in range(0, len(runs), k)]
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


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def done_status(r: TrainResult) -> Status:
    """The last status of a finished candidate (``done`` set)."""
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


def _train_here(cfg: TrainConfig, data: str | Path, progress: Progress | None) -> TrainResult:
    """One candidate in this process."""
    if progress is None:
        return train(cfg, data)
    result = train(cfg, data, lambda s: progress(label(cfg), s))
    progress(label(cfg), done_status(result))
    return result


# -- the worker processes ---------------------------------------------------------------------
# Workers send their candidates' progress through one queue, handed over when each process
# starts (a multiprocessing queue cannot be passed with a task).

_worker_queue: Any = None


def _worker_init(queue: Any) -> None:
    global _worker_queue
    _worker_queue = queue


def _train_in_worker(cfg: TrainConfig, data: str | Path, report: bool) -> TrainResult:
    """One candidate in a worker process; its progress goes to the queue four times a
    second."""
    last = 0.0

    def send(s: Status) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= 0.25:
            last = now
            _worker_queue.put((label(cfg), replace(s)))

    return train(cfg, data, send if report else None)


def _train_parallel(
    configs: list[TrainConfig], data: str | Path, progress: Progress | None, jobs: int
) -> list[TrainResult]:
    """Train ``configs`` in ``jobs`` spawned processes; results in the order of ``configs``.

    The first error (a worker's, or the progress callback's) cancels the candidates not yet
    started, stops the workers still training and is raised at once. Spawned workers
    re-import the caller's main module: scripts that call this need the usual
    ``if __name__ == "__main__":`` guard."""
    ctx = multiprocessing.get_context("spawn")  # not fork: torch's thread pools do not survive it
    queue = ctx.Queue()
    finished: set[str] = set()  # runs whose last status has been shown
    before = {p.pid for p in multiprocessing.active_children()}
    pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init, initargs=(queue,))

    def drain() -> None:
        while progress is not None:
            try:
                name, status = queue.get_nowait()
            except Empty:
                return
            if name not in finished:  # a report that arrives after the result is dropped
                progress(name, status)

    try:
        futures: list[Future[TrainResult]] = [
            pool.submit(_train_in_worker, c, data, progress is not None) for c in configs
        ]
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for f in done:
                r = f.result()  # a worker's error is raised here
                finished.add(label(r.config))
                if progress is not None:
                    progress(label(r.config), done_status(r))
        drain()
    except BaseException:
        # a running candidate would otherwise train on for minutes, and the interpreter
        # waits for it at exit; the executor has no public way to stop a running call, so
        # the processes started since the pool was made (its workers) are terminated
        for child in multiprocessing.active_children():
            if child.pid not in before:
                child.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        queue.close()
    pool.shutdown()
    return [f.result() for f in futures]

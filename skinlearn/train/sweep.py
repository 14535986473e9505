"""``skinlearn train``'s model selection: one model per hidden size, the baselines, the choice.

:func:`fit` trains a candidate per hidden size (:func:`skinlearn.train.loop.train`) — with
``ensemble`` K > 1, K members per hidden size from K seeds, combined by
:func:`skinlearn.train.loop.ensemble` and chosen on the mean's β — on one of
the backends of :mod:`skinlearn.train.backends` (this process, a pool of local processes, or
Ray), keeps the smallest β RMSE, fits the two baselines on the same blocks and saves the chosen
model in ``models/NAME/``. A candidate's result does not depend on the backend or on how many
train at once: each is seeded alone and runs the same kernels with the same thread count
(tested bit for bit). A candidate that fails is reported (:attr:`FitReport.failed`, and
``failed_candidates`` in metrics.json) and the choice is made among the others; only when
every candidate fails is the first one's error raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from skinlearn.train import TrainError, artifacts
from skinlearn.train.backends import BackendName, Task, describe, run
from skinlearn.train.baselines import BaselineResult, run_baselines
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status, TrainResult, ensemble

Progress = Callable[[str, Status], None]  # (run label, status)


def label(cfg: TrainConfig) -> str:
    """A training run's label in progress displays: ``H=30``, or ``H=30 s2`` for the
    ensemble member trained from seed 2."""
    return f"H={cfg.hidden}" if cfg.ensemble == 1 else f"H={cfg.hidden} s{cfg.seed}"


#: the metric that chooses among the candidates, by ``TrainConfig.stop_on``: the one early
#: stopping did not see (β), or with pooled stopping the same pooled α + β
SELECTION_KEY = {"alpha": "beta_rmse_deg", "alpha+beta": "alpha_beta_rmse_deg"}


def selection_rmse(r: TrainResult) -> float:
    """The RMSE (degrees) a candidate is chosen on (:data:`SELECTION_KEY`)."""
    return float(r.metrics[SELECTION_KEY[r.config.stop_on]])


@dataclass(frozen=True)
class Failure:
    """A candidate that did not train: its hidden size, the error's line, where it ran."""

    hidden: int
    error: str
    where: dict[str, Any]


@dataclass
class FitReport:
    """The result of ``skinlearn train``: every candidate, the baselines, the choice."""

    out: Path
    candidates: list[TrainResult]
    chosen: TrainResult
    baselines: list[BaselineResult]
    wall_s: float
    failed: list[Failure] = field(default_factory=list)
    backend: str = "local"


def fit(
    data: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    hidden: Sequence[int] | None = None,
    progress: Progress | None = None,
    baselines: bool = True,
    jobs: int = 1,
    backend: BackendName = "local",
    address: str | None = None,
) -> FitReport:
    """Train one model (``cfg.ensemble`` > 1: one ensemble of that many seeds) per hidden size
    (default: ``cfg.hidden`` alone), pick the smallest β RMSE, run the baselines, save the
    chosen model in ``out`` (and each candidate in ``out/candidates/hH`` when there are
    several). ``progress(label, status)`` follows training (:func:`label`); its last call for
    a run has ``status.done``. A hidden size with a failed member is a failed candidate.

    ``jobs``: how many runs (members) train at once, each in its own process with ``cfg.threads``
    torch threads; 1 (the default) trains them one after the other in this process, 0 takes
    one per CPU this process may use (the CLI's default). ``backend="ray"`` runs each
    candidate as a Ray task: on a Ray started here with ``jobs`` CPUs, or on the cluster at
    ``address`` (:mod:`skinlearn.train.backends`). Each candidate's metrics.json says where it
    ran (``ran_on``).
    """
    hidden = (cfg.hidden,) if hidden is None else tuple(hidden)
    if not hidden:
        raise TrainError("no hidden sizes given")
    t0 = time.perf_counter()
    k = cfg.ensemble
    configs = [replace(cfg, hidden=h, seed=cfg.seed + i) for h in hidden for i in range(k)]
    tasks = [Task(key=label(c), cfg=c) for c in configs]

    def report(key: Hashable, status: Status) -> None:
        assert progress is not None and isinstance(key, str)
        progress(key, status)

    outcomes = run(tasks, data, progress and report, backend=backend, jobs=jobs, address=address)
    if not any(o.ok for o in outcomes):
        error = outcomes[0].error
        assert error is not None
        raise error
    results: list[TrainResult] = []
    failed: list[Failure] = []
    for i in range(0, len(outcomes), k):  # one hidden size: its members, in seed order
        group = outcomes[i : i + k]
        bad = next((o for o in group if o.error is not None), None)
        if bad is not None and bad.error is not None:  # a member missing: not that ensemble
            failed.append(Failure(bad.task.cfg.hidden, describe(bad.error), bad.where))
            continue
        for o in group:
            assert o.result is not None
            o.result.metrics["ran_on"] = o.where
        members = [o.result for o in group if o.result is not None]
        results.append(members[0] if k == 1 else ensemble(members))
    if not results:
        raise TrainError(f"every hidden size lost a member: {failed[0].error}")
    chosen = min(results, key=lambda r: (selection_rmse(r), r.config.hidden))
    base = run_baselines(chosen.blocks, chosen.metrics["rate_hz"]) if baselines else []
    wall = time.perf_counter() - t0
    out = Path(out)
    for r in results:
        r.metrics["chosen_hidden"] = chosen.config.hidden
        r.metrics["candidates"] = {str(c.config.hidden): selection_rmse(c) for c in results}
        r.metrics["chosen_on"] = SELECTION_KEY[cfg.stop_on]
        r.metrics["failed_candidates"] = {
            str(f.hidden): {"error": f.error, "ran_on": f.where} for f in failed
        }
        r.metrics["baselines"] = {b.name: b.to_dict() for b in base}
        r.baselines = base
        r.metrics["fit_wall_s"] = wall
    if len(hidden) > 1:
        for r in results:
            artifacts.save(out / "candidates" / f"h{r.config.hidden}", r)
    artifacts.save(out, chosen)
    return FitReport(out=out, candidates=results, chosen=chosen, baselines=base, wall_s=wall,
                     failed=failed, backend=backend)  # fmt: skip

"""``skinlearn train``'s sweep grid and model selection: datasets × hidden sizes × learning
rates × seeds, the baselines, the choice.

:func:`sweep` trains one candidate per point of the grid (:func:`skinlearn.train.loop.train`)
— with ``ensemble`` K > 1, K members per point from seeds ``seed … seed + K − 1``, combined by
:func:`skinlearn.train.loop.ensemble` — all in one call of
:func:`skinlearn.train.backends.run` (a result does not depend on the backend).

The choice, per dataset: a *setting* is a (hidden size, learning rate); its score is the mean
over its seeds of the β RMSE (α and β pooled with ``stop_on = "alpha+beta"``:
:data:`SELECTION_KEY`). The setting with the smallest mean is chosen (ties: the smaller hidden
size, then the smaller rate), and of its seeds the one with the smallest score is the model
saved. With one seed and one rate that is the smallest score over the hidden sizes, ties to
the smaller size.
A candidate that fails is reported (:attr:`FitReport.failed`, ``failed_candidates`` in
metrics.json); a setting that lost a seed is chosen only when no setting has all of its seeds.
:func:`fit` is the one-dataset sweep; it raises the first error when every candidate fails,
:func:`sweep` reports such a dataset as lost and keeps the others.

For a dataset with n > 1 targets (an n-segment recording: one model with n outputs), the
baselines also hold the per-segment alternative (:func:`fit_per_segment`), scored in
metrics.json's ``per_segment_baseline`` beside the n-output model's
``<split>_rmse_deg_per_output``.
"""

from __future__ import annotations

import itertools
import math
import re
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, cast

from skinlearn.train import TrainError, artifacts, backends
from skinlearn.train.backends import BackendName, Outcome, Task, describe, run
from skinlearn.train.baselines import BaselineResult, run_baselines
from skinlearn.train.config import TrainConfig
from skinlearn.train.loop import Status, TrainResult, ensemble, train

Progress = Callable[[str, Status], None]  # (run label, status)
Failed = Callable[[str, str], None]  # (run label, the error's line), as soon as it failed
SCORES = ("alpha_rmse_deg", "beta_rmse_deg", "test_rmse_deg", "train_rmse_deg")
MAX_TRAININGS = 10_000  # a grid larger than this is refused (a typo in a range, most likely)


@dataclass(frozen=True)
class Grid:
    """What a sweep varies: hidden sizes, learning rates and seeds (each distinct, in the
    order given); every combination is a candidate."""

    hidden: tuple[int, ...]
    lr: tuple[float, ...]
    seed: tuple[int, ...]

    def __post_init__(self) -> None:
        for what, values in (("hidden sizes", self.hidden), ("learning rates", self.lr),
                             ("seeds", self.seed)):  # fmt: skip
            if not values:
                raise TrainError(f"no {what} given")
            if len(set(values)) != len(values):
                raise TrainError(f"{what} repeat: {', '.join(f'{v:g}' for v in values)}")

    def configs(self, cfg: TrainConfig) -> list[TrainConfig]:
        """Every candidate's config, hidden size first, then rate, then seed."""
        return [replace(cfg, hidden=h, lr=lr, seed=s)
                for h in self.hidden for lr in self.lr for s in self.seed]  # fmt: skip

    def name(self, cfg: TrainConfig) -> str:
        """A candidate's name (its folder is ``candidates/h<name>``): the hidden size, and the
        rate and the seed where the grid has several: ``30``, ``30-lr0.003-s2``."""
        parts = [str(cfg.hidden)]
        if len(self.lr) > 1:
            parts.append(f"lr{cfg.lr:g}")
        if len(self.seed) > 1:
            parts.append(f"s{cfg.seed}")
        return "-".join(parts)

    def to_dict(self) -> dict[str, list[Any]]:
        return {"hidden": list(self.hidden), "lr": list(self.lr), "seed": list(self.seed)}


def label(cfg: TrainConfig, grid: Grid | None = None, dataset: str | None = None) -> str:
    """A training run's label in progress displays: ``H=30``, with the rate where the grid
    has several (``H=30 lr=0.003``), the seed where it has several or the run is an ensemble
    member (``H=30 s2``), and the dataset's name first where there are several."""
    parts = [] if dataset is None else [dataset]
    parts.append(f"H={cfg.hidden}")
    if grid is not None and len(grid.lr) > 1:
        parts.append(f"lr={cfg.lr:g}")
    if cfg.ensemble > 1 or (grid is not None and len(grid.seed) > 1):
        parts.append(f"s{cfg.seed}")
    return " ".join(parts)


#: the metric that chooses among the candidates, by ``TrainConfig.stop_on``: the one early
#: stopping did not see (β), or with pooled stopping the same pooled α + β
SELECTION_KEY = {"alpha": "beta_rmse_deg", "alpha+beta": "alpha_beta_rmse_deg"}


def selection_rmse(r: TrainResult) -> float:
    """The RMSE (degrees) a candidate is chosen on (:data:`SELECTION_KEY`)."""
    return float(r.metrics[SELECTION_KEY[r.config.stop_on]])


@dataclass(frozen=True)
class Failure:
    """A candidate that did not train: its point of the grid, name, error's line, where it
    ran."""

    hidden: int
    lr: float
    seed: int
    name: str
    error: str
    where: dict[str, Any]


@dataclass(frozen=True)
class Spread:
    """A score over a setting's seeds: mean, sample standard deviation (None for one seed),
    lowest, highest, how many."""

    mean: float
    sd: float | None
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, values: Sequence[float | None]) -> Spread | None:
        """The spread of the values that are numbers (None when none is)."""
        vs = [v for v in values if v is not None and math.isfinite(v)]
        if not vs:
            return None
        sd = statistics.stdev(vs) if len(vs) > 1 else None
        return cls(statistics.fmean(vs), sd, min(vs), max(vs), len(vs))


@dataclass
class Setting:
    """One (hidden size, learning rate) of a dataset's sweep: its trained seeds and its
    failed ones."""

    hidden: int
    lr: float
    runs: list[TrainResult] = field(default_factory=list)  # in seed order
    failed: list[Failure] = field(default_factory=list)

    def spread(self, score: str) -> Spread | None:
        return Spread.of([r.metrics[score] for r in self.runs])

    def to_dict(self) -> dict[str, Any]:
        return {
            "hidden": self.hidden,
            "lr": self.lr,
            "seeds": [r.config.seed for r in self.runs],
            "failed_seeds": [f.seed for f in self.failed],
            **{s: _asdict(self.spread(s)) for s in (*SCORES, "iterations")},
        }


def _asdict(s: Spread | None) -> dict[str, Any] | None:
    return None if s is None else asdict(s)


@dataclass
class FitReport:
    """One dataset's sweep: every candidate, the settings, the baselines, the choice."""

    out: Path
    candidates: list[TrainResult]
    chosen: TrainResult
    baselines: list[BaselineResult]
    wall_s: float
    failed: list[Failure] = field(default_factory=list)
    backend: str = "local"
    grid: Grid | None = None
    settings: list[Setting] = field(default_factory=list)

    @property
    def chosen_setting(self) -> Setting:
        c = self.chosen.config
        return next(s for s in self.settings if (s.hidden, s.lr) == (c.hidden, c.lr))

    def name(self, r: TrainResult) -> str:
        return self.grid.name(r.config) if self.grid is not None else str(r.config.hidden)


class SweepInterrupted(KeyboardInterrupt):
    """A sweep cut short (Ctrl-C, SIGTERM): the candidates that had finished are saved in
    ``saved`` (their ``candidates/h<name>`` folders) out of ``candidates``; nothing chosen."""

    def __init__(self, saved: list[Path], candidates: int) -> None:
        super().__init__(f"{len(saved)} of {candidates} candidates saved")
        self.saved, self.candidates = saved, candidates


@dataclass
class SweepReport:
    """A sweep over several datasets: one report per dataset that trained, the first error
    of each dataset where every candidate failed (nothing is saved for it)."""

    reports: list[FitReport]
    lost: dict[Path, BaseException]
    wall_s: float
    backend: str


def fit(data: str | Path, out: str | Path, cfg: TrainConfig, **options: Any) -> FitReport:
    """The sweep of one dataset (:func:`sweep`, the same keyword ``options``); raises the
    first candidate's error when every candidate failed (nothing is saved then)."""
    result = sweep([Path(data)], [Path(out)], cfg, **options)
    if result.lost:
        raise next(iter(result.lost.values()))
    return result.reports[0]


def sweep(
    datasets: Sequence[Path],
    outs: Sequence[Path],
    cfg: TrainConfig,
    hidden: Sequence[int] | None = None,
    progress: Progress | None = None,
    baselines: bool = True,
    jobs: int = 1,
    backend: BackendName = "local",
    address: str | None = None,
    seeds: Sequence[int] | None = None,
    lrs: Sequence[float] | None = None,
    failed: Failed | None = None,
) -> SweepReport:
    """Train every (dataset, hidden size, learning rate, seed) candidate, choose per dataset
    (module docstring), run the baselines on the chosen model's blocks and save the chosen
    model in the dataset's ``outs`` folder (and every candidate in ``out/candidates/h<name>``
    when there are several, :meth:`Grid.name`). Defaults: ``cfg``'s hidden size, rate, seed.

    ``progress(label, status)`` follows training (:func:`label`); its last call for a run that
    trained has ``status.done``; ``failed(label, error)`` hears of a run that failed as soon
    as it did. A candidate with a failed ensemble member is a failed candidate.

    ``jobs``, ``backend`` and ``address`` say where the runs train, all in one call of
    :func:`skinlearn.train.backends.run`. Each candidate's metrics.json says where it ran
    (``ran_on``).
    """
    if len(datasets) != len(outs) or not datasets:
        raise TrainError("give one model folder per dataset")
    full = [Path(d).resolve() for d in datasets]
    twice = next((d for i, d in enumerate(full) if d in full[:i]), None)
    if twice is not None:
        raise TrainError(f"{twice}: the dataset is given twice")
    to = [Path(o).resolve() for o in outs]
    clash = next((o for i, o in enumerate(to) if o in to[:i]), None)
    if clash is not None:
        raise TrainError(f"{clash}: two datasets would write the same model folder")
    grid = Grid(
        tuple(hidden) if hidden is not None else (cfg.hidden,),
        tuple(lrs) if lrs is not None else (cfg.lr,),
        tuple(seeds) if seeds is not None else (cfg.seed,),
    )
    k = cfg.ensemble
    ordered = sorted(grid.seed)
    close = next(((a, b) for a, b in itertools.pairwise(ordered) if b - a < k), None)
    if close is not None:
        raise TrainError(
            f"seeds {close[0]} and {close[1]} are closer than the ensemble's {k} members "
            f"(an ensemble from seed s trains seeds s … s+{k - 1}); space the seeds by {k}"
        )
    try:
        configs = grid.configs(cfg)
    except ValueError as e:
        raise TrainError(str(e)) from e
    trainings = len(datasets) * len(configs) * k
    if trainings > MAX_TRAININGS:
        raise TrainError(f"the grid has {trainings} trainings, more than {MAX_TRAININGS}")
    t0 = time.perf_counter()
    names = [d.name for d in full]

    def tag(d: Path) -> str | None:
        """The dataset in a task's key: by its folder name, by its path where two are alike."""
        if len(datasets) == 1:
            return None
        return d.name if len(set(names)) == len(names) else str(d)

    tasks, place = [], {}
    for j, d in enumerate(datasets):
        for c in configs:
            for m in [replace(c, seed=c.seed + i) for i in range(k)]:
                tasks.append(Task(key=label(m, grid, tag(full[j])), cfg=m, data=Path(d)))
                place[tasks[-1].key] = (j, grid.name(c))
    arrived: dict[tuple[int, str], list[Outcome]] = defaultdict(list)
    built: list[dict[str, TrainResult]] = [{} for _ in datasets]  # candidates saved early

    def finished(o: Outcome) -> None:
        if failed is not None and o.error is not None:
            failed(str(o.task.key), describe(o.error))
        if o.result is not None:
            o.result.metrics["ran_on"] = o.where
        # a candidate is saved as soon as its last member is in: a sweep cut short keeps it
        j, name = place[o.task.key]
        group = arrived[j, name]
        group.append(o)
        if len(configs) > 1 and len(group) == k and all(m.ok for m in group):
            runs = sorted((m.result for m in group if m.result is not None),
                          key=lambda r: r.config.seed)  # fmt: skip
            try:
                result = runs[0] if k == 1 else ensemble(runs)
                artifacts.save(candidate_folder(Path(outs[j]), name), result)
            except (TrainError, ValueError):
                return  # not saved: the choice below meets the same error and reports it
            built[j][name] = result

    try:
        report = cast(backends.Progress | None, progress)  # the tasks' keys are labels
        outcomes = run(tasks, report, backend=backend, jobs=jobs,
                       address=address, finished=finished)  # fmt: skip
    except KeyboardInterrupt as e:
        saved = [candidate_folder(Path(outs[j]), name) for j in range(len(datasets))
                 for name in built[j]]  # fmt: skip
        raise SweepInterrupted(sorted(saved), len(datasets) * len(configs)) from e
    per_data = len(configs) * k
    reports: list[FitReport] = []
    lost: dict[Path, BaseException] = {}
    for j, d in enumerate(datasets):
        mine = outcomes[j * per_data : (j + 1) * per_data]
        if not any(o.ok for o in mine):
            error = mine[0].error
            assert error is not None
            lost[Path(d)] = error
            continue
        groups = [mine[i : i + k] for i in range(0, len(mine), k)]
        try:
            chosen = _choose(
                groups, grid, Path(d), Path(outs[j]), baselines, backend, t0, progress, built[j]
            )
            reports.append(chosen)
        except TrainError as e:  # every candidate lost an ensemble member
            lost[Path(d)] = e
    return SweepReport(reports, lost, time.perf_counter() - t0, backend)


def candidate_folder(out: Path, name: str) -> Path:
    """Where a sweep keeps the candidate ``name`` (:meth:`Grid.name`) of a fit into ``out``."""
    return out / "candidates" / f"h{name}"


def _choose(
    groups: list[list[Outcome]],
    grid: Grid,
    data: Path,
    out: Path,
    baselines: bool,
    backend: BackendName,
    t0: float,
    progress: Progress | None,
    built: dict[str, TrainResult],
) -> FitReport:
    """One dataset's candidates (each a list of its ensemble members' outcomes): the
    settings, the choice, the baselines, the saved folders (a candidate already in
    ``built``, by name, was saved as it finished: its folder gets its final metrics.json
    only)."""
    results: list[TrainResult] = []
    failed: list[Failure] = []
    settings = {(h, lr): Setting(h, lr) for h in grid.hidden for lr in grid.lr}
    for group in groups:  # one candidate: its members, in seed order
        first = group[0].task.cfg
        setting = settings[(first.hidden, first.lr)]
        bad = next((o for o in group if o.error is not None), None)
        if bad is not None and bad.error is not None:  # a member missing: not that candidate
            setting.failed.append(Failure(first.hidden, first.lr, first.seed, grid.name(first),
                                          describe(bad.error), bad.where))  # fmt: skip
            failed.append(setting.failed[-1])
            continue
        result = built.get(grid.name(first))
        if result is None:
            members = [o.result for o in group if o.result is not None]
            result = members[0] if len(members) == 1 else ensemble(members)
        results.append(result)
        setting.runs.append(result)
    if not results:
        raise TrainError(f"every candidate lost a member: {failed[0].error}")
    trained = [s for s in settings.values() if s.runs]
    complete = [s for s in trained if not s.failed] or trained
    key = SELECTION_KEY[results[0].config.stop_on]  # β, or α and β pooled (--stop-on alpha+beta)

    def score(s: Setting) -> float:
        spread = s.spread(key)
        return spread.mean if spread is not None else math.inf

    best = min(complete, key=lambda s: (score(s), s.hidden, s.lr))
    chosen = min(best.runs, key=lambda r: (selection_rmse(r), r.config.seed))
    base = run_baselines(chosen.blocks, chosen.metrics["rate_hz"]) if baselines else []
    targets = str(chosen.metrics["target"]).split(",")
    per_segment = []
    if baselines and len(targets) > 1:
        single = replace(chosen.config, ensemble=1)
        per_segment = fit_per_segment(data, out, single, tuple(targets), chosen.features, progress)
    wall = time.perf_counter() - t0
    shared = {
        "chosen_hidden": chosen.config.hidden,
        "chosen_lr": chosen.config.lr,
        "chosen_seed": chosen.config.seed,
        "grid": grid.to_dict(),
        "candidates": {grid.name(c.config): selection_rmse(c) for c in results},
        "chosen_on": key,
        "failed_candidates": {f.name: {"error": f.error, "ran_on": f.where} for f in failed},
        "settings": [s.to_dict() for s in settings.values()],
        "baselines": {b.name: b.to_dict() for b in base},
        **({"per_segment_baseline": per_segment} if per_segment else {}),
        "fit_wall_s": wall,
    }
    for r in results:
        r.metrics.update(shared)
        r.baselines = base
    if len(groups) > 1:
        for r in results:
            name = grid.name(r.config)
            if name in built:
                artifacts.write_metrics(candidate_folder(out, name), r)
            else:
                artifacts.save(candidate_folder(out, name), r)
    artifacts.save(out, chosen)
    return FitReport(out=out, candidates=results, chosen=chosen, baselines=base, wall_s=wall,
                     failed=failed, backend=backend, grid=grid,
                     settings=list(settings.values()))  # fmt: skip


_SEGMENT_NUMBER = re.compile(r"[a-z_](\d+)$")


def segment_features(features: Sequence[str], i: int) -> tuple[str, ...]:
    """The features of segment ``i`` (0-based) of an n-segment recording: those whose name
    ends in its number (``pwm_a2``, ``skin_b2`` for i = 1)."""
    own = tuple(f for f in features if (m := _SEGMENT_NUMBER.search(f)) and int(m[1]) == i + 1)
    if not own:
        raise TrainError(f"no feature of segment {i + 1} among {', '.join(features)}")
    return own


def fit_per_segment(
    data: str | Path,
    out: Path,
    cfg: TrainConfig,
    targets: tuple[str, ...],
    features: tuple[str, ...],
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """The per-segment baseline: for each target i, one single-output model of ``cfg`` on
    segment i's own features (:func:`segment_features`), saved in ``out/per-segment/s<i>``;
    returns each one's target, features and RMSE (degrees) per split."""
    rows = []
    for i, target in enumerate(targets):
        feats = segment_features(features, i)
        tag = f"segment {i + 1} H={cfg.hidden}"
        follow = (lambda st, tag=tag: progress(tag, st)) if progress is not None else None
        r = train(cfg, data, follow, features=feats, target=target)
        artifacts.save(out / "per-segment" / f"s{i + 1}", r)
        rows.append(
            {
                "segment": i + 1,
                "target": target,
                "features": list(feats),
                **{k: r.metrics[k] for k in ("alpha_rmse_deg", "beta_rmse_deg", "test_rmse_deg")},
                "train_wall_s": r.metrics["train_wall_s"],
            }
        )
    return rows

"""``skinlearn train`` and ``skinlearn evaluate``: learn curvature from the skins, score it."""

from __future__ import annotations

import json
import math
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, cast

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from skinlearn.cli.common import (
    JsonOpt,
    OverwritePngOpt,
    check_out,
    console,
    console_err,
    kv_table,
    print_json,
)
from skinlearn.train import TrainError
from skinlearn.train.config import TrainConfig

if TYPE_CHECKING:  # the loop imports torch: only when a command trains
    from skinlearn.train.backends import BackendName
    from skinlearn.train.evaluate import Evaluation
    from skinlearn.train.loop import Status
    from skinlearn.train.sweep import FitReport, Spread, SweepReport

D = TrainConfig()  # every default below comes from here
# the options that set the TrainConfig field of their name (None: the recipe's value)
TUNED = {f.name for f in fields(TrainConfig)} - {"hidden", "seed", "lr"}


def _tuned(name: str, help: str, *decls: str, **kwargs: Any) -> Any:
    return typer.Option(*decls, help=f"{help} (default {getattr(D, name)})", **kwargs)


def _parse_list(text: str, kind: type, example: str, flag: str) -> list[Any]:
    """A comma list of ``kind`` (``expected EXAMPLE`` when it holds none or a bad one)."""
    try:
        values = [kind(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError:
        values = []
    if not values:
        raise typer.BadParameter(f"expected {example}", param_hint=flag)
    return values


def parse_hidden(text: str) -> list[int]:
    sizes = _parse_list(text, int, "integers like 30 or 10,20,30", "--hidden")
    if min(sizes) < 1:
        raise typer.BadParameter("expected positive integers", param_hint="--hidden")
    return sizes


MAX_SEED = 2**32 - 1  # numpy's and torch's seeds both take it


def parse_seeds(text: str) -> list[int]:
    """``--seed``: ``3``, a list ``0,1,2``, a range ``0-4`` (both ends in), or a mix."""
    seeds: list[int] = []
    for part in text.replace(" ", "").split(","):
        lo, dash, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if dash else a
        except ValueError as e:
            raise typer.BadParameter(
                f"expected seeds like 0, 0,1,2 or 0-4, got {part!r}", param_hint="--seed"
            ) from e
        if not 0 <= a <= b <= MAX_SEED:
            raise typer.BadParameter(
                f"expected 0 <= first <= last <= {MAX_SEED}, got {part!r}", param_hint="--seed"
            )
        if b - a >= 10_000:
            raise typer.BadParameter(f"the range {part} has over 10000 seeds", param_hint="--seed")
        seeds.extend(range(a, b + 1))
    return seeds


def _fmt(v: float | None, digits: int = 3) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


SPLITS = ("alpha", "beta", "test")


def _scores(row: dict[str, Any]) -> list[str]:
    """The α, β and test RMSE cells of a table row."""
    return [_fmt(row.get(f"{s}_rmse_deg")) for s in SPLITS]


class _Bars:
    """The live display of :func:`training_progress`: ``bars(label, status)`` adds or
    updates the bar of ``label``; ``bars.failed(label, error)`` marks it failed."""

    def __init__(self, bar: Progress, total: int | None) -> None:
        self.bar = bar
        self.tasks: dict[str, Any] = {}
        self.trained = self.lost = 0
        self.total = total
        self.overall = None
        if total is not None and total > 1:
            self.overall = bar.add_task("", total=total, label="sweep", alpha="", best="",
                                        left="", note=self._note())  # fmt: skip

    def _note(self) -> str:
        lost = f", [red]{self.lost} failed[/]" if self.lost else ""
        return f"{self.trained + self.lost} of {self.total} over{lost}"

    def _task(self, label: str) -> Any:
        if label not in self.tasks:
            self.tasks[label] = self.bar.add_task("", total=None, label=label, alpha="—",
                                                  best="—", left="—", note="")  # fmt: skip
        return self.tasks[label]

    def _over(self, task: Any) -> None:  # the run of task is over, trained or lost
        self.bar.stop_task(task)
        if self.overall is not None:
            self.bar.update(self.overall, completed=self.trained + self.lost, note=self._note())

    def __call__(self, label: str, s: Status) -> None:
        task = self._task(label)
        self.bar.update(task, completed=s.iteration, total=s.max_iterations or None,
                        alpha=_fmt(s.alpha_rmse_deg), best=_fmt(s.best_rmse_deg),
                        left=s.patience_left)  # fmt: skip
        if s.done:
            self.trained += 1
            self._over(task)

    def failed(self, label: str, error: str) -> None:
        task = self._task(label)
        self.bar.update(task, note="[red]failed[/]")  # the error: in the table and the exit line
        self.lost += 1
        self._over(task)


@contextmanager
def training_progress(
    out: Console = console, total: int | None = None, width: int = 9
) -> Iterator[_Bars]:
    """Live progress bars on ``out``, one per model being trained (iteration, α, best α so
    far, patience left), labels ``width`` wide; with ``total`` > 1 runs, a first bar counts
    the runs that are over (trained or failed)."""
    columns = (
        TextColumn(f"{{task.fields[label]:<{width}}}"),
        BarColumn(bar_width=24),
        TextColumn("it {task.completed:>6.0f}"),
        TextColumn("α {task.fields[alpha]}°"),
        TextColumn("best {task.fields[best]}°"),
        TextColumn("patience left {task.fields[left]}"),
        TimeElapsedColumn(),
        TextColumn("{task.fields[note]}"),
    )
    with Progress(*columns, console=out, refresh_per_second=4) as bar:
        yield _Bars(bar, total)


def train_cmd(
    data: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Dataset folder (data/NAME); several: the same sweep on each, one model each.",
            metavar="DATA",
            show_default=False,
        ),
    ] = None,
    hidden: Annotated[
        str,
        typer.Option(
            help="LSTM hidden units; a comma list trains each and keeps the smallest β RMSE "
            "(the mean over the seeds)."
        ),
    ] = "30",
    out: Annotated[
        Path | None,
        typer.Option(
            help="Model folder (default models/<dataset name>); with several datasets, the "
            "folder that holds one per dataset, OUT/<dataset name> (default models)."
        ),
    ] = None,
    seed: Annotated[
        str | None,
        _tuned(
            "seed",
            "Random seed; a list (0,1,2) or range (0-4) trains each and reports the mean ± SD "
            "over seeds.",
        ),
    ] = None,
    ensemble: Annotated[
        int | None,
        _tuned(
            "ensemble",
            "Members of a seed ensemble per hidden size (seeds SEED … SEED+K−1), averaged; its "
            "spread gives σ̂.",
        ),
    ] = None,
    max_epochs: Annotated[
        int | None, _tuned("max_epochs", "Limit on passes over the data.")
    ] = None,
    paper: Annotated[
        bool,
        typer.Option(
            "--paper",
            help="Start from the paper's recipe as MATLAB ran it (whole sequences, dropout "
            "0.1, validate every 25 epochs, patience 5) instead of the defaults; other options "
            "still apply.",
        ),
    ] = False,
    mode: Annotated[str | None, _tuned("mode", "tbptt or matlab (whole sequences).")] = None,
    dropout: Annotated[float | None, _tuned("dropout", "Input dropout (paper 0.1).")] = None,
    linear_path: Annotated[
        bool | None,
        _tuned(
            "linear_path",
            "Add a linear map of the inputs to the LSTM's output.",
            "--linear-path/--no-linear-path",
            show_default=False,
        ),
    ] = None,
    linear_init: Annotated[
        str | None,
        _tuned(
            "linear_init",
            "Where the linear path starts: lstsq (the least-squares line, the LSTM learns the "
            "residual), zero, or auto (the line if it beats the train mean on α and β).",
        ),
    ] = None,
    learn_init: Annotated[
        bool | None,
        _tuned(
            "learn_init",
            "Learn the session-start state, or start from zero (MATLAB).",
            "--learn-init/--zero-init",
            show_default=False,
        ),
    ] = None,
    ema: Annotated[float | None, _tuned("ema", "Weight-average decay, 0 off.")] = None,
    window: Annotated[int | None, _tuned("window", "TBPTT steps per iteration.")] = None,
    batch: Annotated[int | None, _tuned("batch", "TBPTT pieces side by side.")] = None,
    burn_in: Annotated[int | None, _tuned("burn_in", "TBPTT warm-up steps per piece.")] = None,
    stop_on: Annotated[
        str | None,
        _tuned(
            "stop_on",
            "What early stopping and the choice of hidden size judge: alpha (then the choice "
            "is on β) or alpha+beta (both on α and β pooled).",
        ),
    ] = None,
    val_every: Annotated[int | None, _tuned("val_every", "Validate on α every N units.")] = None,
    val_unit: Annotated[str | None, _tuned("val_unit", "epoch or iteration.")] = None,
    patience: Annotated[
        int | None, _tuned("patience", "Validations in a row not better before stopping.")
    ] = None,
    min_delta: Annotated[
        float | None, _tuned("min_delta", "Relative α gain that resets patience.")
    ] = None,
    lr: Annotated[
        str | None, _tuned("lr", "Adam learning rate; a comma list (1e-3,3e-3) trains each.")
    ] = None,
    weight_decay: Annotated[
        float | None, _tuned("weight_decay", "L2 regularisation (coupled, weights only).")
    ] = None,
    grad_clip: Annotated[
        float | None, _tuned("grad_clip", "Clip the gradient norm to this, 0 off.")
    ] = None,
    lr_drop: Annotated[
        float | None, _tuned("lr_drop", "Factor on the rate when patience runs out.")
    ] = None,
    lr_drops: Annotated[int | None, _tuned("lr_drops", "Rate drops before stopping.")] = None,
    threads: Annotated[int | None, _tuned("threads", "torch threads.")] = None,
    jobs: Annotated[
        int,
        typer.Option(
            help="Models (grid candidates, ensemble members) trained at once, each in its own "
            "process (0: one per CPU); with --backend ray and no --address, the CPUs of the "
            "local Ray. The results do not depend on it.",
            min=0,
        ),
    ] = 0,
    backend: Annotated[
        str,
        typer.Option(
            help="Where the candidates train: local (a pool of processes here) or ray (Ray "
            "tasks, with the cluster extra; docs/cluster.md). The results do not depend on it."
        ),
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(
            help="With --backend ray: the Ray cluster to join (HOST:PORT of `ray start "
            "--head`, or auto). Without it a local Ray bound to 127.0.0.1 is started."
        ),
    ] = None,
    baselines: Annotated[bool, typer.Option(help="Fit and report the two baselines.")] = True,
    as_json: JsonOpt = False,
) -> None:
    """Train the curvature LSTM on a dataset and save it in models/NAME/: one candidate per
    hidden size × learning rate × seed (× dataset), the best by β kept."""
    given = {k: v for k, v in locals().items() if k in TUNED and v is not None}
    from skinlearn.record.session import Interrupted, stop_signals
    from skinlearn.train.backends import describe
    from skinlearn.train.sweep import Grid, SweepInterrupted, label, sweep

    datasets = data or []
    if not datasets:
        raise typer.BadParameter("give the dataset folder", param_hint="'DATA'")
    sizes = parse_hidden(hidden)
    seeds = parse_seeds(seed) if seed is not None else None
    rates = None  # each checked by TrainConfig below
    if lr is not None:
        rates = _parse_list(lr, float, "numbers like 2e-3 or 1e-3,3e-3", "--lr")
    if backend not in ("local", "ray"):
        raise typer.BadParameter("expected local or ray", param_hint="--backend")
    if address is not None and backend != "ray":
        raise typer.BadParameter("needs --backend ray", param_hint="--address")
    try:
        start = TrainConfig.paper() if paper else D
        cfg = replace(start, hidden=sizes[0], **given)
        cfg = replace(cfg, seed=(seeds or [cfg.seed])[0])
        for rate in rates or []:
            replace(cfg, lr=rate)  # checks every rate
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    if len(datasets) == 1:
        outs = [out if out is not None else Path("models") / datasets[0].resolve().name]
    else:
        outs = [(out or Path("models")) / d.resolve().name for d in datasets]

    grid = Grid(tuple(sizes), tuple(rates or [cfg.lr]), tuple(seeds or [cfg.seed]))
    tags = [d.resolve().name for d in datasets] if len(datasets) > 1 else [None]
    k = cfg.ensemble
    members = [replace(c, seed=c.seed + i) for c in grid.configs(cfg) for i in range(k)]
    width = max(len(label(m, grid, t)) for m in members for t in tags)
    runs = len(members) * len(datasets)
    try:
        with (
            stop_signals(),
            training_progress(console_err if as_json else console, runs, max(9, width)) as show,
        ):
            result = sweep(
                datasets,
                outs,
                cfg,
                sizes,
                progress=show,
                baselines=baselines,
                jobs=jobs,
                backend=cast("BackendName", backend),
                address=address,
                seeds=seeds,
                lrs=rates,
                failed=show.failed,
            )
    except SweepInterrupted as e:
        cause = e.__cause__
        signum = cause.signum if isinstance(cause, Interrupted) else signal.SIGINT
        where = ", ".join(str(p) for p in e.saved) if e.saved else "none"
        console_err.print(
            escape(f"interrupted ({signal.Signals(signum).name}): {len(e.saved)} of "
                   f"{e.candidates} candidates had finished and are saved ({where}); no "
                   "model was chosen"),
            style="red", highlight=False,
        )  # fmt: skip
        raise typer.Exit(128 + signum) from None
    if as_json:
        summaries = [fit_summary(r) for r in result.reports]
        if len(datasets) == 1 and summaries:
            print_json(summaries[0])
        else:
            print_json({"models": summaries, "backend": result.backend,
                        "lost": {str(d): describe(e) for d, e in result.lost.items()},
                        "wall_s": result.wall_s})  # fmt: skip
    else:
        shown = {d.resolve(): d for d in datasets}  # the tables name them as the user did
        for report in result.reports:
            print_fit(report, shown[Path(report.chosen.metrics["dataset"])])
        for d, error in result.lost.items():
            console.print(escape(f"{d}: every candidate failed, nothing saved: {describe(error)}"),
                          style="red", highlight=False)  # fmt: skip
    if len(datasets) == 1 and result.lost:
        raise next(iter(result.lost.values()))  # the one dataset's own error
    line = failure_line(result)
    if line is not None:
        raise TrainError(line)


def failure_line(result: SweepReport) -> str | None:
    """The one line ``train`` exits with when a candidate or a whole dataset failed: how
    many, the first of each, and what was saved (None when nothing failed)."""
    from skinlearn.train.backends import describe

    failed = [(r, f) for r in result.reports for f in r.failed]
    if not failed and not result.lost:
        return None
    several = len(result.reports) + len(result.lost) > 1
    parts = []
    if failed:
        r, f = failed[0]
        total = sum(len(r.failed) + len(r.candidates) for r in result.reports)
        tag = Path(r.chosen.metrics["dataset"]).name if several else None
        first = f"{_point(r, f, tag)} on {ran_on(f.where)}: {f.error}"
        parts.append(f"{len(failed)} of {total} candidates failed ({first})")
    if result.lost:
        d, e = next(iter(result.lost.items()))
        more = f" (and {len(result.lost) - 1} more datasets)" if len(result.lost) > 1 else ""
        parts.append(f"{d}: every candidate failed ({describe(e)}){more}")
    saved = ", ".join(str(r.out) for r in result.reports)
    if not saved:
        parts.append("nothing saved")
    elif failed:
        parts.append(f"{saved} {'holds' if len(result.reports) == 1 else 'hold'} the best of "
                     "the others")  # fmt: skip
    else:
        parts.append(f"saved {saved}")
    return "; ".join(parts)


def _point(report: FitReport, r: Any, tag: str | None = None) -> str:
    """A candidate's or a failure's setting (``r``: its config, or the failure): H=30, lr=…,
    s2 as the grid varied them."""
    from skinlearn.train.sweep import label

    cfg = replace(report.chosen.config, hidden=r.hidden, lr=r.lr, seed=r.seed, ensemble=1)
    return label(cfg, report.grid, tag)


def ran_on(where: dict[str, Any]) -> str:
    """Where a candidate trained, for a table cell: the host, and the Ray node's id."""
    host = where.get("host", "?")
    node = where.get("node_id")
    return f"{host} node {node[:8]}" if node else host


_SCORES = ("alpha_rmse_deg", "beta_rmse_deg", "test_rmse_deg", "train_rmse_deg")


def _candidate(report: FitReport, r: Any, keep: tuple[str, ...]) -> dict[str, Any]:
    point = {"name": report.name(r), "hidden": r.config.hidden, "lr": r.config.lr}
    return point | {"seed": r.config.seed} | {k: r.metrics[k] for k in keep if k in r.metrics}


def fit_summary(report: FitReport) -> dict[str, Any]:
    """``train --json``: the model folder, every candidate, the baselines, the choice."""
    keep = (*_SCORES, *(f"{s}_per_output" for s in _SCORES), "iterations", "epochs",
            "best_iteration", "stopped", "train_wall_s",
            "samples_per_s", "ran_on", "ensemble", "members", "sigma_scale",
            "sigma_coverage_2")  # fmt: skip
    c = report.chosen.config
    return {
        "model": str(report.out),
        "dataset": report.chosen.metrics["dataset"],
        "chosen_hidden": c.hidden,
        "chosen_lr": c.lr,
        "chosen_seed": c.seed,
        "backend": report.backend,
        "grid": report.chosen.metrics["grid"],
        "candidates": [_candidate(report, r, keep) for r in report.candidates],
        "settings": report.chosen.metrics["settings"],
        "failed": [
            {"name": f.name, "hidden": f.hidden, "lr": f.lr, "seed": f.seed}
            | {"error": f.error, "ran_on": f.where}
            for f in report.failed
        ],
        "baselines": [{"name": b.name, **b.to_dict()} for b in report.baselines],
        "per_segment_baseline": report.chosen.metrics.get("per_segment_baseline", []),
        "wall_s": report.wall_s,
    }


def print_fit(report: FitReport, data: Path) -> None:
    """``train``'s table: every candidate and baseline (and with several seeds, each setting's
    mean ± SD over them), the stop, the comparison."""
    table = Table(title=f"curvature estimators on {data} (RMSE in degrees)")
    wheres = [r.metrics.get("ran_on", {}) for r in report.candidates]
    wheres += [f.where for f in report.failed]
    remote = any(w.get("node_id") for w in wheres)  # "ran on" says something only on Ray
    columns = ("model", "setting", "α", "β", "test", "iterations", "train s", "ran on")
    for col in columns if remote else columns[:-1]:
        table.add_column(col, justify="left" if col in ("model", "setting", "ran on") else "right")
    add_row = table.add_row if remote else (lambda *cells: table.add_row(*cells[:7]))
    chosen = report.chosen
    k = chosen.config.ensemble
    seeds = report.grid is not None and len(report.grid.seed) > 1

    for r in report.candidates:
        m = r.metrics
        mark = " ← chosen" if r is chosen and len(report.candidates) > 1 else ""
        for member in m.get("members", []):
            setting = f"H={r.config.hidden} seed {member['seed']}"
            add_row("  member", setting, *_scores(member), str(member["iterations"]), "", "")
        add_row(
            "LSTM" if k == 1 else f"LSTM × {k} (mean)",
            f"{_point(report, r.config)}{mark}",
            *_scores(m),
            str(m["iterations"]),
            f"{m['train_wall_s']:.1f}",
            ran_on(m["ran_on"]),
        )
    for f in report.failed:
        add_row("LSTM", f"{_point(report, f)} failed", "—", "—", "—", "—", "—", ran_on(f.where))
    for b in report.baselines:
        add_row(b.name, b.setting, *_scores(b.to_dict()), "—", f"{b.fit_s:.1f}", "here")
    m = chosen.metrics
    per_output = {s: m.get(f"{s}_rmse_deg_per_output") or {} for s in SPLITS}
    for i, name in enumerate(per_output["beta"]):  # n outputs: each segment's share
        cells = (_fmt(per_output[s].get(name)) for s in SPLITS)
        add_row(f"  output {i + 1}", name, *cells, "", "", "")
    for row in m.get("per_segment_baseline", []):
        setting = f"{row['target']} from {', '.join(row['features'])}"
        alone = f"LSTM segment {row['segment']} alone"
        add_row(alone, setting, *_scores(row), "—", f"{row['train_wall_s']:.1f}", "here")
    console.print(table)
    if seeds:
        print_settings(report)
    if k == 1:
        console.print(
            f"H={chosen.config.hidden}: stopped ({m['stopped']}) after {m['iterations']} "
            f"iterations, {m['epochs']} epochs; best at iteration {m['best_iteration']}; "
            f"{m['samples_per_s'] / 1e3:.0f}k samples/s"
        )
    else:
        cover = ", ".join(f"{s} {100 * v:.0f} %" for s, v in m["sigma_coverage_2"].items())
        console.print(
            f"H={chosen.config.hidden}, {k} members: {m['iterations']} iterations in all; "
            f"σ̂ = {m['sigma_scale']:.2f} × the members' spread (95 % of α within ±2σ̂); "
            f"errors within ±2σ̂: {cover}"
        )
    split = "test" if m["test_rmse_deg"] is not None else "beta"
    scored = [b.test_rmse_deg if split == "test" else b.beta_rmse_deg for b in report.baselines]
    if scored and all(s is not None for s in scored):
        better = min(s for s in scored if s is not None)
        own = m[f"{split}_rmse_deg"]
        gain = 100 * (1 - own / better)
        console.print(
            f"{split} RMSE {own:.3f}° vs the better baseline's {better:.3f}°: "
            f"{abs(gain):.0f} % {'lower' if gain >= 0 else 'higher'}"
        )
    console.print(escape(f"wrote {report.out}"))


def _spread(s: Spread | None) -> str:
    if s is None:
        return "—"
    return f"{s.mean:.3f}" if s.sd is None else f"{s.mean:.3f} ± {s.sd:.3f}"


def print_settings(report: FitReport) -> None:
    """The grid's settings (hidden size, rate) over their seeds: mean ± sample SD."""
    grid = report.grid
    assert grid is not None
    table = Table(title=f"over seeds {', '.join(map(str, grid.seed))}: mean ± SD (degrees)")
    for col in ("H", "lr", "seeds", "α", "β", "test", "iterations"):
        table.add_column(col, justify="right")
    table.add_column("")
    chosen = report.chosen_setting
    for s in report.settings:
        its = s.spread("iterations")
        lost = f" ({len(s.failed)} failed)" if s.failed else ""
        table.add_row(
            str(s.hidden),
            f"{s.lr:g}",
            f"{len(s.runs)}{lost}",
            *(_spread(s.spread(f"{split}_rmse_deg")) for split in SPLITS),
            "—" if its is None else f"{its.mean:.0f}",
            "← chosen" if s is chosen and len(report.settings) > 1 else "",
        )
    console.print(table)


def evaluate_cmd(
    model: Annotated[Path, typer.Argument(help="Model folder (models/NAME).")],
    data: Annotated[Path, typer.Argument(help="Dataset folder to score (data/TEST).")],
    split: Annotated[
        Literal["auto", "all", "train", "alpha", "beta", "test"],
        typer.Option(help="auto: the test split if any, else all."),
    ] = "auto",
    context: Annotated[
        Literal["session", "none"],
        typer.Option(
            help="session (run each held-out block from its session's start, the earlier "
            "rows unscored, as deployed) or none (from the initial state at the block's start)."
        ),
    ] = "session",
    plot: Annotated[bool, typer.Option(help="Write a prediction PNG.")] = False,
    plot_out: Annotated[
        Path | None,
        typer.Option(help="PNG path (default: MODEL/prediction-DATA.png); implies --plot."),
    ] = None,
    overwrite: OverwritePngOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Score a saved model on a held-out dataset, step by step with carried state (as
    deployed), and check it agrees with the full-sequence result."""
    from skinlearn.train.artifacts import plot_prediction
    from skinlearn.train.evaluate import evaluate

    png = None
    if plot or plot_out is not None:
        png = plot_out or model / f"prediction-{data.name}.png"
        check_out(png, overwrite, "'--plot-out'")
    ev = evaluate(model, data, split, context)
    if png is not None:
        features = tuple(json.loads((model / "config.json").read_text())["features"])
        saved = json.loads((model / "metrics.json").read_text())
        plot_prediction(
            ev.blocks[0],
            ev.predictions[0],
            features,
            png,
            units=saved.get("units"),
            inputs=saved.get("inputs"),
            targets=str(saved.get("target", "")).split(",") if saved.get("target") else None,
            title=f"{model.name} on {data.name}: session {ev.blocks[0].session}",
        )
    if as_json:
        shown = (f.name for f in fields(ev) if f.name not in ("blocks", "predictions"))
        print_json({k: getattr(ev, k) for k in shown} | {"plot": None if png is None else str(png)})
        return
    print_evaluation(ev)
    if png is not None:
        console.print(escape(f"wrote {png}"))


def print_evaluation(ev: Evaluation) -> None:
    table = kv_table(
        f"{ev.model} on {ev.data} ({ev.split})",
        [
            ("RMSE, step by step (as deployed)", f"{ev.rmse_deg:.4f}°"),
            ("RMSE, full sequence", f"{ev.full_sequence_rmse_deg:.4f}°"),
            ("largest step/full difference", f"{ev.max_difference_deg:.1e}°"),
            ("rows scored (valid / all)", f"{ev.valid_rows} / {ev.rows}"),
        ],
    )
    if ev.sigma_coverage_2 is not None and ev.sigma_median_deg is not None:
        table.add_row(f"ensemble of {ev.members}: median σ̂", f"{ev.sigma_median_deg:.4f}°")
        table.add_row("  rows with |error| ≤ 2σ̂", f"{100 * ev.sigma_coverage_2:.1f} %")
    for s, v in ev.sessions.items():
        table.add_row(f"  session {s}", f"{v:.4f}°")
    console.print(table)
    console.print(escape(f"state: {ev.context}"), highlight=False)

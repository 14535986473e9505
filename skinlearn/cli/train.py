"""``skinlearn train`` and ``skinlearn evaluate``: learn curvature from the skins, score it."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from skinlearn.cli.common import (
    JsonOpt,
    check_out,
    console,
    console_err,
    deprecated,
    hidden_alias,
    print_json,
)
from skinlearn.train import TrainError
from skinlearn.train.config import TrainConfig

if TYPE_CHECKING:  # the loop imports torch: only when a command trains
    from skinlearn.train.backends import BackendName
    from skinlearn.train.evaluate import Evaluation
    from skinlearn.train.loop import Status
    from skinlearn.train.sweep import FitReport

D = TrainConfig()  # every default below comes from here


def _default(name: str) -> str:
    return f"(default {getattr(D, name)})"


def parse_hidden(text: str) -> list[int]:
    try:
        sizes = [int(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError as e:
        raise typer.BadParameter(
            "expected integers like 30 or 10,20,30", param_hint="--hidden"
        ) from e
    if not sizes or min(sizes) < 1:
        raise typer.BadParameter("expected positive integers", param_hint="--hidden")
    return sizes


def _fmt(v: float | None, digits: int = 3) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


@contextmanager
def training_progress(out: Console = console) -> Iterator[Callable[[str, Status], None]]:
    """Live progress bars on ``out``, one per model being trained: ``show(label, status)`` adds
    or updates the bar of ``label`` (iteration, α, best α so far, patience left)."""
    columns = (
        TextColumn("{task.fields[label]:<9}"),
        BarColumn(bar_width=24),
        TextColumn("it {task.completed:>6.0f}"),
        TextColumn("α {task.fields[alpha]}°"),
        TextColumn("best {task.fields[best]}°"),
        TextColumn("patience left {task.fields[left]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=out, refresh_per_second=4) as bar:
        tasks: dict[str, Any] = {}

        def show(label: str, s: Status) -> None:
            if label not in tasks:
                tasks[label] = bar.add_task("", total=None, label=label, alpha="—", best="—",
                                            left="—")  # fmt: skip
            bar.update(
                tasks[label],
                completed=s.iteration,
                total=s.max_iterations or None,
                alpha=_fmt(s.alpha_rmse_deg),
                best=_fmt(s.best_rmse_deg),
                left=s.patience_left,
            )
            if s.done:
                bar.stop_task(tasks[label])

        yield show


def train_cmd(
    data: Annotated[Path | None, typer.Argument(help="Dataset folder (data/NAME).")] = None,
    data_alias: Annotated[Path | None, hidden_alias("--data")] = None,
    hidden: Annotated[
        str,
        typer.Option(
            help="LSTM hidden units; a comma list trains each and keeps the smallest β RMSE."
        ),
    ] = "30",
    out: Annotated[
        Path | None, typer.Option(help="Model folder (default models/<dataset name>).")
    ] = None,
    seed: Annotated[int | None, typer.Option(help=f"Random seed. {_default('seed')}")] = None,
    ensemble: Annotated[
        int | None,
        typer.Option(
            help="Members of a seed ensemble per hidden size (seeds SEED … SEED+K−1), "
            f"averaged; its spread gives σ̂. {_default('ensemble')}"
        ),
    ] = None,
    max_epochs: Annotated[
        int | None, typer.Option(help=f"Limit on passes over the data. {_default('max_epochs')}")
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
    mode: Annotated[
        str | None, typer.Option(help=f"tbptt or matlab (whole sequences). {_default('mode')}")
    ] = None,
    dropout: Annotated[
        float | None, typer.Option(help=f"Input dropout (paper 0.1). {_default('dropout')}")
    ] = None,
    linear_path: Annotated[
        bool | None,
        typer.Option(
            "--linear-path/--no-linear-path",
            help=f"Add a linear map of the inputs to the LSTM's output. {_default('linear_path')}",
            show_default=False,
        ),
    ] = None,
    linear_init: Annotated[
        str | None,
        typer.Option(
            help="Where the linear path starts: lstsq (the least-squares line, the LSTM "
            "learns the residual), zero, or auto (the line if it beats the train mean on α "
            f"and β). {_default('linear_init')}"
        ),
    ] = None,
    learn_init: Annotated[
        bool | None,
        typer.Option(
            "--learn-init/--zero-init",
            help="Learn the session-start state, or start from zero (MATLAB). "
            f"{_default('learn_init')}",
            show_default=False,
        ),
    ] = None,
    ema: Annotated[
        float | None, typer.Option(help=f"Weight-average decay, 0 off. {_default('ema')}")
    ] = None,
    window: Annotated[
        int | None, typer.Option(help=f"TBPTT steps per iteration. {_default('window')}")
    ] = None,
    batch: Annotated[
        int | None, typer.Option(help=f"TBPTT pieces side by side. {_default('batch')}")
    ] = None,
    burn_in: Annotated[
        int | None, typer.Option(help=f"TBPTT warm-up steps per piece. {_default('burn_in')}")
    ] = None,
    stop_on: Annotated[
        str | None,
        typer.Option(
            help="What early stopping and the choice of hidden size judge: alpha (then the "
            f"choice is on β) or alpha+beta (both on α and β pooled). {_default('stop_on')}"
        ),
    ] = None,
    val_every: Annotated[
        int | None, typer.Option(help=f"Validate on α every N units. {_default('val_every')}")
    ] = None,
    val_unit: Annotated[
        str | None, typer.Option(help=f"epoch or iteration. {_default('val_unit')}")
    ] = None,
    patience: Annotated[
        int | None,
        typer.Option(
            help=f"Validations in a row not better before stopping. {_default('patience')}"
        ),
    ] = None,
    min_delta: Annotated[
        float | None,
        typer.Option(help=f"Relative α gain that resets patience. {_default('min_delta')}"),
    ] = None,
    lr: Annotated[float | None, typer.Option(help=f"Adam learning rate. {_default('lr')}")] = None,
    weight_decay: Annotated[
        float | None,
        typer.Option(help=f"L2 regularisation (coupled, weights only). {_default('weight_decay')}"),
    ] = None,
    grad_clip: Annotated[
        float | None,
        typer.Option(help=f"Clip the gradient norm to this, 0 off. {_default('grad_clip')}"),
    ] = None,
    lr_drop: Annotated[
        float | None,
        typer.Option(help=f"Factor on the rate when patience runs out. {_default('lr_drop')}"),
    ] = None,
    lr_drops: Annotated[
        int | None, typer.Option(help=f"Rate drops before stopping. {_default('lr_drops')}")
    ] = None,
    threads: Annotated[
        int | None, typer.Option(help=f"torch threads. {_default('threads')}")
    ] = None,
    jobs: Annotated[
        int,
        typer.Option(
            help="Models (hidden sizes, ensemble members) trained at once, each in its own "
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
    """Train the curvature LSTM on a dataset and save it in models/NAME/."""
    from skinlearn.train.sweep import fit

    data = deprecated(data_alias, "--data DATA", "a positional DATA") or data
    if data is None:
        raise typer.BadParameter("give the dataset folder", param_hint="'DATA'")

    given: dict[str, Any] = {
        "seed": seed, "ensemble": ensemble, "max_epochs": max_epochs, "mode": mode,
        "dropout": dropout, "linear_path": linear_path,
        "linear_init": linear_init, "learn_init": learn_init, "ema": ema,
        "window": window, "batch": batch, "burn_in": burn_in, "val_every": val_every,
        "val_unit": val_unit, "stop_on": stop_on, "patience": patience,
        "min_delta": min_delta, "lr": lr, "weight_decay": weight_decay, "grad_clip": grad_clip,
        "lr_drop": lr_drop, "lr_drops": lr_drops,
        "threads": threads,
    }  # fmt: skip
    names = {f.name for f in fields(TrainConfig)}
    assert set(given) <= names
    sizes = parse_hidden(hidden)
    if backend not in ("local", "ray"):
        raise typer.BadParameter("expected local or ray", param_hint="--backend")
    if address is not None and backend != "ray":
        raise typer.BadParameter("needs --backend ray", param_hint="--address")
    try:
        start = TrainConfig.paper() if paper else D
        cfg = replace(start, hidden=sizes[0], **{k: v for k, v in given.items() if v is not None})
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    out = out if out is not None else Path("models") / data.resolve().name

    with training_progress(console_err if as_json else console) as show:
        report = fit(
            data,
            out,
            cfg,
            sizes,
            progress=show,
            baselines=baselines,
            jobs=jobs,
            backend=cast("BackendName", backend),
            address=address,
        )
    if as_json:
        print_json(fit_summary(report))
    else:
        print_fit(report, data)
    if report.failed:
        first = report.failed[0]
        raise TrainError(
            f"{len(report.failed)} of {len(report.failed) + len(report.candidates)} candidates "
            f"failed (H={first.hidden} on {ran_on(first.where)}: {first.error}); "
            f"{report.out} holds the best of the others"
        )


def ran_on(where: dict[str, Any]) -> str:
    """Where a candidate trained, for a table cell: the host, and the Ray node's id."""
    host = where.get("host", "?")
    node = where.get("node_id")
    return f"{host} node {node[:8]}" if node else host


_SCORES = ("alpha_rmse_deg", "beta_rmse_deg", "test_rmse_deg", "train_rmse_deg")


def fit_summary(report: FitReport) -> dict[str, Any]:
    """``train --json``: the model folder, every candidate, the baselines, the choice."""
    keep = (*_SCORES, "iterations", "epochs", "best_iteration", "stopped", "train_wall_s",
            "samples_per_s", "ran_on", "ensemble", "members", "sigma_scale",
            "sigma_coverage_2")  # fmt: skip
    return {
        "model": str(report.out),
        "dataset": report.chosen.metrics["dataset"],
        "chosen_hidden": report.chosen.config.hidden,
        "backend": report.backend,
        "candidates": [
            {"hidden": r.config.hidden, **{k: r.metrics[k] for k in keep if k in r.metrics}}
            for r in report.candidates
        ],
        "failed": [
            {"hidden": f.hidden, "error": f.error, "ran_on": f.where} for f in report.failed
        ],
        "baselines": [{"name": b.name, **b.to_dict()} for b in report.baselines],
        "wall_s": report.wall_s,
    }


def print_fit(report: FitReport, data: Path) -> None:
    """``train``'s table: every candidate and baseline, the stop, the comparison."""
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
    for r in report.candidates:
        m = r.metrics
        mark = " ← chosen (smallest β)" if r is chosen and len(report.candidates) > 1 else ""
        for member in m.get("members", []):
            add_row(
                "  member",
                f"H={r.config.hidden} seed {member['seed']}",
                _fmt(member["alpha_rmse_deg"]),
                _fmt(member["beta_rmse_deg"]),
                _fmt(member["test_rmse_deg"]),
                str(member["iterations"]),
                "",
                "",
            )
        add_row(
            "LSTM" if k == 1 else f"LSTM × {k} (mean)",
            f"H={r.config.hidden}{mark}",
            _fmt(m["alpha_rmse_deg"]),
            _fmt(m["beta_rmse_deg"]),
            _fmt(m["test_rmse_deg"]),
            str(m["iterations"]),
            f"{m['train_wall_s']:.1f}",
            ran_on(m["ran_on"]),
        )
    for f in report.failed:
        add_row("LSTM", f"H={f.hidden} failed", "—", "—", "—", "—", "—", ran_on(f.where))
    for b in report.baselines:
        add_row(
            b.name,
            b.setting,
            _fmt(b.alpha_rmse_deg),
            _fmt(b.beta_rmse_deg),
            _fmt(b.test_rmse_deg),
            "—",
            f"{b.fit_s:.1f}",
            "here",
        )
    console.print(table)
    m = chosen.metrics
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


def evaluate_cmd(
    model: Annotated[Path, typer.Argument(help="Model folder (models/NAME).")],
    data: Annotated[Path, typer.Argument(help="Dataset folder to score (data/TEST).")],
    split: Annotated[
        str,
        typer.Option(
            help="auto (the test split if any, else all), all, train, alpha, beta or test."
        ),
    ] = "auto",
    context: Annotated[
        str,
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
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace the PNG if it exists.")
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Score a saved model on a held-out dataset, step by step with carried state (as
    deployed), and check it agrees with the full-sequence result."""
    from skinlearn.train.artifacts import plot_prediction
    from skinlearn.train.evaluate import evaluate

    if split not in ("auto", "all", "train", "alpha", "beta", "test"):
        raise typer.BadParameter(
            "expected auto, all, train, alpha, beta or test", param_hint="--split"
        )
    png = None
    if plot or plot_out is not None:
        png = plot_out or model / f"prediction-{data.name}.png"
        check_out(png, overwrite, "'--plot-out'")
    if context not in ("session", "none"):
        raise typer.BadParameter("expected session or none", param_hint="--context")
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
            title=f"{model.name} on {data.name}: session {ev.blocks[0].session}",
        )
    if as_json:
        print_json(
            {
                "model": ev.model,
                "data": ev.data,
                "split": ev.split,
                "rows": ev.rows,
                "valid_rows": ev.valid_rows,
                "rmse_deg": ev.rmse_deg,
                "full_sequence_rmse_deg": ev.full_sequence_rmse_deg,
                "max_difference_deg": ev.max_difference_deg,
                "sessions": ev.sessions,
                "context": ev.context,
                "context_rows": ev.context_rows,
                "members": ev.members,
                "sigma_coverage_2": ev.sigma_coverage_2,
                "sigma_median_deg": ev.sigma_median_deg,
                "plot": None if png is None else str(png),
            }
        )
        return
    print_evaluation(ev)
    if png is not None:
        console.print(escape(f"wrote {png}"))


def print_evaluation(ev: Evaluation) -> None:
    table = Table(title=f"{ev.model} on {ev.data} ({ev.split})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("RMSE, step by step (as deployed)", f"{ev.rmse_deg:.4f}°")
    table.add_row("RMSE, full sequence", f"{ev.full_sequence_rmse_deg:.4f}°")
    table.add_row("largest step/full difference", f"{ev.max_difference_deg:.1e}°")
    table.add_row("rows scored (valid / all)", f"{ev.valid_rows} / {ev.rows}")
    if ev.sigma_coverage_2 is not None and ev.sigma_median_deg is not None:
        table.add_row(f"ensemble of {ev.members}: median σ̂", f"{ev.sigma_median_deg:.4f}°")
        table.add_row("  rows with |error| ≤ 2σ̂", f"{100 * ev.sigma_coverage_2:.1f} %")
    for s, v in ev.sessions.items():
        table.add_row(f"  session {s}", f"{v:.4f}°")
    console.print(table)
    console.print(escape(f"state: {ev.context}"), highlight=False)

"""``skinlearn sim``: look at the digital twin."""

from __future__ import annotations

import math
import time
from datetime import datetime
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from skinlearn.cli.common import OverwriteOpt, check_out, console, console_err, field_number, number
from skinlearn.config import ConfigError, Range, dumps_toml, load_toml
from skinlearn.record.patterns import PatternConfig, generate
from skinlearn.record.session import Interrupted, SessionConfig, stop_signals
from skinlearn.sim.config import TwinConfig

# The twin's quick look keeps the whole trace in memory for its plot (skin at 250 Hz): at most an
# hour of twin time; record longer sessions with 'skinlearn record'.
SIM_DURATION = Range(0.0, 3600.0, "s", open_lo=True)

app = typer.Typer(help="Run and inspect the digital twin of the rig.", no_args_is_help=True)


def load_twin_config(path: Path | None, seed: int | None) -> TwinConfig:
    cfg = load_toml(TwinConfig, path) if path is not None else TwinConfig()
    if seed is not None:
        from dataclasses import replace

        cfg = replace(cfg, seed=seed)
    return cfg


@app.command("run")
def run_cmd(
    duration: Annotated[
        float, number(SIM_DURATION, "Seconds of pattern after the warm-up.")
    ] = 60.0,
    pattern: Annotated[str, typer.Option(help="uni, bi or steps.")] = "bi",
    rate: Annotated[
        float, field_number(SessionConfig, "rate_hz", "Control rate in Hz.")
    ] = SessionConfig.rate_hz,
    seed: Annotated[
        int | None,
        field_number(
            PatternConfig,
            "seed",
            "Seeds the pattern (default 0) and the twin (default: seed of the --config "
            "TOML, 0 without one).",
            show_default=False,
        ),
    ] = None,
    warmup: Annotated[bool, typer.Option(help="Two inflate/deflate cycles first.")] = True,
    config: Annotated[Path | None, typer.Option(help="Twin config TOML.")] = None,
    out: Annotated[
        Path | None, typer.Option(help="PNG to write (default: data/twin-<time>.png).")
    ] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Run the twin through an actuation pattern, record it, and plot curvature, pressures
    and skins (the session file goes beside the PNG)."""
    from skinlearn.record.session import SessionConfig, record
    from skinlearn.record.trace import session_trace
    from skinlearn.rig.sim import SimRig
    from skinlearn.sim.plot import plot_session

    if pattern not in ("uni", "bi", "steps"):
        raise typer.BadParameter("expected uni, bi or steps", param_hint="'--pattern'")
    if out is None:
        out = Path("data") / f"twin-{datetime.now():%Y%m%d-%H%M%S}.png"
    check_out(out, overwrite)
    twin_cfg = load_twin_config(config, seed)  # without --seed, the config's seed stays
    pattern_seed = 0 if seed is None else seed
    schedule = generate(
        PatternConfig(kind=pattern, duration_s=duration, seed=pattern_seed, warmup=warmup)  # type: ignore[arg-type]
    )
    mcap = out.with_suffix(".mcap")
    t0 = time.perf_counter()
    with console.status(f"simulating {schedule.duration_s:.0f} s of twin time"):
        record(SimRig(twin_cfg), schedule, mcap, SessionConfig(rate_hz=rate))
    wall = time.perf_counter() - t0
    trace = session_trace(mcap, schedule.warmup_end_s)
    path = plot_session(
        trace,
        out,
        title=f"twin session: {pattern}, pattern seed {pattern_seed}, twin seed {twin_cfg.seed}",
    )
    valid = ~np.isnan(trace.mocap_q)
    table = Table(title="twin session")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row(
        "simulated",
        f"{schedule.duration_s:.1f} s in {wall:.2f} s wall "
        f"({schedule.duration_s / wall:.0f}× real time)",
    )
    table.add_row("ticks", f"{len(trace.tick_t)} at {rate:g} Hz")
    table.add_row("skin frames", f"{len(trace.skin_t)}")
    table.add_row("mocap frames", f"{len(trace.mocap_t)} ({(~valid).sum()} with tracking lost)")
    table.add_row(
        "curvature range",
        f"{math.degrees(trace.tick_q.min()):.1f}° … {math.degrees(trace.tick_q.max()):.1f}°",
    )
    for i, ch in enumerate(trace.skin_channels):
        table.add_row(
            f"skin {ch} range",
            f"{trace.skin_adc[:, i].min()} … {trace.skin_adc[:, i].max()} counts",
        )
    console.print(table)
    console.print(f"wrote {escape(str(path))} and {escape(str(mcap))}")


@app.command("config")
def config_cmd(
    out: Annotated[Path | None, typer.Option(help="Write here instead of printing.")] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Print the twin's default configuration as TOML (edit it and pass it to --config)."""
    text = dumps_toml(TwinConfig())
    if out is None:
        typer.echo(text, nl=False)
    else:
        check_out(out, overwrite).write_text(text)
        console.print(f"wrote {escape(str(out))}")


def demo_cmd(
    out: Annotated[Path, typer.Option(help="Folder for everything the run makes.")] = Path(
        "data/demo"
    ),
    quick: Annotated[
        bool, typer.Option(help="A small smoke run of the same chain (about a minute).")
    ] = False,
    plant: Annotated[
        str, typer.Option(help="The twin's plant: pcc (constant curvature) or rod (MuJoCo).")
    ] = "pcc",
    beside: Annotated[
        Path | None,
        typer.Option(help="An earlier run's report.json to put beside this run's figures."),
    ] = None,
) -> None:
    """The whole pipeline on the twin (record → dataset → train → calibrate → deploy → run)
    and a report with the paper's numbers beside ours."""
    from skinlearn.cli.train import training_progress
    from skinlearn.demo import run_demo

    t0 = time.perf_counter()
    with training_progress() as show:
        if plant not in ("pcc", "rod"):
            raise ConfigError(f"--plant: expected 'pcc' or 'rod', got {plant!r}")
        try:
            with stop_signals():  # SIGTERM / SIGHUP between sessions stop it cleanly too
                report = run_demo(
                    out,
                    quick=quick,
                    say=lambda m: console.print(f"[bold]›[/] {escape(m)}"),
                    progress=show,
                    plant=plant,
                    beside=beside,
                )
        except Interrupted as e:  # a session it was in vented and finished its file
            console_err.print(f"demo stopped by {e}")
            raise typer.Exit(128 + e.signum) from e
    console.print(escape(f"wrote {report} ({(time.perf_counter() - t0) / 60:.1f} min)"))

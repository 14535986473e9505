"""``skinlearn sim``: look at the digital twin."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.markup import escape

from skinlearn.cli.common import (
    JsonOpt,
    MountingOpt,
    OverwriteOpt,
    PrintOutOpt,
    TiltOpt,
    TwinTomlOpt,
    check_out,
    console,
    console_err,
    field_number,
    kv_table,
    number,
    print_or_write,
    stamped,
)
from skinlearn.config import ConfigError, Range, dumps_toml, load_toml
from skinlearn.record.patterns import PatternConfig, PatternKind, generate
from skinlearn.record.session import Interrupted, SessionConfig, stop_signals
from skinlearn.sim.config import TwinConfig

# The twin's quick look keeps the whole trace in memory for its plot (skin at 250 Hz): at most an
# hour of twin time; record longer sessions with 'skinlearn record'.
SIM_DURATION = Range(0.0, 3600.0, "s", open_lo=True)

app = typer.Typer(help="Run and inspect the digital twin of the rig.", no_args_is_help=True)


def load_twin_config(path: Path | None, seed: int | None) -> TwinConfig:
    cfg = load_toml(TwinConfig, path) if path is not None else TwinConfig()
    return cfg if seed is None else replace(cfg, seed=seed)


@app.command("run")
def run_cmd(
    duration: Annotated[
        float, number(SIM_DURATION, "Seconds of pattern after the warm-up.")
    ] = 60.0,
    pattern: Annotated[PatternKind, typer.Option(help="The actuation pattern.")] = "bi",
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
    config: TwinTomlOpt = None,
    out: Annotated[
        Path | None, typer.Option(help="PNG to write (default: data/twin-<time>.png).")
    ] = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Run the twin through an actuation pattern, record it, and plot curvature, pressures
    and skins (the session file goes beside the PNG)."""
    from skinlearn.record.session import record
    from skinlearn.record.trace import session_trace
    from skinlearn.rig.sim import SimRig
    from skinlearn.sim.plot import plot_session

    if out is None:
        out = Path("data") / f"twin-{datetime.now():%Y%m%d-%H%M%S}.png"
    check_out(out, overwrite)
    twin_cfg = load_twin_config(config, seed)  # without --seed, the config's seed stays
    pattern_seed = 0 if seed is None else seed
    schedule = generate(
        PatternConfig(kind=pattern, duration_s=duration, seed=pattern_seed, warmup=warmup)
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
    degrees = (f"{math.degrees(q):.1f}°" for q in (trace.tick_q.min(), trace.tick_q.max()))
    sim_s = schedule.duration_s
    speed = f"{sim_s:.1f} s in {wall:.2f} s wall ({sim_s / wall:.0f}× real time)"
    rows = [
        ("simulated", speed),
        ("ticks", f"{len(trace.tick_t)} at {rate:g} Hz"),
        ("skin frames", f"{len(trace.skin_t)}"),
        ("mocap frames", f"{len(trace.mocap_t)} ({(~valid).sum()} with tracking lost)"),
        ("curvature range", " … ".join(degrees)),
    ]
    for i, ch in enumerate(trace.skin_channels):
        adc = trace.skin_adc[:, i]
        rows.append((f"skin {ch} range", f"{adc.min()} … {adc.max()} counts"))
    console.print(kv_table("twin session", rows))
    console.print(f"wrote {escape(str(path))} and {escape(str(mcap))}")


@app.command("config")
def config_cmd(out: PrintOutOpt = None, overwrite: OverwriteOpt = False) -> None:
    """Print the twin's default configuration as TOML (edit it and pass it to --config)."""
    print_or_write(dumps_toml(TwinConfig()), out, overwrite)


def demo_cmd(
    out: Annotated[Path, typer.Option(help="Folder for everything the run makes.")] = Path(
        "data/demo"
    ),
    quick: Annotated[
        bool, typer.Option(help="A small smoke run of the same chain (about a minute).")
    ] = False,
    segments: Annotated[
        int,
        typer.Option(
            min=1,
            max=2,
            help="2 adds the two-segment section (a 2-segment twin on a table and hanging; "
            "about 10 more minutes, 2 with --quick).",
        ),
    ] = 1,
    plant: Annotated[
        str, typer.Option(help="The twin's plant: pcc (constant curvature) or rod (MuJoCo).")
    ] = "pcc",
    beside: Annotated[
        Path | None,
        typer.Option(help="An earlier run's report.json to put beside this run's figures."),
    ] = None,
    gravity: Annotated[
        bool,
        typer.Option(
            help="With --plant rod: the rod under gravity (hanging and a level cantilever, "
            "the law with and without gravity; 16 more runs)."
        ),
    ] = True,
    run_seconds: Annotated[
        float | None,
        number(
            SIM_DURATION,
            "Seconds of each closed-loop run (default: the paper's 120, 40 with --quick).",
        ),
    ] = None,
    realdata: Annotated[
        list[Path] | None,
        typer.Option(
            help="A model folder trained on real recordings (`make realdata`; repeat for "
            "several) whose figures the report puts beside the twin's."
        ),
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
                    segments=segments,
                    gravity=gravity,
                    run_s=run_seconds,
                    realdata=realdata or (),
                )
        except Interrupted as e:  # a session it was in vented and finished its file
            console_err.print(f"demo stopped by {e}")
            raise typer.Exit(128 + e.signum) from e
    console.print(escape(f"wrote {report} ({(time.perf_counter() - t0) / 60:.1f} min)"))


@app.command("control")
def control_cmd(
    calibration: Annotated[
        list[Path],
        typer.Option(
            help="calibration.json from 'skinlearn calibrate-pwm' (give it once for every "
            "segment, or once per segment)."
        ),
    ],
    trajectory: Annotated[
        str,
        typer.Option(
            help="A preset (on every segment, each a quarter period later), 's-bend', a CSV "
            "(t_s, q1_deg … qn_deg) or one expression of t per segment separated by ';'."
        ),
    ] = "uni-low",
    segments: Annotated[
        int | None,
        field_number(
            TwinConfig,
            "segments",
            "Segments in series (default: the --config's).",
            show_default=False,
        ),
    ] = None,
    mounting: MountingOpt = None,
    tilt: TiltOpt = None,
    duration: Annotated[float, number(SIM_DURATION, "Seconds of tracking.")] = 120.0,
    rate: Annotated[float, field_number(SessionConfig, "rate_hz", "Control rate in Hz.")] = 85.0,
    seed: Annotated[
        int | None, typer.Option(help="Twin seed (default: the --config's).", show_default=False)
    ] = None,
    config: TwinTomlOpt = None,
    controller: Annotated[
        Path | None, typer.Option(help="A controller TOML (default: the robust defaults).")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(help="MCAP file (default: data/runs/<time>-sim-<trajectory>.mcap)."),
    ] = None,
    plot: Annotated[bool, typer.Option(help="Write the tracking and error PNGs.")] = True,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """Close the adaptive controller's loop on the twin with motion capture as the estimate:
    n segments, on a table, hanging or tilted, no estimator needed."""
    from skinlearn.calibrate.pwm_map import Calibration
    from skinlearn.cli.common import output_console
    from skinlearn.cli.run import track
    from skinlearn.control.config import ControllerConfig
    from skinlearn.control.estimator import MocapFeedback
    from skinlearn.control.trajectory import PRESETS, SHAPES, parse_trajectory
    from skinlearn.rig.sim import SimRig

    shown = output_console(as_json)
    twin_cfg = load_twin_config(config, seed)
    tilt_rad = None if tilt is None else math.radians(tilt)
    given = {"segments": segments, "mounting": mounting, "tilt_rad": tilt_rad}
    changes = {k: v for k, v in given.items() if v is not None}
    if changes:
        try:
            twin_cfg = replace(twin_cfg, **changes)  # type: ignore[arg-type]
        except ValueError as e:  # the flags against the --config (a rod plant, say)
            flags = "/".join(f"'--{k.removesuffix('_rad').replace('_', '-')}'" for k in changes)
            raise typer.BadParameter(str(e), param_hint=flags) from e
    n = twin_cfg.segments
    cals = [Calibration.load(p) for p in calibration]
    if len(cals) not in (1, n):
        raise typer.BadParameter(
            f"give one calibration, or one per segment ({n}); got {len(cals)}",
            param_hint="'--calibration'",
        )
    ctl = ControllerConfig.load(controller) if controller is not None else ControllerConfig()
    ctl = ctl.with_geometry((twin_cfg.segment.length_m,) * n, twin_cfg.mounting, twin_cfg.tilt_rad)
    traj = parse_trajectory(trajectory, n)
    if out is None:
        stem = trajectory if trajectory in (*PRESETS, *SHAPES) else "custom"
        out = stamped("data/runs", f"sim-{stem}.mcap")
    check_out(out, overwrite)
    shown.print(f"controlling {n} segment(s), {twin_cfg.mounting}, {traj.name} on mocap → {out}")
    meta = {"trajectory_spec": trajectory, "feedback": "mocap", "twin_toml": dumps_toml(twin_cfg)}
    extra = {"path": str(out), "n_segments": n, "mounting": twin_cfg.mounting}
    loop = (SimRig(twin_cfg), MocapFeedback(n), cals, traj, ctl)
    track(
        shown,
        f"sim control {out.name}",
        as_json,
        None,
        *loop,
        json_extra=extra,
        duration_s=duration,
        rate_hz=rate,
        out=out,
        figures=out.with_suffix("") if plot else None,
        metadata=meta,
    )

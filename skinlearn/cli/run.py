"""``skinlearn run``: track a curvature trajectory with a deployed bundle.

No torch here or below (numpy, onnxruntime, pyserial): a lab PC needs only the runtime.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from skinlearn.cli.common import (
    JsonOpt,
    LiveOpt,
    NatNetOpt,
    OverwriteOpt,
    RigOpt,
    SkinPortOpt,
    TwinSeedOpt,
    ValvePortOpt,
    check_out,
    kv_table,
    live_server,
    number,
    output_console,
    print_json,
    session_progress,
    session_rig,
    stamped,
)
from skinlearn.config import Range, dumps_toml
from skinlearn.control.bundle import load_bundle
from skinlearn.control.config import ControllerConfig
from skinlearn.control.runner import ControlPolicy, RunResult, run_trajectory
from skinlearn.control.trajectory import PAPER_RMSE_DEG, PRESETS, parse_trajectory
from skinlearn.record.session import SessionFault
from skinlearn.rig.open import open_rig

# A run keeps its whole history in memory (for the RMSE and the figures; 128 bytes a tick,
# 92 MB for an hour at 200 Hz), so a run is at most an hour; record long sessions instead.
RUN_DURATION = Range(0.0, 3600.0, "s", open_lo=True)
RT_PRIORITY = Range(0, 99)  # SCHED_FIFO priorities are 1–99; 0 is normal scheduling


def _deg(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{x:.2f}°"


def progress_figures(loop: ControlPolicy, j: int) -> str:
    """The live figures of tick ``j``: q̂ (and q_d) per segment, Θ̂."""
    deg = [f"{math.degrees(x):.1f}" for x in loop.h_q_hat[j]]
    out = f"q̂ {'/'.join(deg)}°"
    if j >= loop.n_warm:
        out += f"  q_d {'/'.join(f'{math.degrees(x):.1f}' for x in loop.h_q_ref[j])}°"
    return out + f"  Θ̂ [{', '.join(f'{x:.3g}' for x in loop.state.theta)}]"


def result_table(r: RunResult, title: str) -> Table:
    s = r.session
    paper = PAPER_RMSE_DEG.get(r.trajectory)
    pt, pe = (f"{x:.2f}°" for x in paper) if paper else ("", "")  # the paper's figures
    t = kv_table(title, (), "paper")
    t.add_row("ended", escape(s.ended + (f": {s.fault}" if s.fault else "")))
    t.add_row("trajectory", r.trajectory)
    ticks = f"{s.ticks} of {s.planned_ticks} ({r.warmup_ticks} warm-up) at {r.rate_hz:g} Hz"
    t.add_row("ticks", ticks)
    t.add_row("tracking RMSE (mocap)", _deg(r.rmse_tracking_mocap_deg), pt)
    t.add_row("estimation RMSE (mocap)", _deg(r.rmse_estimation_mocap_deg), pe)
    if math.isfinite(r.rmse_tracking_truth_deg):
        t.add_row("tracking RMSE (twin truth)", _deg(r.rmse_tracking_truth_deg))
        t.add_row("estimation RMSE (twin truth)", _deg(r.rmse_estimation_truth_deg))
    t.add_row("max |tracking error| (mocap)", _deg(r.max_abs_tracking_error_deg))
    if len(r.segments) > 1:
        for i, seg in enumerate(r.segments, start=1):
            t.add_row(
                f"segment {i}: tracking / estimation RMSE (mocap)",
                f"{_deg(seg.rmse_tracking_mocap_deg)} / {_deg(seg.rmse_estimation_mocap_deg)}",
                f"{pt} / {pe}" if paper else "",
            )
    per = "[m·L², K, D]" + (" per segment" if len(r.segments) > 1 else "")
    t.add_row(f"Θ̂ final {per}", ", ".join(f"{x:.4g}" for x in r.theta_final))
    ranges = zip(r.theta_min, r.theta_max, strict=True)
    t.add_row("Θ̂ range", ", ".join(f"{a:.3g}…{b:.3g}" for a, b in ranges))
    t.add_row("torque saturated", f"{100 * r.saturated_fraction:.1f} % of ticks")
    late = f"{s.late_ticks} (p99 {s.late_p99_ms:.3f} ms, max {s.late_max_ms:.3f} ms)"
    t.add_row("late ticks (> 2 ms)", late)
    compute = f"{s.compute_p50_ms:.3f} / {s.compute_p99_ms:.3f} / {s.compute_max_ms:.3f} ms"
    t.add_row("tick compute p50 / p99 / max", compute)
    t.add_row("tick thread CPU p99", f"{s.cpu_p99_ms:.3f} ms")
    t.add_row("longest skin silence", f"{s.max_skin_silence_ms:.1f} ms")
    t.add_row("frames", f"skin {s.skin_frames}, mocap {s.mocap_frames}")
    t.add_row("vent", escape(s.vent))
    return t


def track(
    console: Console,
    title: str,
    as_json: bool,
    live: str | None,
    *loop: Any,
    json_extra: dict[str, object] | None = None,
    **run: Any,
) -> None:
    """``run_trajectory(*loop, **run)`` with its progress bar (and live view) on ``console``,
    then its :func:`result_table` (with ``--json`` its figures, after ``json_extra``; of a
    fault too, then raised), the files it wrote, how an interruption vented, and its exit code
    (``typer.Exit`` when non-zero)."""
    with live_server(live, console) as server, session_progress(console) as progress:
        task = progress.add_task("run", total=None, phase="starting", figures="")

        def show(loop: ControlPolicy) -> None:
            j = loop.ticks_done - 1
            if j < 0:
                return
            progress.update(
                task,
                total=loop.n_ticks,
                completed=loop.ticks_done,
                phase="warm-up" if j < loop.n_warm else "tracking",
                figures=progress_figures(loop, j),
            )

        try:
            # loop: run_trajectory's five positional arguments, which mypy cannot count
            r = run_trajectory(*loop, on_progress=show, live=server, **run)  # type: ignore[misc]
        except SessionFault as e:
            progress.stop()
            console.print(result_table(e.result, f"{title} (fault)"))
            if as_json:
                print_json(e.result.as_dict())
            raise
    console.print(result_table(r, title))
    if as_json:
        print_json({**(json_extra or {}), **r.as_dict()})
    for f in (str(run["out"]), *r.figures):
        console.print(escape(f"wrote {f}"))
    if r.session.ended == "interrupted":
        console.print(f"interrupted by {r.session.signal}: vent {r.session.vent}")
    if r.session.exit_code:
        raise typer.Exit(r.session.exit_code)


def run_cmd(
    bundle: Annotated[
        Path,
        typer.Argument(
            help="Bundle folder: model.onnx, calibration.json, "
            "controller.toml (written by 'skinlearn deploy')."
        ),
    ],
    trajectory: Annotated[
        str | None,
        typer.Option(
            help=f"{', '.join(PRESETS)}, an expression of t in rad (e.g. "
            "'0.3*sin(pi*t/5)'), or a CSV file (t_s, q_deg|q_rad). Default: uni-low "
            "for a one-skin model, bi-low for two."
        ),
    ] = None,
    duration: Annotated[
        float | None,
        number(RUN_DURATION, "Seconds of tracking (default: 60, a CSV's span)."),
    ] = None,
    rig: RigOpt = "sim",
    skin_port: SkinPortOpt = None,
    valve_port: ValvePortOpt = None,
    natnet_server: NatNetOpt = None,
    out: Annotated[
        Path | None, typer.Option(help="MCAP file (default: data/runs/<time>-<trajectory>.mcap).")
    ] = None,
    overwrite: OverwriteOpt = False,
    plot: Annotated[bool, typer.Option(help="Write the tracking and error PNGs.")] = True,
    plot_out: Annotated[
        Path | None,
        typer.Option(help="Path prefix of the PNGs (default: --out without its suffix)."),
    ] = None,
    controller: Annotated[
        Path | None, typer.Option(help="A controller TOML to use instead of the bundle's.")
    ] = None,
    paper: Annotated[
        bool,
        typer.Option(
            "--paper",
            help="The paper's law exactly: no projection, σ-modification, "
            "dead zone or saturation freeze.",
        ),
    ] = False,
    warmup: Annotated[
        bool | None,
        typer.Option(
            "--warmup/--no-warmup",
            help="Two inflate/deflate cycles per compartment "
            "first (default: the controller config's, on).",
        ),
    ] = None,
    seed: TwinSeedOpt = None,
    rt_priority: Annotated[
        int,
        number(
            RT_PRIORITY,
            "Run the ticks under SCHED_FIFO at this priority (Linux; needs CAP_SYS_NICE; "
            "0: normal scheduling).",
        ),
    ] = 0,
    live: LiveOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Track a degree-of-curvature trajectory: skins → ONNX estimate → adaptive control → PWM."""
    console = output_console(as_json)
    if out is not None:
        check_out(out, overwrite)
    b = load_bundle(bundle)
    cfg = ControllerConfig.load(controller) if controller is not None else b.controller
    if paper:
        cfg = dataclasses.replace(
            cfg, projection=False, sigma=0.0, dead_zone_rad_s=0.0, freeze_when_saturated=False
        )
    if warmup is not None:
        cfg = dataclasses.replace(cfg, warmup=warmup)
    n_seg = getattr(b.estimator, "outputs", 1)  # a model with n outputs: n segments
    if trajectory is None:
        trajectory = "bi-low" if len(b.features) > 2 else "uni-low"
    traj = parse_trajectory(trajectory, n_seg)
    rig_cfg, rig_meta = session_rig(rig, skin_port, valve_port, natnet_server, seed, live)
    if cfg.n_segments != n_seg:  # the robot's geometry: the twin's, else the controller TOML's
        if rig_cfg.kind != "sim":
            raise typer.BadParameter(
                f"the model estimates {n_seg} segments, the controller config has "
                f"{cfg.n_segments} (set lengths_m, mounting in a --controller TOML)",
                param_hint="'--controller'",
            )
        tw = rig_cfg.twin
        cfg = cfg.with_geometry((tw.segment.length_m,) * n_seg, tw.mounting, tw.tilt_rad)
    if rig_cfg.kind == "sim" and rig_cfg.twin.segments != n_seg:
        raise typer.BadParameter(
            f"the model estimates {n_seg} segment(s), the twin has {rig_cfg.twin.segments} "
            "(set [twin] segments in the rig TOML)",
            param_hint="'--rig'",
        )
    the_rig = open_rig(rig_cfg)
    if out is None:
        kind = "csv" if trajectory.endswith(".csv") else "expr"
        stem = trajectory if trajectory in PRESETS else kind
        out = check_out(stamped("data/runs", f"{stem}.mcap"), overwrite)
    prefix = (plot_out or out.with_suffix("")) if plot else None
    meta = {
        "bundle": str(bundle),
        "trajectory_spec": trajectory,
        **rig_meta,
        "paper_law": paper,
        "model_metadata": b.estimator.metadata,
        "rig_toml": dumps_toml(rig_cfg),
    }
    console.print(
        f"running {traj.name} at {b.rate_hz:g} Hz on "
        f"{the_rig.info.description or the_rig.info.kind} → {out}"
    )
    loop = (the_rig, b.estimator, b.calibrations, traj, cfg)
    track(
        console,
        f"run {out.name}",
        as_json,
        live,
        *loop,
        duration_s=duration,
        rate_hz=b.rate_hz,
        out=out,
        figures=prefix,
        metadata=meta,
        rt_priority=rt_priority,
    )

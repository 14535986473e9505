"""``skinlearn calibrate-pwm``: torque → PWM maps and the identification of K and D."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from skinlearn.calibrate.experiment import CalibrationConfig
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
    deprecated,
    field_number,
    hidden_alias,
    live_server,
    output_console,
    print_json,
    session_rig,
)
from skinlearn.record.session import SessionConfig, SessionStats
from skinlearn.rig.open import open_rig

C = CalibrationConfig  # the defaults and ranges of the experiment's flags


def calibrate_cmd(
    rig: RigOpt = "sim",
    skin_port: SkinPortOpt = None,
    valve_port: ValvePortOpt = None,
    natnet_server: NatNetOpt = None,
    compartment: Annotated[str, typer.Option(help="A, B or both.")] = "both",
    levels: Annotated[int, field_number(C, "levels", "PWM levels per compartment.")] = C.levels,
    settle_s: Annotated[
        float, field_number(C, "settle_s", "Longest wait for a level to settle, s.")
    ] = C.settle_s,
    duty_min: Annotated[float, field_number(C, "duty_min", "Lowest PWM level.")] = C.duty_min,
    duty_max: Annotated[float, field_number(C, "duty_max", "Highest PWM level.")] = C.duty_max,
    step_torque: Annotated[
        float, field_number(C, "step_torque_nm", "Identification step, Nm (nominal).")
    ] = C.step_torque_nm,
    rate: Annotated[
        float, field_number(SessionConfig, "rate_hz", "Tick rate in Hz.")
    ] = SessionConfig.rate_hz,
    seed: TwinSeedOpt = None,
    from_file: Annotated[
        Path | None,
        typer.Option("--from", help="Refit offline from a recorded calibration session."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(help="The session MCAP (default: data/raw/<time>-calib.mcap)."),
    ] = None,
    record_alias: Annotated[Path | None, hidden_alias("--record")] = None,
    calibration: Annotated[
        Path, typer.Option(help="calibration.json to write (what 'deploy' reads).")
    ] = Path("calibration.json"),
    plot: Annotated[bool, typer.Option(help="Write the fit's PNG.")] = True,
    plot_out: Annotated[
        Path | None, typer.Option(help="PNG path (default: --calibration's, as .png).")
    ] = None,
    mounting: Annotated[
        str | None,
        typer.Option(
            help="table, hanging or tilt: off a table the fit identifies gravity "
            "(default: the twin's; table on hardware)."
        ),
    ] = None,
    tilt: Annotated[
        float | None,
        typer.Option(
            help="With --mounting tilt: the base tangent's angle from straight down, degrees."
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
    live: LiveOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Step through PWM levels, fit torque → PWM cubics, and identify K and D (and, off a
    table, the gravity parameters m·g·L)."""
    from skinlearn.calibrate import report as rep
    from skinlearn.calibrate.fit import fit_session
    from skinlearn.calibrate.run import calibrate
    from skinlearn.record.inspect import read_session

    console = output_console(as_json)
    out = deprecated(record_alias, "--record", "--out") or out
    if out is not None and out.suffix == ".json":  # --out used to be the calibration
        raise typer.BadParameter(
            f"{out} looks like a calibration; --out is the session MCAP, "
            "the calibration goes to --calibration",
            param_hint="'--out'",
        )
    if compartment not in ("A", "B", "both"):
        raise typer.BadParameter("expected A, B or both", param_hint="'--compartment'")
    check_out(calibration, overwrite, "'--calibration'")
    png = check_out(plot_out or calibration.with_suffix(".png"), overwrite, "'--plot-out'")
    comps = ("A", "B") if compartment == "both" else (compartment,)
    try:
        cfg = CalibrationConfig(
            compartments=comps,
            levels=levels,
            settle_s=settle_s,
            duty_min=duty_min,
            duty_max=duty_max,
            step_torque_nm=step_torque,
        )
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    mcap: Path | None = None
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the report carries them; printed below
        if from_file is not None:
            src = read_session(from_file)
            stored = src.session_metadata().get("calibration_config")
            if isinstance(stored, dict):  # refit with the settings the session was run with
                stored["compartments"] = tuple(stored["compartments"])
                stored["lengths_m"] = tuple(stored.get("lengths_m", ()))
                cfg = replace(CalibrationConfig(), **stored)
            report = fit_session(src, cfg)
        else:
            mcap = check_out(
                out or Path("data/raw") / f"{datetime.now():%Y%m%d-%H%M%S}-calib.mcap", overwrite
            )
            rig_cfg, meta = session_rig(rig, skin_port, valve_port, natnet_server, seed, live)
            cfg = _mounted(cfg, rig_cfg, mounting, tilt)
            the_rig = open_rig(rig_cfg)
            n_seg = max(1, len(the_rig.info.compartments) // 2)
            if n_seg > 1:
                _per_segment(the_rig, cfg, mcap, calibration, png if plot else None, rate,
                             meta, overwrite, console, as_json)  # fmt: skip
                return
            with live_server(live, console) as server, console.status("calibrating") as status:

                def show(st: SessionStats) -> None:
                    status.update(f"calibrating: {st.elapsed_s:.0f} s, {st.ticks} ticks")

                fitted, stats = calibrate(the_rig, cfg, mcap, rate, meta, show, live=server)
            console.print(f"recorded {escape(str(mcap))}")
            if fitted is None:
                console.print(f"interrupted by {stats.signal}: vent {escape(stats.vent)}; no fit")
                raise typer.Exit(stats.exit_code)
            report = fitted
    for w in report.warnings:
        console.print(f"[yellow]warning:[/] {escape(w)}")
    report.calibration.save(calibration)
    written = [str(calibration)]
    if plot:
        written.append(str(rep.plot(report, png)))
    console.print(rep.table(report))
    console.print(escape(f"wrote {' and '.join(written)} ({time.perf_counter() - t0:.1f} s)"))
    if as_json:
        print_json({**dataclasses.asdict(report), "session": mcap, "wrote": written})


def _mounted(
    cfg: CalibrationConfig, rig_cfg: Any, mounting: str | None, tilt: float | None
) -> CalibrationConfig:
    """``cfg`` told how the robot is mounted: ``--mounting``/``--tilt`` (degrees), else the
    twin's mounting and segment lengths; a hardware rig lies on a table unless told."""
    changes: dict[str, Any] = {}
    if rig_cfg.kind == "sim":
        tw = rig_cfg.twin
        changes = {"mounting": tw.mounting, "tilt_rad": tw.tilt_rad,
                   "lengths_m": (tw.segment.length_m,) * tw.segments}  # fmt: skip
    if mounting is not None:
        changes["mounting"] = mounting
    if tilt is not None:
        if not math.isfinite(tilt) or abs(tilt) > 360:
            raise typer.BadParameter(f"{tilt} is not within [-360, 360]", param_hint="'--tilt'")
        changes["tilt_rad"] = math.radians(tilt)
    try:
        return replace(cfg, **changes)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="'--mounting'") from e


def segment_path(path: Path, segment: int) -> Path:
    """``cal.json`` → ``cal-seg2.json`` for segment 2 (1-based) of an n-segment robot."""
    return path.with_name(f"{path.stem}-seg{segment}{path.suffix}")


def _per_segment(
    the_rig: Any,
    cfg: CalibrationConfig,
    mcap: Path,
    calibration: Path,
    png: Path | None,
    rate: float,
    meta: dict[str, object],
    overwrite: bool,
    console: Any,
    as_json: bool,
) -> None:
    """calibrate-pwm on a robot of n > 1 segments: one session and one calibration per
    segment (``-seg<i>`` before each file's suffix), the others vented
    (:class:`skinlearn.calibrate.run.SegmentSlot`)."""
    from skinlearn.calibrate import report as rep
    from skinlearn.calibrate.run import calibrate

    n = len(the_rig.info.compartments) // 2
    files = [
        (segment_path(mcap, i), segment_path(calibration, i), png and segment_path(png, i))
        for i in range(1, n + 1)
    ]
    for m, c, p in files:
        for f in (m, c, p):
            if f is not None:
                check_out(f, overwrite)
    results = []
    for i, (m, c, p) in enumerate(files):
        t0 = time.perf_counter()
        with console.status(f"calibrating segment {i + 1} of {n}") as status:

            def show(st: SessionStats, i: int = i) -> None:
                status.update(f"segment {i + 1} of {n}: {st.elapsed_s:.0f} s, {st.ticks} ticks")

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                report, stats = calibrate(the_rig, cfg, m, rate, meta, show, segment=i)
        console.print(f"recorded {escape(str(m))}")
        if report is None:
            console.print(f"interrupted by {stats.signal}: vent {escape(stats.vent)}; no fit")
            raise typer.Exit(stats.exit_code)
        for w in report.warnings:
            console.print(f"[yellow]warning:[/] segment {i + 1}: {escape(w)}")
        report.calibration.save(c)
        written = [str(c)] + ([str(rep.plot(report, p))] if p is not None else [])
        table = rep.table(report)
        table.title = f"segment {i + 1} of {n}: {table.title or ''}"
        console.print(table)
        console.print(escape(f"wrote {' and '.join(written)} ({time.perf_counter() - t0:.1f} s)"))
        results.append({"segment": i + 1, **dataclasses.asdict(report), "session": m,
                        "wrote": written})  # fmt: skip
    if as_json:
        print_json({"segments": results})

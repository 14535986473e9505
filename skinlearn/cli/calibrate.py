"""``skinlearn calibrate-pwm``: torque → PWM maps and the identification of K and D."""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer
from rich.console import Console
from rich.markup import escape

from skinlearn.calibrate.experiment import CalibrationConfig
from skinlearn.cli.common import (
    JsonOpt,
    LiveOpt,
    MountingOpt,
    NatNetOpt,
    OverwriteOpt,
    RigOpt,
    SkinPortOpt,
    TiltOpt,
    TwinSeedOpt,
    ValvePortOpt,
    check_out,
    field_number,
    live_server,
    output_console,
    print_json,
    session_rig,
    stamped,
)
from skinlearn.record.session import SessionConfig, SessionStats
from skinlearn.rig.open import open_rig

if TYPE_CHECKING:
    from skinlearn.calibrate.fit import FitReport

C = CalibrationConfig  # the defaults and ranges of the experiment's flags


def calibrate_cmd(
    rig: RigOpt = "sim",
    skin_port: SkinPortOpt = None,
    valve_port: ValvePortOpt = None,
    natnet_server: NatNetOpt = None,
    compartment: Annotated[
        Literal["A", "B", "both"], typer.Option(help="The compartments to step.")
    ] = "both",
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
    calibration: Annotated[
        Path, typer.Option(help="calibration.json to write (what 'deploy' reads).")
    ] = Path("calibration.json"),
    plot: Annotated[bool, typer.Option(help="Write the fit's PNG.")] = True,
    plot_out: Annotated[
        Path | None, typer.Option(help="PNG path (default: --calibration's, as .png).")
    ] = None,
    mounting: MountingOpt = None,
    tilt: TiltOpt = None,
    overwrite: OverwriteOpt = False,
    live: LiveOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Step through PWM levels, fit torque → PWM cubics, and identify K and D (and, off a
    table, the gravity parameters m·g·L)."""
    from skinlearn.calibrate.fit import fit_session
    from skinlearn.calibrate.run import calibrate
    from skinlearn.record.inspect import read_session

    console = output_console(as_json)
    if out is not None and out.suffix == ".json":  # --out used to be the calibration
        raise typer.BadParameter(
            f"{out} looks like a calibration; --out is the session MCAP, "
            "the calibration goes to --calibration",
            param_hint="'--out'",
        )
    check_out(calibration, overwrite, "'--calibration'")
    png = (
        check_out(plot_out or calibration.with_suffix(".png"), overwrite, "'--plot-out'")
        if plot
        else None
    )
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
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the report carries them; printed below
        if from_file is not None:
            t0 = time.perf_counter()
            src = read_session(from_file)
            stored = src.session_metadata().get("calibration_config")
            if isinstance(stored, dict):  # refit with the settings the session was run with
                stored["compartments"] = tuple(stored["compartments"])
                stored["lengths_m"] = tuple(stored.get("lengths_m", ()))
                cfg = replace(CalibrationConfig(), **stored)
            written = _save(fit_session(src, cfg), calibration, png, console, t0)
            if as_json:
                print_json({**written, "session": None})
            return
        mcap = check_out(out or stamped("data/raw", "calib.mcap"), overwrite)
        rig_cfg, meta = session_rig(rig, skin_port, valve_port, natnet_server, seed, live)
        cfg = _mounted(cfg, rig_cfg, mounting, tilt)
        the_rig = open_rig(rig_cfg)
        n = max(1, len(the_rig.info.compartments) // 2)
        # n > 1 segments: one session and one calibration per segment (-seg<i> before each
        # file's suffix), the others vented (skinlearn.calibrate.run.SegmentSlot)
        files = [(mcap, calibration, png)]
        if n > 1:
            files = [
                (segment_path(mcap, i), segment_path(calibration, i), png and segment_path(png, i))
                for i in range(1, n + 1)
            ]
            for f in (f for fs in files for f in fs if f is not None):
                check_out(f, overwrite)
        results = []
        with live_server(live, console) as server:
            for i, (m, c, p) in enumerate(files):
                what = "calibrating" if n == 1 else f"segment {i + 1} of {n}"
                t0 = time.perf_counter()
                with console.status(what) as status:

                    def show(st: SessionStats, what: str = what) -> None:
                        status.update(f"{what}: {st.elapsed_s:.0f} s, {st.ticks} ticks")

                    report, stats = calibrate(the_rig, cfg, m, rate, meta, show, server, i)
                console.print(f"recorded {escape(str(m))}")
                if report is None:
                    console.print(
                        f"interrupted by {stats.signal}: vent {escape(stats.vent)}; no fit"
                    )
                    raise typer.Exit(stats.exit_code)
                saved = _save(report, c, p, console, t0, "" if n == 1 else what)
                results.append(
                    {"segment": i + 1, **saved, "session": m} if n > 1 else saved | {"session": m}
                )
    if as_json:
        print_json(results[0] if n == 1 else {"segments": results})


def _save(
    report: FitReport,
    calibration: Path,
    png: Path | None,
    console: Console,
    t0: float,
    what: str = "",
) -> dict[str, Any]:
    """Write ``report``'s calibration (and PNG) and show its warnings and table (``what``: the
    segment, before each); the ``--json`` result: the report and what was written."""
    from skinlearn.calibrate import report as rep

    where = f"{what}: " if what else ""
    for w in report.warnings:
        console.print(f"[yellow]warning:[/] {where}{escape(w)}")
    report.calibration.save(calibration)
    written = [str(calibration)] + ([str(rep.plot(report, png))] if png is not None else [])
    table = rep.table(report)
    if what:
        table.title = f"{where}{table.title or ''}"
    console.print(table)
    console.print(escape(f"wrote {' and '.join(written)} ({time.perf_counter() - t0:.1f} s)"))
    return {**asdict(report), "wrote": written}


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
    given = {"mounting": mounting, "tilt_rad": None if tilt is None else math.radians(tilt)}
    changes |= {k: v for k, v in given.items() if v is not None}
    try:
        return replace(cfg, **changes)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="'--mounting'") from e


def segment_path(path: Path, segment: int) -> Path:
    """``cal.json`` → ``cal-seg2.json`` for segment 2 (1-based) of an n-segment robot."""
    return path.with_name(f"{path.stem}-seg{segment}{path.suffix}")

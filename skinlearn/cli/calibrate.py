"""``skinlearn calibrate-pwm``: torque → PWM maps and the identification of K and D."""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from skinlearn.calibrate.experiment import CalibrationConfig
from skinlearn.cli.common import (
    NatNetOpt,
    RigOpt,
    SkinPortOpt,
    ValvePortOpt,
    console,
    rig_config_from_options,
    with_twin_seed,
)
from skinlearn.record.session import SessionStats
from skinlearn.rig.open import open_rig


def calibrate_cmd(
    rig: RigOpt = "sim",
    skin_port: SkinPortOpt = None,
    valve_port: ValvePortOpt = None,
    natnet_server: NatNetOpt = None,
    compartment: Annotated[str, typer.Option(help="A, B or both.")] = "both",
    levels: Annotated[int, typer.Option(help="PWM levels per compartment (≥ 4).")] = 12,
    settle_s: Annotated[float, typer.Option(help="Longest wait for a level to settle, s.")] = 6.0,
    duty_min: Annotated[float, typer.Option(help="Lowest PWM level.")] = 0.05,
    duty_max: Annotated[float, typer.Option(help="Highest PWM level.")] = 1.0,
    step_torque: Annotated[float, typer.Option(help="Identification step, Nm (nominal).")] = 1.0,
    rate: Annotated[float, typer.Option(help="Tick rate in Hz.")] = 85.0,
    seed: Annotated[
        int | None,
        typer.Option(
            help="Seeds the twin (default: twin.seed of the rig TOML, 0 for --rig sim).",
            show_default=False,
        ),
    ] = None,
    from_file: Annotated[
        Path | None,
        typer.Option("--from", help="Refit offline from a recorded calibration session."),
    ] = None,
    record_out: Annotated[
        Path | None, typer.Option("--record", help="Where the session MCAP goes.")
    ] = None,
    out: Annotated[Path, typer.Option(help="calibration.json to write.")] = Path(
        "calibration.json"
    ),
    plot_out: Annotated[
        Path | None, typer.Option("--plot", help="PNG (default: next to --out).")
    ] = None,
) -> None:
    """Step through PWM levels, fit torque → PWM cubics, and identify K and D."""
    from skinlearn.calibrate import report as rep
    from skinlearn.calibrate.fit import fit_session
    from skinlearn.calibrate.run import calibrate
    from skinlearn.record.inspect import read_session

    if compartment not in ("A", "B", "both"):
        raise typer.BadParameter("expected A, B or both", param_hint="--compartment")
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
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the report carries them; printed below
        if from_file is not None:
            src = read_session(from_file)
            stored = src.session_metadata().get("calibration_config")
            if isinstance(stored, dict):  # refit with the settings the session was run with
                stored["compartments"] = tuple(stored["compartments"])
                cfg = replace(CalibrationConfig(), **stored)
            report = fit_session(src, cfg)
        else:
            rig_cfg = with_twin_seed(
                rig_config_from_options(rig, skin_port, valve_port, natnet_server), seed
            )
            the_rig = open_rig(rig_cfg)
            meta: dict[str, object] = {"rig_spec": rig}
            if rig_cfg.kind == "sim":  # --seed, else the rig TOML's twin.seed
                meta["twin_seed"] = rig_cfg.twin.seed
            mcap = record_out or Path("data/raw") / f"{datetime.now():%Y%m%d-%H%M%S}-calib.mcap"
            with console.status("calibrating") as status:

                def show(st: SessionStats) -> None:
                    status.update(f"calibrating: {st.elapsed_s:.0f} s, {st.ticks} ticks")

                fitted, stats = calibrate(the_rig, cfg, mcap, rate, meta, show)
            console.print(f"recorded {escape(str(mcap))}")
            if fitted is None:
                console.print(f"interrupted by {stats.signal}: vent {escape(stats.vent)}; no fit")
                raise typer.Exit(stats.exit_code)
            report = fitted
    for w in report.warnings:
        console.print(f"[yellow]warning:[/] {escape(w)}")
    report.calibration.save(out)
    png = rep.plot(report, plot_out or out.with_suffix(".png"))
    console.print(rep.table(report))
    console.print(escape(f"wrote {out} and {png} ({time.perf_counter() - t0:.1f} s)"))

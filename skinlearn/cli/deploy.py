"""``skinlearn deploy``: the trained estimator as ONNX, bundled with the calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from skinlearn.cli.common import console, kv_table


def deploy_cmd(
    model: Annotated[Path, typer.Argument(help="A model folder written by 'skinlearn train'.")],
    calibration: Annotated[
        list[Path] | None,
        typer.Option(
            help="calibration.json from 'skinlearn calibrate-pwm' (default calibration.json); "
            "for a model of n segments repeat it once per segment, base to tip "
            "(calibrate-pwm's calibration-seg1.json …), or give one for all.",
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Bundle folder (default: MODEL-bundle beside MODEL).")
    ] = None,
    controller: Annotated[
        Path | None, typer.Option(help="A controller.toml to bundle instead of the defaults.")
    ] = None,
) -> None:
    """Export to single-step ONNX, check it, verify parity with torch, write the bundle."""
    from skinlearn.calibrate.pwm_map import Calibration
    from skinlearn.control.config import ControllerConfig

    # the two small files first: a bad one is named before torch and onnx are even loaded
    ctl = ControllerConfig.load(controller) if controller is not None else None
    calibrations = calibration or [Path("calibration.json")]
    for c in calibrations:
        Calibration.load(c)
    from skinlearn.deploy.export import PARITY_TOLERANCE_RAD, deploy

    target = out or model.parent / f"{model.name}-bundle"
    with console.status(f"exporting {model} and checking parity"):
        rep = deploy(model, calibrations, target, ctl)
    test = "— (no test split)" if rep.test_rmse_deg is None else f"{rep.test_rmse_deg:.3f}°"
    parity = (
        f"{rep.parity_max_rad:.2e} rad max over {rep.parity_steps} steps "
        f"(limit {PARITY_TOLERANCE_RAD:g})"
    )
    rows = [
        ("features", ", ".join(rep.features)),
        ("hidden size", str(rep.hidden)),
        ("rate", f"{rep.rate_hz:g} Hz"),
        ("parity, torch vs onnxruntime", parity),
        ("parity inputs", rep.parity_inputs),
        ("test RMSE (training)", test),
        ("files", ", ".join(("model.onnx", *rep.calibrations, "controller.toml"))),
    ]
    console.print(kv_table(f"bundle {rep.bundle}", rows))
    console.print(escape(f"run it: skinlearn run {rep.bundle} --trajectory uni-low"))

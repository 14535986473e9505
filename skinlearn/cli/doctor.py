"""``skinlearn doctor``: check a rig before a session."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from skinlearn.cli.common import (
    JsonOpt,
    NatNetOpt,
    RigOpt,
    SkinPortOpt,
    ValvePortOpt,
    describe_rig,
    output_console,
    print_json,
    rig_config_from_options,
)

MARK = {"ok": "[green]✓[/]", "warn": "[yellow]![/]", "fail": "[red]✗[/]"}


def doctor_cmd(
    rig: RigOpt = "sim",
    skin_port: SkinPortOpt = None,
    valve_port: ValvePortOpt = None,
    natnet_server: NatNetOpt = None,
    as_json: JsonOpt = False,
    move: Annotated[
        bool,
        typer.Option(
            help="Step each segment's compartments in turn (the robot moves; about 3 s a "
            "segment): each must bend its segment the right way and its skins must follow."
        ),
    ] = True,
) -> None:
    """Check ports, firmware, the skin stream, the valve watchdog, NatNet and tracking, then
    each segment's compartments and skins. Exits 1 when a check failed."""
    from skinlearn.rig.doctor import check_rig

    console = output_console(as_json)
    cfg = rig_config_from_options(rig, skin_port, valve_port, natnet_server)
    with console.status("checking the rig"):
        checks = check_rig(cfg, move=move)
    where = describe_rig(rig, cfg, bool(skin_port or valve_port or natnet_server))
    t = Table(title=escape(f"skinlearn doctor: {where}"))
    for col in ("", "check", "found", "how to fix"):
        t.add_column(col)
    for c in checks:
        t.add_row(MARK[c.status], escape(c.name), escape(c.detail), escape(c.fix))
    console.print(t)
    failed = [c for c in checks if c.status == "fail"]
    if as_json:
        print_json({"rig": where, "ready": not failed, "checks": checks})
    if failed:
        console.print(
            f"[red]{len(failed)} check(s) failed[/]: {escape(', '.join(c.name for c in failed))}"
        )
        raise typer.Exit(1)
    console.print("[green]the rig is ready[/]")

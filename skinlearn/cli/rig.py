"""``skinlearn rig``: the emulated rig, and rig configuration files."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.live import Live
from rich.markup import escape
from rich.table import Table

from skinlearn.cli.common import (
    CLIENT_PORT,
    SERVER_PORT,
    WATCH_S,
    LiveOpt,
    OverwriteOpt,
    PrintOutOpt,
    TwinTomlOpt,
    console,
    field_number,
    live_server,
    number,
    print_or_write,
)
from skinlearn.cli.mocap import parse_version
from skinlearn.cli.sim import load_twin_config
from skinlearn.config import dumps_toml
from skinlearn.record.patterns import PatternConfig
from skinlearn.rig.config import RigConfig
from skinlearn.rig.emulate import EmulatorConfig

E = EmulatorConfig  # the emulator's defaults

app = typer.Typer(help="The emulated rig and rig configuration.", no_args_is_help=True)


@app.command("emulate")
def emulate_cmd(
    seed: Annotated[int, field_number(PatternConfig, "seed", "Seeds the twin.")] = 0,
    combined: Annotated[bool, typer.Option(help="One board doing both (one port).")] = E.combined,
    natnet_version: Annotated[
        str, typer.Option(help="3.0 (Motive 2.x) or 4.1 (3.x).")
    ] = E.natnet_version,
    command_port: Annotated[
        int, number(SERVER_PORT, "NatNet command port (0: any free one).")
    ] = E.command_port,
    data_port: Annotated[int, number(CLIENT_PORT, "NatNet multicast data port.")] = E.data_port,
    multicast: Annotated[
        bool,
        typer.Option(
            "--multicast/--unicast", help="Also stream multicast on 127.0.0.1, or unicast only."
        ),
    ] = E.multicast,
    write_rig: Annotated[
        Path, typer.Option(help="Write a rig TOML that connects to this emulator (replaced).")
    ] = Path("emulated-rig.toml"),
    duration: Annotated[float | None, number(WATCH_S, "Stop after S seconds.")] = None,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            metavar="KIND[=VALUE]@T[:DURATION]",
            help="Inject a fault T s after the host first connects, for DURATION s (default: "
            "to the end); repeatable. Kinds: mocap-stop, mocap-nan, skin-drop[=FRACTION], "
            "skin-vanish, valve-vanish, freeze, slow-board[=HZ] (docs/protocol.md §9).",
        ),
    ] = None,
    live_at: LiveOpt = None,
    config: TwinTomlOpt = None,
) -> None:
    """Run the twin in real time behind two pseudo-terminal boards and a NatNet server."""

    from skinlearn.rig.emulate import EmulatedRig, parse_fault

    parse_version(natnet_version)
    if write_rig.is_dir():
        raise typer.BadParameter(f"{write_rig} is a folder", param_hint="'--write-rig'")
    specs = fault or []
    faults = tuple(parse_fault(f) for f in specs)

    cfg = EmulatorConfig(
        twin=load_twin_config(config, seed),
        combined=combined,
        natnet_version=natnet_version,
        command_port=command_port,
        data_port=data_port,
        multicast=multicast,
        faults=faults,
    )
    with live_server(live_at, console, recorded=False) as server, EmulatedRig(cfg) as em:
        if server is not None:  # what the boards and Motive send, as a session file has it
            from skinlearn.record.live import DeviceFeed
            from skinlearn.rig.open import open_rig

            em.tap = DeviceFeed(server, open_rig(em.rig_config()).info)
        em.write_rig_toml(write_rig)
        udp = f"unicast, multicast {cfg.multicast_group}:{data_port}" if multicast else "unicast"
        bodies = zip(em.twin.mocap.names, em.twin.mocap.ids, strict=True)
        info = Table(title="emulated rig", show_header=False)
        info.add_row("skin board", em.skin_pty.path)
        info.add_row("valve board", em.valve_pty.path + (" (combined)" if combined else ""))
        natnet = f"127.0.0.1:{em.server.command_port} (NatNet {natnet_version}, {udp})"
        info.add_row("NatNet server", natnet)
        info.add_row("rigid bodies", ", ".join(f"{name} (id {i})" for name, i in bodies))
        if cfg.twin.segments > 1:
            info.add_row(
                "segments",
                f"{cfg.twin.segments}: compartments {', '.join(cfg.twin.compartments)}",
            )
        info.add_row("rig config", f"{write_rig}  →  skinlearn record --rig {write_rig}")
        if specs:
            info.add_row("faults", escape(", ".join(specs)) + " (s after the host connects)")
        console.print(info)
        console.print("running until Ctrl-C")
        t0 = time.monotonic()
        shown: set[int] = set()
        try:
            with Live(console=console, refresh_per_second=2, transient=False) as live:
                while duration is None or time.monotonic() - t0 < duration:
                    em.check()
                    now = {i for i, f in enumerate(faults) if f in em.active_faults()}
                    for i in sorted(now ^ shown):
                        clock = em.fault_clock_s() or 0.0
                        state = "begins" if i in now else "ends"
                        live.console.print(escape(f"fault {specs[i]} {state} at {clock:.2f} s"))
                    shown = now
                    st, tw = em.stats, em.twin.state
                    q = "  ".join(f"{math.degrees(v):6.1f}°" for v in tw.q_seg)
                    live.update(
                        f"t {time.monotonic() - t0:7.1f} s   skin frames {st.skin_frames_sent}   "
                        f"mocap frames {st.mocap_frames_sent}   duty {em.valve_board.duty}   "
                        f"q {q}   watchdog trips {st.watchdog_trips}"
                    )
                    time.sleep(0.25)
        except KeyboardInterrupt:
            pass
    console.print("emulator stopped")


@app.command("config")
def config_cmd(
    out: PrintOutOpt = None,
    hardware: Annotated[bool, typer.Option(help="A hardware rig (else the twin).")] = True,
    overwrite: OverwriteOpt = False,
) -> None:
    """Print a rig TOML with every key and its default (edit, then pass with --rig)."""
    cfg = RigConfig(kind="hardware" if hardware else "sim")
    text = dumps_toml(cfg)
    if hardware:
        text = text.split("[twin]")[0].rstrip() + "\n"
    print_or_write(text, out, overwrite)

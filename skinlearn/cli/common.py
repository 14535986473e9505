"""Shared option types and error handling for the CLI."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from skinlearn.calibrate import CalibrationError
from skinlearn.config import ConfigError, Range, field_range, json_safe
from skinlearn.data.schema import DatasetError
from skinlearn.record.inspect import SessionFileError
from skinlearn.record.live import DEFAULT_ADDRESS, LiveServer, looks_like_address, parse_address
from skinlearn.record.patterns import PatternConfig
from skinlearn.rig.base import RigError
from skinlearn.rig.config import RigConfig
from skinlearn.rig.open import load_rig_config, names_key
from skinlearn.train import TrainError

console = Console()
console_err = Console(stderr=True, soft_wrap=True)

# Library errors that the CLI reports as one line and exit code 1 (no traceback).
KNOWN_ERRORS: tuple[type[Exception], ...] = (
    ConfigError,
    CalibrationError,
    RigError,
    SessionFileError,
    DatasetError,
    TrainError,
    FileNotFoundError,
)


# -- numbers: every numeric flag has a finite, documented range -------------------------------


def _range_check(rng: Range) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if v is None or v in rng:
                continue
            if isinstance(v, float) and not math.isfinite(v):
                raise typer.BadParameter(f"{v} is not a finite number (range {rng})")
            raise typer.BadParameter(f"{v} is outside {rng}")
        return value

    return check


def number(rng: Range, help: str, *names: str, **kwargs: Any) -> Any:
    """A ``typer.Option`` for a number in ``rng``: NaN, ±inf and values outside are usage
    errors (exit 2) naming the flag and the value; the range is shown in ``--help``."""
    return typer.Option(*names, help=f"{help} Range {rng}.", callback=_range_check(rng), **kwargs)


def field_number(cls: type, name: str, help: str, *names: str, **kwargs: Any) -> Any:
    """:func:`number` with the range declared on dataclass field ``cls.name`` (the one source
    of the bound; the command's default comes from the same dataclass)."""
    return number(field_range(cls, name), help, *names, **kwargs)


# Ranges shared by several commands (a dataclass field's own range is read with field_number).
SERVER_PORT = Range(0, 65535)  # a port to serve on; 0 lets the system pick a free one
CLIENT_PORT = Range(1, 65535)  # a port to connect to
WATCH_S = Range(0.0, 24 * 3600.0, "s", open_lo=True)  # how long to watch or serve a stream

MountingOpt = Annotated[
    Literal["table", "hanging", "tilt"] | None,
    typer.Option(help="How the robot is mounted (default: the twin's; table on hardware)."),
]
TiltOpt = Annotated[
    float | None,
    number(
        Range(-360.0, 360.0, "°"),
        "With --mounting tilt: the base tangent's angle from straight down (180: standing).",
    ),
]


TWIN_SEED_HELP = "the twin (default: twin.seed of the rig TOML, 0 for --rig sim)"
SeedOpt = Annotated[
    int | None,
    field_number(
        PatternConfig,
        "seed",
        f"Seeds the pattern (default 0) and {TWIN_SEED_HELP}.",
        show_default=False,
    ),
]
TwinSeedOpt = Annotated[
    int | None,
    field_number(PatternConfig, "seed", f"Seeds {TWIN_SEED_HELP}.", show_default=False),
]


# -- output files ------------------------------------------------------------------------------

OverwriteOpt = Annotated[
    bool, typer.Option("--overwrite", help="Replace output files that already exist.")
]
OverwritePngOpt = Annotated[bool, typer.Option("--overwrite", help="Replace the PNG if it exists.")]


PrintOutOpt = Annotated[Path | None, typer.Option("--out", help="Write here instead of printing.")]
TwinTomlOpt = Annotated[
    Path | None,
    typer.Option("--config", help="Twin config TOML (as 'skinlearn sim config' prints it)."),
]


def print_or_write(text: str, out: Path | None, overwrite: bool) -> None:
    """``text`` on stdout, or into the file ``out`` (see :func:`check_out`)."""
    if out is None:
        typer.echo(text, nl=False)
    else:
        check_out(out, overwrite).write_text(text)
        console.print(escape(f"wrote {out}"))


def stamped(folder: str, name: str) -> Path:
    """A default output path: ``FOLDER/<local time>-NAME``."""
    return Path(folder) / f"{datetime.now():%Y%m%d-%H%M%S}-{name}"


def check_out(path: Path, overwrite: bool, flag: str = "'--out'") -> Path:
    """Refuse, as a usage error naming ``flag``, an output path that is a folder, or a file
    that exists unless ``overwrite`` (a device such as /dev/null is not a file: it passes).
    Checked before any work starts."""
    if path.is_dir():
        raise typer.BadParameter(f"{path} is a folder; give a file name", param_hint=flag)
    if path.is_file() and not overwrite:
        raise typer.BadParameter(f"{path} exists; pass --overwrite to replace it", param_hint=flag)
    return path


# -- machine-readable results ------------------------------------------------------------------

JsonOpt = Annotated[
    bool,
    typer.Option(
        "--json",
        help="Print the result as one JSON object on stdout (tables and progress go to stderr).",
    ),
]


def print_json(obj: Any) -> None:
    """Write ``obj`` (see :func:`skinlearn.config.json_safe`) to stdout as one line of strict
    JSON."""
    sys.stdout.write(json.dumps(json_safe(obj), allow_nan=False) + "\n")
    sys.stdout.flush()


def kv_table(title: str, rows: Iterable[Sequence[str]] = (), *more: str) -> Table:
    """A table of quantities and their values (and ``more`` right-aligned columns: a row may
    leave them blank)."""
    t = Table(title=title)
    t.add_column("quantity")
    for column in ("value", *more):
        t.add_column(column, justify="right")
    for row in rows:
        t.add_row(*row)
    return t


def output_console(as_json: bool) -> Console:
    """Where a command's tables and progress go: stdout, or stderr when stdout carries JSON."""
    return console_err if as_json else console


# -- the rig: --rig sim | RIG.toml, or hardware flags ------------------------------------------
RigOpt = Annotated[
    str,
    typer.Option(
        "--rig",
        help="'sim' (the digital twin), or a rig TOML file (see 'skinlearn rig config').",
    ),
]
SkinPortOpt = Annotated[
    str | None,
    typer.Option("--skin-port", help="Skin board serial port or pyserial URL (hardware rig)."),
]
ValvePortOpt = Annotated[
    str | None,
    typer.Option("--valve-port", help="Valve board serial port or pyserial URL (hardware rig)."),
]
NatNetOpt = Annotated[
    str | None,
    typer.Option("--natnet-server", help="Motive's address for NatNet (hardware rig)."),
]


def rig_config_from_options(
    rig: str, skin_port: str | None, valve_port: str | None, natnet_server: str | None
) -> RigConfig:
    """The rig a command was pointed at. Any hardware flag makes it a hardware rig; each flag
    overrides only its own key of the TOML. ``--skin-port`` alone also moves the valves when
    they are on one combined board: when the TOML names no valve port, or the same port for
    both."""
    cfg = load_rig_config(rig)
    if skin_port or valve_port or natnet_server:
        if valve_port:
            valves = valve_port
        elif skin_port and (
            not names_key(rig, "valves", "port") or cfg.valves.port == cfg.skin.port
        ):
            valves = skin_port
        else:
            valves = cfg.valves.port
        cfg = dataclasses.replace(
            cfg,
            kind="hardware",
            skin=dataclasses.replace(cfg.skin, port=skin_port or cfg.skin.port),
            valves=dataclasses.replace(cfg.valves, port=valves),
            mocap=dataclasses.replace(cfg.mocap, server=natnet_server or cfg.mocap.server),
        )
    return cfg


def describe_rig(rig: str, cfg: RigConfig, flags: bool = False) -> str:
    """What a command runs against, for titles: the twin, or the ports and the NatNet server,
    and the TOML they came from (``flags``: some came from hardware flags)."""
    if cfg.kind == "sim":
        where = "the digital twin"
    elif cfg.skin.port == cfg.valves.port:
        where = f"skin and valves {cfg.skin.port} (combined), NatNet {cfg.mocap.server}"
    else:
        where = f"skin {cfg.skin.port}, valves {cfg.valves.port}, NatNet {cfg.mocap.server}"
    if rig == "sim":
        return where if flags else f"sim ({where})"
    return f"{rig}{' + flags' if flags else ''} ({where})"


def session_rig(
    rig: str,
    skin_port: str | None,
    valve_port: str | None,
    natnet_server: str | None,
    seed: int | None,
    live: str | None,
) -> tuple[RigConfig, dict[str, object]]:
    """The rig of a session command (``record``, ``calibrate-pwm``, ``run``) and the session
    metadata naming it. ``--seed`` reseeds the twin when given (without it the TOML's
    ``twin.seed``, 0 for ``--rig sim``, stays; a hardware rig has no twin to seed); a twin
    watched ``--live`` runs in real time (a hardware rig always does)."""
    cfg = rig_config_from_options(rig, skin_port, valve_port, natnet_server)
    meta: dict[str, object] = {"rig_spec": rig}
    if cfg.kind == "sim":
        if seed is not None:
            cfg = dataclasses.replace(cfg, twin=dataclasses.replace(cfg.twin, seed=seed))
        if live is not None:
            cfg = dataclasses.replace(cfg, realtime=True)
        meta["twin_seed"] = cfg.twin.seed
    return cfg, meta


def session_progress(out: Console) -> Progress:
    """The live bar of a session on ``out``: its phase, the bar, the figures so far, elapsed
    and remaining time (``add_task(..., phase=..., figures=...)``)."""
    return Progress(
        TextColumn("[bold]{task.fields[phase]}"),
        BarColumn(),
        TextColumn("{task.fields[figures]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=out,
        transient=True,
    )


# -- the live view: --live [HOST:PORT] ----------------------------------------------------------
LiveOpt = Annotated[
    str | None,
    typer.Option(
        "--live",
        metavar="[HOST:PORT]",
        show_default=False,
        help="Serve the session as it happens over the Foxglove WebSocket protocol (--live "
        f"alone: {DEFAULT_ADDRESS}, loopback; name another address to serve beyond this "
        "machine; port 0: any free one). The twin then runs in real time. Foxglove layout: "
        "docs/foxglove/skinlearn-layout.json (docs/live.md).",
    ),
]


def live_argv(args: list[str]) -> list[str]:
    """The command line with ``--live`` alone (no ``HOST:PORT`` after it) spelled
    ``--live=<default address>``: the option takes an optional value, which typer cannot."""
    out = list(args)
    for i, a in enumerate(args):
        if a == "--live" and not (i + 1 < len(args) and looks_like_address(args[i + 1])):
            out[i] = f"--live={DEFAULT_ADDRESS}"
    return out


@contextlib.contextmanager
def live_server(
    address: str | None, out: Console, recorded: bool = True
) -> Iterator[LiveServer | None]:
    """The live view's server for ``--live ADDRESS`` (None: no server), with where to connect
    printed on ``out`` before and what it sent after (``recorded``: into a session file)."""
    if address is None:
        yield None
        return
    host, port = parse_address(address)
    live = LiveServer(host, port)
    out.print(f"live view on {live.url}", soft_wrap=True)
    try:
        yield live
    finally:
        live.close()  # sends what is still queued
        st = live.stats
        out.print(
            f"live view: {st.sent} messages and {st.scenes} scene updates sent, "
            f"{st.dropped} dropped" + (" (the session file has them all)" if recorded else ""),
            soft_wrap=True,
        )

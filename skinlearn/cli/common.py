"""Shared option types and error handling for the CLI."""

from __future__ import annotations

import dataclasses
from typing import Annotated

import typer
from rich.console import Console

from skinlearn.calibrate import CalibrationError
from skinlearn.config import ConfigError
from skinlearn.data.schema import DatasetError
from skinlearn.record.inspect import SessionFileError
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


def with_twin_seed(cfg: RigConfig, seed: int | None) -> RigConfig:
    """``cfg`` with the twin reseeded by ``--seed`` when it was given; without it the TOML's
    ``twin.seed`` (0 for ``--rig sim``) stays. A hardware rig has no twin to seed."""
    if seed is None or cfg.kind != "sim":
        return cfg
    return dataclasses.replace(cfg, twin=dataclasses.replace(cfg.twin, seed=seed))

"""Open the rig a command names: ``sim`` (the twin), a rig TOML, or a config built from flags."""

from __future__ import annotations

import tomllib
from pathlib import Path

from skinlearn.config import ConfigError, from_dict, read_toml
from skinlearn.rig.base import Rig
from skinlearn.rig.config import RigConfig, fill_from_segments


def load_rig_config(spec: str | Path) -> RigConfig:
    """``"sim"`` → the twin's defaults; a path → that TOML file."""
    if str(spec) == "sim":
        return RigConfig()
    path = Path(spec)
    if path.suffix != ".toml":
        raise ConfigError(f"--rig {spec}: expected 'sim' or a rig .toml file")
    data = read_toml(path)
    try:
        data = fill_from_segments(data, str(path))
    except ValueError as e:
        raise ConfigError(str(e)) from e
    return from_dict(RigConfig, data, str(path))


def names_key(spec: str | Path, table: str, key: str) -> bool:
    """Whether the rig TOML ``spec`` sets ``key`` in ``[table]`` itself (not by default);
    False for ``"sim"`` and for a file that cannot be read (:func:`load_rig_config` says why)."""
    if str(spec) == "sim":
        return False
    try:
        data = tomllib.loads(Path(spec).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    section = data.get(table)
    return isinstance(section, dict) and key in section


def open_rig(cfg: RigConfig) -> Rig:
    """The rig described by ``cfg`` (not yet connected; use it as a context manager)."""
    if cfg.kind == "sim":
        from skinlearn.rig.sim import SimRig

        return SimRig(cfg.twin, max_duty=cfg.max_duty, realtime=cfg.realtime)
    from skinlearn.rig.hardware import HardwareRig

    return HardwareRig(cfg)

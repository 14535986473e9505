"""Config loading: TOML round trips, partial files, clear errors naming the file and key."""

from pathlib import Path

import pytest

from skinlearn.config import ConfigError, dumps_toml, load_toml
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.twin import Twin


def test_defaults_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "twin.toml"
    path.write_text(dumps_toml(TwinConfig()))
    assert load_toml(TwinConfig, path) == TwinConfig()


def test_partial_file_keeps_defaults(tmp_path: Path) -> None:
    path = tmp_path / "twin.toml"
    path.write_text("seed = 9\n[segment]\nmass_kg = 0.2\n[skin_b]\ngauge_factor = 7\n")
    cfg = load_toml(TwinConfig, path)
    assert cfg.seed == 9 and cfg.segment.mass_kg == 0.2 and cfg.skin_b.gauge_factor == 7.0
    assert cfg.skin_b.bend_sign == -1.0  # the rest of skin B keeps B's defaults
    assert cfg.segment.length_m == TwinConfig().segment.length_m
    Twin(cfg)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[segment]\nmas_kg = 0.2\n", r"twin.toml.segment: unknown key 'mas_kg'"),
        ("[segment]\nmass_kg = 'heavy'\n", r"twin.toml.segment.mass_kg: expected a number"),
        (
            "[segment]\nmass_kg = -1.0\n",
            r"twin.toml.segment: mass_kg must be a finite number in \(0, 100\] kg",
        ),
        ("[mocap]\nmount_position_m = [1, 2]\n", r"mount_position_m: expected 3 values"),
        ("seed = 1.5\n", r"twin.toml.seed: expected an integer"),
        ("[segment\n", r"twin.toml: not valid TOML"),
    ],
)
def test_errors_name_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "twin.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_toml(TwinConfig, path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_toml(TwinConfig, tmp_path / "nope.toml")

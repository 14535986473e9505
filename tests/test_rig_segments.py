"""The rig TOML's ``[[segments]]``: each segment's compartments, skins and ring bodies; an
emulated two-segment rig checked by ``doctor``, recorded and built into a dataset through the
installed commands; the configs refused with one line."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from installed_cli import emulated_rig, error_line, skinlearn

from skinlearn.config import ConfigError
from skinlearn.data.table import read_dataset
from skinlearn.rig.config import MocapLinkConfig, RigConfig, RigSegment, ValvePortConfig
from skinlearn.rig.hardware import HardwareRig
from skinlearn.rig.open import load_rig_config

TWO = """kind = "hardware"

[skin]
rate_hz = 200

[[segments]]
compartments = ["A1", "B1"]
skins = ["A1", "B1"]
bodies = ["base", "ring1"]

[[segments]]
compartments = ["A2", "B2"]
skins = ["A2", "B2"]
bodies = ["ring1", "tip"]
"""


def _load(tmp_path: Path, text: str) -> RigConfig:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return load_rig_config(path)


def test_one_segment_files_keep_their_meaning(tmp_path: Path) -> None:
    """Without [[segments]] a file means what it meant: one segment of every compartment and
    skin between base and tip, or with ring_bodies 2n compartments two by two and each skin
    named like a compartment on that compartment's segment."""
    cfg = _load(tmp_path, 'kind = "hardware"\n')
    assert cfg.segments == () and cfg.compartments == ("A", "B")
    assert cfg.segment_map == (RigSegment(("A", "B"), ("A", "B"), ("base", "tip")),)
    assert cfg.valve_channels == (0, 1)
    legacy = _load(
        tmp_path,
        'kind = "hardware"\n[skin]\nrate_hz = 200\nchannels = ["A1", "B1", "B2", "C"]\n'
        '[valves]\ncompartments = ["A1", "B1", "A2", "B2"]\n'
        '[mocap]\nring_bodies = ["base", "ring1", "tip"]\n',
    )
    assert legacy.segment_map == (
        RigSegment(("A1", "B1"), ("A1", "B1"), ("base", "ring1")),
        RigSegment(("A2", "B2"), ("B2",), ("ring1", "tip")),
    )


def test_segments_fill_the_board_lists_and_the_ring_bodies(tmp_path: Path) -> None:
    cfg = _load(tmp_path, TWO)
    assert cfg.valves.compartments == ("A1", "B1", "A2", "B2")
    assert cfg.skin.channels == ("A1", "B1", "A2", "B2")
    assert cfg.mocap.bodies == ("base", "ring1", "tip")
    assert cfg.compartments == ("A1", "B1", "A2", "B2") and cfg.valve_channels == (0, 1, 2, 3)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            ('["A2", "B2"]', '["A2", "A1"]'),
            "segments[2].compartments: 'A1' is used twice (also by segments[1])",
        ),
        (('skins = ["A2", "B2"]', 'skins = ["A2", "B1"]'), "segments[2].skins: 'B1' is used"),
        (('bodies = ["ring1", "tip"]', ""), "segments[2].bodies is missing"),
        (('bodies = ["ring1", "tip"]', 'bodies = ["ring2", "tip"]'), "segments[1] ends at"),
        (
            ("[skin]", '[valves]\ncompartments = ["A1", "B1"]\n\n[skin]'),
            "segments name 4 compartments but the valve board has 2",
        ),
        (
            ("[skin]", '[mocap]\ntip_body = "end"\n\n[skin]'),
            "mocap.tip_body: 'end', but the segments' tip ring body is 'tip'",
        ),
        (("rate_hz = 200", "rate_hz = 250"), "4 skin channels stream at most 242 Hz"),
        (
            ('["A1", "B1"]\nskins', '["A1"]\nskins'),
            "segments[1].compartments must name 2 valve channels",
        ),
    ],
)
def test_inconsistent_segments_are_refused_naming_file_and_field(
    tmp_path: Path, change: tuple[str, str], message: str
) -> None:
    old, new = change
    assert old in TWO
    with pytest.raises(ConfigError) as info:
        _load(tmp_path, TWO.replace(old, new, 1))
    assert str(info.value).startswith(str(tmp_path / "rig.toml")) and message in str(info.value)


def test_more_channels_than_the_line_protocol_carries_are_refused(tmp_path: Path) -> None:
    nine = ", ".join(f'"C{i}"' for i in range(9))
    with pytest.raises(ConfigError, match=r"valves.compartments must name 1 to 8 channels"):
        _load(tmp_path, f"[valves]\ncompartments = [{nine}]\n")
    with pytest.raises(ConfigError, match=r"skin.channels names 'A' twice"):
        _load(tmp_path, '[skin]\nchannels = ["A", "A"]\n')


def test_the_rig_drives_each_segment_on_its_own_valve_channels() -> None:
    """Segments in another order than the board's channels, and a spare channel: the rig's
    PWM order is segment by segment; each duty goes to its channel, the spare stays vented,
    and what the board applied comes back in the rig's order."""
    cfg = RigConfig(
        kind="hardware",
        valves=ValvePortConfig(compartments=("spare", "A2", "B2", "A1", "B1")),
        mocap=MocapLinkConfig(ring_bodies=("base", "ring1", "tip")),
        segments=(
            RigSegment(("A1", "B1"), (), ("base", "ring1")),
            RigSegment(("A2", "B2"), ("A", "B"), ("ring1", "tip")),
        ),
    )
    rig = HardwareRig(cfg)
    assert rig.info.compartments == ("A1", "B1", "A2", "B2")
    board = rig._board_order((0.1, 0.2, 0.3, 0.4))
    assert board == (0.0, 0.3, 0.4, 0.1, 0.2)
    assert rig._rig_order(board) == (0.1, 0.2, 0.3, 0.4)


@pytest.fixture
def two_segment_emulator(tmp_path: Path) -> Iterator[Path]:
    """``skinlearn rig emulate`` of a two-segment twin (4 skins at 200 Hz, the byte budget's
    limit being 242 Hz); yields the rig TOML it writes."""
    twin = tmp_path / "twin.toml"
    twin.write_text("segments = 2\n\n[skin_board]\nrate_hz = 200\n")
    with emulated_rig(tmp_path, "--config", twin, "--duration", "300") as rig:
        yield rig


def test_two_segment_rig_doctor_record_and_dataset(
    two_segment_emulator: Path, tmp_path: Path
) -> None:
    rig = two_segment_emulator
    written = load_rig_config(rig)
    assert [s.compartments for s in written.segments] == [("A1", "B1"), ("A2", "B2")]
    assert [s.skins for s in written.segments] == [("A1", "B1"), ("A2", "B2")]

    res = skinlearn("doctor", "--rig", rig)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "the rig is ready" in res.stdout
    for k in (1, 2):
        line = next(x for x in res.stdout.splitlines() if f"segment {k} compartments" in x)
        a, b = (float(line.split(f"{c}{k} ")[1].split("°")[0]) for c in "AB")
        assert a > 5 and b < -5, line  # A bends its segment positive, B negative
        assert f"segment {k} skins" in res.stdout and f"segment {k} tracking" in res.stdout

    out = tmp_path / "two.mcap"
    res = skinlearn(
        "record", "--rig", rig, "--out", out, "--no-warmup", "--duration", "8", "--rate", "60"
    )
    assert res.returncode == 0, res.stdout + res.stderr
    data = tmp_path / "ds"
    res = skinlearn("dataset", "build", out, "--out", data, "--split", "70/15/15")
    assert res.returncode == 0, res.stdout + res.stderr
    table, _ = read_dataset(data)
    valid = table["valid"].to_numpy(dtype=bool)
    assert len(table) > 300 and valid.sum() > 240  # 8 s at 60 Hz (a loaded machine loses some)
    for k in (1, 2):
        q = table[f"curvature_rad{k}"].to_numpy(dtype=float)[valid]
        assert np.isfinite(q).all() and np.abs(q).max() < math.radians(120), k
        assert np.ptp(q) > math.radians(10), k  # the segment moved under its own pattern
    assert {f"skin_{c}" for c in ("a1", "b1", "a2", "b2")} <= set(table.columns)
    assert {f"pwm_{c}" for c in ("a1", "b1", "a2", "b2")} <= set(table.columns)


def test_cli_refuses_a_compartment_named_twice(tmp_path: Path) -> None:
    path = tmp_path / "twice.toml"
    path.write_text(TWO.replace('["A2", "B2"]', '["A2", "A1"]', 1))
    for command in (("doctor",), ("record", "--duration", "1")):
        line = error_line(skinlearn(*command, "--rig", path, cwd=tmp_path))
        assert str(path) in line and "segments[2].compartments" in line, line


def test_doctor_names_a_valve_board_built_for_another_count() -> None:
    """A config of 4 compartments against a board of 2: the valve check fails naming the
    firmware option, and the robot is not moved (the segment checks need every check)."""
    from dataclasses import replace

    from skinlearn.rig.doctor import check_rig
    from skinlearn.rig.emulate import EmulatedRig, EmulatorConfig

    with EmulatedRig(EmulatorConfig(command_port=0, multicast=False)) as em:
        cfg = em.rig_config()
        cfg = replace(cfg, valves=replace(cfg.valves, compartments=("A1", "B1", "A2", "B2")))
        checks = {c.name: c for c in check_rig(cfg, listen_s=0.3)}
    valve = checks["valve board"]
    assert valve.status == "fail" and "2 compartments" in valve.detail
    assert "VALVE_COUNT=4" in valve.fix
    assert "compartments" not in checks and "skins" not in checks

"""Rig configuration: which rig, and for real hardware its ports, rates and mocap stream.

A rig TOML is human-written; every key has a default, so a file names only what differs.
docs/rig.md is the reference (each key, its default and bounds, the ``[[segments]]`` tables of
a robot of n > 1 segments); ``skinlearn rig config`` prints a file with every key.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from skinlearn.config import bounded, check_ranges
from skinlearn.rig.natnet.client import NatNetClientConfig
from skinlearn.rig.natnet.packets import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
)
from skinlearn.rig.serial.protocol import MAX_CHANNELS, max_rate_hz
from skinlearn.sim.config import TwinConfig


@dataclass(frozen=True)
class SkinPortConfig:
    port: str = "/dev/ttyACM0"
    baud: int = 115200
    rate_hz: float = 250.0
    channels: tuple[str, ...] = ("A", "B")


@dataclass(frozen=True)
class ValvePortConfig:
    port: str = "/dev/ttyACM1"
    baud: int = 115200
    compartments: tuple[str, ...] = ("A", "B")


@dataclass(frozen=True)
class MocapLinkConfig:
    """NatNet stream settings. Group and ports default to Motive's (from the protocol module)."""

    server: str = "127.0.0.1"
    local: str = "0.0.0.0"
    multicast: bool = True
    multicast_group: str = DEFAULT_MULTICAST_GROUP
    command_port: int = bounded(DEFAULT_COMMAND_PORT, 1, 65535)
    data_port: int = bounded(DEFAULT_DATA_PORT, 1, 65535)
    base_body: str = "base"
    tip_body: str = "tip"
    normal_in_base: tuple[float, float, float] = (0.0, 1.0, 0.0)
    timeout_s: float = bounded(0.5, 0.0, 60.0, "s", open_lo=True)
    #: n > 1 segments: the rigid bodies on every ring, base to tip (n + 1 names; segment i
    #: bends between entries i and i + 1); empty: ``base_body`` and ``tip_body``, one segment
    ring_bodies: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_ranges(self)
        rings = self.ring_bodies
        if rings and (len(rings) < 2 or len(set(rings)) != len(rings) or not all(rings)):
            raise ValueError(
                f"mocap.ring_bodies must name 2 or more distinct bodies, got {list(rings)}"
            )

    @property
    def bodies(self) -> tuple[str, ...]:
        """The ring bodies base → tip (``base_body``, ``tip_body`` for one segment)."""
        return self.ring_bodies or (self.base_body, self.tip_body)

    def client(self, silence_timeout_s: float | None = None) -> NatNetClientConfig:
        """The NatNet client settings of this stream (silent for ``timeout_s`` unless told)."""
        return NatNetClientConfig(
            server_address=self.server,
            local_address=None if self.local == "0.0.0.0" else self.local,
            multicast=self.multicast,
            multicast_group=self.multicast_group,
            command_port=self.command_port,
            data_port=self.data_port,
            silence_timeout_s=self.timeout_s if silence_timeout_s is None else silence_timeout_s,
        )


@dataclass(frozen=True)
class RigSegment:
    """What of the rig belongs to one segment of the robot (a ``[[segments]]`` table).

    Attributes:
        compartments: its two valve channels, by their ``[valves] compartments`` names: the
            one that bends it toward positive curvature first (its A, then its B).
        skins: the skin channels on it, by their ``[skin] channels`` names (any number).
        bodies: the rigid bodies on its base ring and its tip ring; segment i + 1 starts at
            segment i's tip body.
    """

    compartments: tuple[str, ...] = ()
    skins: tuple[str, ...] = ()
    bodies: tuple[str, ...] = ()


def _twice(names: Sequence[str]) -> str | None:
    """The first name that occurs twice in ``names``, or None."""
    return next((n for i, n in enumerate(names) if n in names[:i]), None)


def check_segments(
    segments: Sequence[RigSegment],
    compartments: Sequence[str],
    channels: Sequence[str],
    bodies: Sequence[str],
) -> None:
    """Raise ValueError naming the field (``segments[k]``, counted from 1 base to tip) unless
    ``segments`` share out the valve ``compartments`` and skin ``channels`` of the boards,
    each at most once, and name a chain of ring bodies equal to ``bodies`` (base → tip)."""
    boards = (  # a segment's field, the board it names channels of, their rig TOML key
        ("compartments", "valve", compartments, "valves.compartments", "the valve board has"),
        ("skins", "skin", channels, "skin.channels", "the skin board reads"),
    )
    owner: dict[tuple[str, str], int] = {}
    for k, seg in enumerate(segments, start=1):
        for key, kind, *_ in boards:
            names = getattr(seg, key)
            for name in names:
                other = owner.setdefault((key, name), k)
                if other != k or list(names).count(name) > 1:
                    whose = "this segment" if other == k else f"segments[{other}]"
                    raise ValueError(
                        f"segments[{k}].{key}: {name!r} is used twice (also by {whose}); each "
                        f"{kind} channel belongs to one segment"
                    )
    for key, _, board, table, has in boards:
        used = [c for s in segments for c in getattr(s, key)]
        if len(used) > len(board):
            raise ValueError(
                f"segments name {len(used)} {key} but {has} {len(board)} "
                f"({table} = [{', '.join(board)}])"
            )
    for k, seg in enumerate(segments, start=1):
        where = f"segments[{k}]"
        if len(seg.compartments) != 2:
            raise ValueError(
                f"{where}.compartments must name 2 valve channels (its A, then its B), got "
                f"{list(seg.compartments)}"
            )
        for key, _, board, table, _ in boards:
            for name in getattr(seg, key):
                if name not in board:
                    raise ValueError(
                        f"{where}.{key}: {name!r} is not in {table} = [{', '.join(board)}]"
                    )
        if not seg.bodies:
            raise ValueError(
                f"{where}.bodies is missing: name the rigid bodies on its base and tip rings "
                '(e.g. ["base", "ring1"])'
            )
        if len(seg.bodies) != 2 or not all(seg.bodies) or seg.bodies[0] == seg.bodies[1]:
            raise ValueError(
                f"{where}.bodies must name 2 distinct rigid bodies (its base ring, its tip "
                f"ring), got {list(seg.bodies)}"
            )
        if k > 1 and seg.bodies[0] != segments[k - 2].bodies[1]:
            raise ValueError(
                f"{where}.bodies starts at {seg.bodies[0]!r}, but segments[{k - 1}] ends at "
                f"{segments[k - 2].bodies[1]!r} (a segment starts on its predecessor's tip ring)"
            )
    chain = (segments[0].bodies[0], *(s.bodies[-1] for s in segments))  # ring bodies base → tip
    if len(set(chain)) != len(chain):
        raise ValueError(f"segments' bodies name the ring {_twice(chain)!r} twice")
    if tuple(bodies) != chain:
        raise ValueError(
            f"mocap's ring bodies [{', '.join(bodies)}] are not the segments' "
            f"[{', '.join(chain)}]: name them once, in [[segments]] bodies"
        )


@dataclass(frozen=True)
class RigConfig:
    """The whole rig. ``kind = "sim"`` uses ``twin`` (paced against the wall clock if
    ``realtime``); ``"hardware"`` the three links."""

    kind: Literal["sim", "hardware"] = "sim"
    max_duty: float = 1.0
    realtime: bool = False
    skin: SkinPortConfig = field(default_factory=SkinPortConfig)
    valves: ValvePortConfig = field(default_factory=ValvePortConfig)
    mocap: MocapLinkConfig = field(default_factory=MocapLinkConfig)
    #: each segment's compartments, skins and ring bodies, base to tip (``[[segments]]``);
    #: empty: derived from ``[valves]``, ``[skin]`` and ``[mocap]`` (:attr:`segment_map`)
    segments: tuple[RigSegment, ...] = ()
    twin: TwinConfig = field(default_factory=TwinConfig)

    def __post_init__(self) -> None:
        if not 0.0 < self.max_duty <= 1.0:
            raise ValueError(f"max_duty must be within (0, 1], got {self.max_duty}")
        for key, names in (
            ("valves.compartments", self.valves.compartments),
            ("skin.channels", self.skin.channels),
        ):
            if not 1 <= len(names) <= MAX_CHANNELS or not all(names):
                raise ValueError(
                    f"{key} must name 1 to {MAX_CHANNELS} channels (the line protocol's limit), "
                    f"got {len(names)}"
                )
            if (twice := _twice(names)) is not None:
                raise ValueError(f"{key} names {twice!r} twice (one name per board channel)")
        most_hz = max_rate_hz(len(self.skin.channels))
        if self.kind == "hardware" and round(self.skin.rate_hz) > most_hz:
            raise ValueError(
                f"skin.rate_hz = {self.skin.rate_hz:g}: {len(self.skin.channels)} skin channels "
                f"stream at most {most_hz} Hz at 115200 baud (docs/protocol.md, byte budget)"
            )
        if self.segments:
            check_segments(
                self.segments, self.valves.compartments, self.skin.channels, self.mocap.bodies
            )
            return
        n = len(self.mocap.bodies) - 1
        if self.kind == "hardware" and n > 1 and len(self.valves.compartments) != 2 * n:
            raise ValueError(
                f"mocap.ring_bodies names {n} segments, so valves.compartments needs {2 * n} "
                f"(A1, B1, …), got {len(self.valves.compartments)}"
            )

    @property
    def segment_map(self) -> tuple[RigSegment, ...]:
        """Every segment's compartments, skins and ring bodies, base to tip: the
        ``[[segments]]`` tables, else the ones the other tables imply (one segment with every
        compartment and skin; n > 1 with ``ring_bodies``: compartments two by two, and each
        skin named like a compartment on that compartment's segment)."""
        if self.segments:
            return self.segments
        bodies = self.mocap.bodies
        comps = self.valves.compartments
        if len(bodies) == 2:
            return (RigSegment(tuple(comps), tuple(self.skin.channels), tuple(bodies)),)
        out = []
        for i, pair in enumerate(itertools.pairwise(bodies)):
            mine = tuple(comps[2 * i : 2 * i + 2])
            skins = tuple(c for c in self.skin.channels if c in mine)
            out.append(RigSegment(mine, skins, pair))
        return tuple(out)

    @property
    def compartments(self) -> tuple[str, ...]:
        """The compartments in the rig's PWM order: each segment's A and B, base to tip (the
        valve board's own order, ``[valves] compartments``, without ``[[segments]]``)."""
        if self.segments:
            return tuple(c for s in self.segments for c in s.compartments)
        return tuple(self.valves.compartments)

    @property
    def valve_channels(self) -> tuple[int, ...]:
        """For each of :attr:`compartments`, its channel on the valve board."""
        return tuple(self.valves.compartments.index(c) for c in self.compartments)


def fill_from_segments(data: dict[str, Any], where: str) -> dict[str, Any]:
    """A rig TOML's tables with ``[[segments]]``: the board lists and ring bodies the file
    leaves out follow the segments (``[valves] compartments`` and ``[skin] channels`` their
    names in order, ``[mocap] ring_bodies`` their chain); ``[mocap] base_body`` / ``tip_body``
    named beside them must be the chain's ends. Raises ValueError naming ``where``."""
    segments = data.get("segments")
    if (
        not isinstance(segments, list)
        or not segments
        or not all(isinstance(s, dict) for s in segments)
    ):
        return data  # no segments, or malformed: the typed loader says why

    def names(key: str) -> list[Any]:
        values = [s.get(key, []) for s in segments]
        return [n for v in values for n in (v if isinstance(v, list) else [v])]

    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for table, key, value in (
        ("valves", "compartments", names("compartments")),
        ("skin", "channels", names("skins")),
    ):
        section = out.setdefault(table, {})
        if isinstance(section, dict) and key not in section and value:
            section[key] = list(dict.fromkeys(value))  # a name twice: check_segments says so
    mocap = out.setdefault("mocap", {})
    first, last = segments[0].get("bodies"), segments[-1].get("bodies")
    if isinstance(mocap, dict) and isinstance(first, list) and isinstance(last, list):
        if first and last:
            for key, end, want in (("base_body", "base", first[0]), ("tip_body", "tip", last[-1])):
                if key in mocap and mocap[key] != want:
                    raise ValueError(
                        f"{where}.mocap.{key}: {mocap[key]!r}, but the segments' {end} ring "
                        f"body is {want!r}: name the ring bodies once, in [[segments]] bodies"
                    )
        if "ring_bodies" not in mocap and all(
            isinstance(s.get("bodies"), list) and s["bodies"] for s in segments
        ):
            mocap["ring_bodies"] = [first[0], *(s["bodies"][-1] for s in segments)]
    return out

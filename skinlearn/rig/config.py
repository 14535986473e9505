"""Rig configuration: which rig, and for real hardware its ports, rates and mocap stream.

A rig TOML (human-written) looks like::

    kind = "hardware"         # or "sim" (the digital twin; then a [twin] table may follow)
    max_duty = 0.9            # PWM clamp on the host; the valve firmware clamps on its own too

    [skin]
    port = "/dev/ttyACM0"     # any pyserial URL: COM3, socket://host:port, loop://
    baud = 115200
    rate_hz = 250
    channels = ["A", "B"]     # the skin each ADC channel reads, in the board's order

    [valves]
    port = "/dev/ttyACM1"     # the same port as [skin] for a combined board
    baud = 115200

    [mocap]
    server = "192.168.1.10"   # the Motive PC
    local = "0.0.0.0"         # the local interface address to receive on
    multicast = true
    base_body = "base"        # Motive rigid-body names on the segment's end rings
    tip_body = "tip"
    normal_in_base = [0.0, 1.0, 0.0]  # bending-plane normal in the base body's frame
    # n > 1 segments: the bodies on every ring, base to tip (then [valves] has 2n
    # compartments A1, B1, A2, B2, …)
    # ring_bodies = ["base", "ring1", "tip"]

Every key has a default; a file names only what differs. ``skinlearn rig config`` prints one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from skinlearn.config import bounded, check_ranges
from skinlearn.rig.natnet.client import NatNetClientConfig
from skinlearn.rig.natnet.packets import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
)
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
class RigConfig:
    """The whole rig. ``kind = "sim"`` uses ``twin`` (paced against the wall clock if
    ``realtime``); ``"hardware"`` the three links."""

    kind: Literal["sim", "hardware"] = "sim"
    max_duty: float = 1.0
    realtime: bool = False
    skin: SkinPortConfig = field(default_factory=SkinPortConfig)
    valves: ValvePortConfig = field(default_factory=ValvePortConfig)
    mocap: MocapLinkConfig = field(default_factory=MocapLinkConfig)
    twin: TwinConfig = field(default_factory=TwinConfig)

    def __post_init__(self) -> None:
        if not 0.0 < self.max_duty <= 1.0:
            raise ValueError(f"max_duty must be within (0, 1], got {self.max_duty}")
        n = len(self.mocap.bodies) - 1
        if self.kind == "hardware" and n > 1 and len(self.valves.compartments) != 2 * n:
            raise ValueError(
                f"mocap.ring_bodies names {n} segments, so valves.compartments needs {2 * n} "
                f"(A1, B1, …), got {len(self.valves.compartments)}"
            )

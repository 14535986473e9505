"""OptiTrack Motive streaming (NatNet): the wire format, a client, a small server, pcap input.

- :mod:`~skinlearn.rig.natnet.packets`: pure functions bytes ↔ dataclasses, per NatNet version.
- :mod:`~skinlearn.rig.natnet.client`: :class:`NatNetClient`, frames as
  :class:`~skinlearn.frames.MocapFrame`.
- :mod:`~skinlearn.rig.natnet.server`: :class:`NatNetServer` (emulated rig, tests, replays).
- :mod:`~skinlearn.rig.natnet.pcap`: UDP datagrams out of pcap/pcapng captures.
"""

from skinlearn.rig.natnet.client import ClientStats, NatNetClient, NatNetClientConfig
from skinlearn.rig.natnet.packets import (
    FrameOfData,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    ServerInfo,
    decode_packet,
    encode_packet,
    to_mocap_frame,
)
from skinlearn.rig.natnet.server import NatNetServer, NatNetServerConfig

__all__ = [
    "ClientStats",
    "FrameOfData",
    "ModelDef",
    "NatNetClient",
    "NatNetClientConfig",
    "NatNetDecodeError",
    "NatNetServer",
    "NatNetServerConfig",
    "NatNetVersion",
    "ServerInfo",
    "decode_packet",
    "encode_packet",
    "to_mocap_frame",
]

"""Serial links to the skin board and the valve board (docs/protocol.md).

- :mod:`~skinlearn.rig.serial.protocol`: the line protocol, pure encode/decode.
- :mod:`~skinlearn.rig.serial.link`: :class:`SkinLink`, :class:`ValveLink` over pyserial.
- :mod:`~skinlearn.rig.serial.boards`: pure models of the two boards' firmware.
"""

from skinlearn.rig.serial.boards import CombinedBoardModel, SkinBoardModel, ValveBoardModel
from skinlearn.rig.serial.link import BoardPort, SkinLink, ValveLink
from skinlearn.rig.serial.protocol import LineDecoder, decode_line, encode

__all__ = [
    "BoardPort",
    "CombinedBoardModel",
    "LineDecoder",
    "SkinBoardModel",
    "SkinLink",
    "ValveBoardModel",
    "ValveLink",
    "decode_line",
    "encode",
]

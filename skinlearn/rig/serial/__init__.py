"""Serial links to the skin board and the valve board (docs/protocol.md): the line protocol
(:mod:`.protocol`), the links over pyserial (:mod:`.link`), the firmware's models (:mod:`.boards`).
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

"""The NatNet wire format (OptiTrack Motive streaming): bytes → dataclasses and back.

Every NatNet datagram is a 4-byte header — little-endian u16 message id, u16 payload byte count
(unsigned) — followed by the payload. Everything here is a pure function of bytes; sockets live
in :mod:`skinlearn.rig.natnet.client` and :mod:`skinlearn.rig.natnet.server`.

Layouts depend on the server's NatNet version, which the server announces in SERVERINFO and
which is a parameter of the version-dependent parsers (FRAMEOFDATA and MODELDEF):

========================  ====================================================================
NatNet                    FRAMEOFDATA differences
========================  ====================================================================
2.0 – 2.x                 each rigid body carries its own marker list (positions, then ids and
                          sizes) before its mean error; a "latency" float precedes the timecode;
                          the frame ends latency, timecode, subframe, end-of-data tag (no
                          timestamp, no frame params)
2.1                       skeletons section
2.3                       labeled markers section (id, position, size)
2.6                       frame timestamp (f32) after the timecode; rigid-body params (bit 0 =
                          tracking valid), labeled-marker params, frame params
2.7                       frame timestamp becomes f64
2.9 / 2.11                force plates / devices sections
3.0, 3.1                  no per-body markers, no latency float; labeled-marker residual;
                          mid-exposure, camera-data-received and transmit high-resolution ticks
4.0                       as 3.x (MODELDEF: rigid-body marker names)
4.1                       an i32 byte size after every section count; assets section between
                          skeletons and labeled markers; a precision (PTP) timestamp after the
                          ticks; every MODELDEF description is preceded by its byte size
========================  ====================================================================

The pre-3.0 "latency" float is not a delay: in real Motive 1.6–1.9 streams it carries the
frame's timestamp in seconds (the same value as the timestamp field), and what older servers put
there is not documented. It is decoded into :attr:`FrameOfData.latency` as it is and never used
as a latency (see :func:`to_mocap_frame`).

Versions newer than 4.1 are read with the 4.1 rules; MODELDEF descriptions there are read up to
their announced size, so a newer description with extra fields still yields its name and id.
Servers older than 2.0 are not supported.

Bad input — a truncated packet, a count that needs more bytes than remain, a section whose size
field disagrees with its contents, an unknown message id — raises :class:`NatNetDecodeError`
(:class:`UnknownMessageError` for the id), never ``IndexError``/``struct.error``.

Units: positions and marker sizes in metres (Motive's default streaming scale of 1),
orientations as unit quaternions (qx, qy, qz, qw), timestamps in seconds, high-resolution
timestamps in ticks of the server's clock (frequency in SERVERINFO, ticks per second).
"""

from __future__ import annotations

import math
import socket
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple, TypeAlias

from skinlearn.frames import Marker, MocapFrame, Quat, RigidBody, Vec3

__all__ = [
    "DEFAULT_COMMAND_PORT",
    "DEFAULT_DATA_PORT",
    "DEFAULT_MULTICAST_GROUP",
    "AssetData",
    "AssetDescription",
    "CameraDescription",
    "ChannelData",
    "Connect",
    "Description",
    "DescriptionType",
    "DeviceDescription",
    "EchoRequest",
    "EchoResponse",
    "Empty",
    "ForcePlateDescription",
    "FrameOfData",
    "LabeledMarker",
    "MarkerDescription",
    "MarkerSetData",
    "MarkerSetDescription",
    "Message",
    "MessageId",
    "MessageString",
    "ModelDef",
    "NatNetDecodeError",
    "NatNetVersion",
    "Request",
    "Response",
    "RigidBodyData",
    "RigidBodyDescription",
    "RigidBodyMarker",
    "RigidBodyMarkerDescription",
    "ServerInfo",
    "SkeletonData",
    "SkeletonDescription",
    "UnknownDescription",
    "UnknownMessageError",
    "build_connect",
    "build_echo_request",
    "build_echo_response",
    "build_empty",
    "build_frame",
    "build_message_string",
    "build_modeldef",
    "build_packet",
    "build_request",
    "build_response",
    "build_server_info",
    "decode_packet",
    "encode_packet",
    "parse_connect",
    "parse_echo_request",
    "parse_echo_response",
    "parse_frame",
    "parse_modeldef",
    "parse_request",
    "parse_server_info",
    "split_packet",
    "to_mocap_frame",
]

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
NAME_FIELD_BYTES = 256  # fixed-size application-name field of CONNECT and SERVERINFO
MAX_PAYLOAD_BYTES = 65507 - 4  # the largest UDP/IPv4 payload, minus the NatNet header


class NatNetDecodeError(ValueError):
    """A NatNet packet could not be decoded (truncated, inconsistent, or of an unknown kind)."""


class UnknownMessageError(NatNetDecodeError):
    """The header carries a message id this module does not know."""

    def __init__(self, message_id: int) -> None:
        super().__init__(f"unknown NatNet message id {message_id}")
        self.message_id = message_id


class MessageId(IntEnum):
    """NatNet message ids (the u16 at the start of every packet)."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    DISCONNECTBYTIMEOUT = 11
    ECHOREQUEST = 12
    ECHORESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


_KNOWN_IDS = frozenset(int(m) for m in MessageId)


class NatNetVersion(NamedTuple):
    """A four-part version (major.minor.build.revision); compares as a tuple."""

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str) -> NatNetVersion:
        """Parse "3", "4.1" or "4.1.0.0"."""
        parts = [int(p) for p in text.strip().split(".")]
        if not 1 <= len(parts) <= 4 or any(not 0 <= p <= 255 for p in parts):
            raise ValueError(f"not a NatNet version: {text!r}")
        return cls(*parts)

    def __str__(self) -> str:
        return ".".join(str(p) for p in self)


_V0 = NatNetVersion(0)
_V2_0 = NatNetVersion(2, 0)
_V2_1 = NatNetVersion(2, 1)
_V2_3 = NatNetVersion(2, 3)
_V2_6 = NatNetVersion(2, 6)
_V2_7 = NatNetVersion(2, 7)
_V2_9 = NatNetVersion(2, 9)
_V2_11 = NatNetVersion(2, 11)
_V3_0 = NatNetVersion(3, 0)
_V4_0 = NatNetVersion(4, 0)
_V4_1 = NatNetVersion(4, 1)
_V4_2 = NatNetVersion(4, 2)

# --- precompiled layouts -----------------------------------------------------------------------
_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_U64 = struct.Struct("<Q")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_VERSIONS = struct.Struct("<4B4B")
_RB_POSE = struct.Struct("<i7f")  # id, x y z, qx qy qz qw
_RB_V3 = struct.Struct("<i7ffH")  # ... + mean error, params  (38 bytes)
_F_H = struct.Struct("<fH")  # (mean error | size), params
_II = struct.Struct("<ii")
_FF = struct.Struct("<ff")
_LM_V3 = struct.Struct("<i3ffHf")  # id, xyz, size, params, residual (26 bytes)
_LM_V26 = struct.Struct("<i3ffH")
_LM_V23 = struct.Struct("<i3ff")
_SERVERINFO_V3 = struct.Struct("<QHB4s")  # clock Hz, data port, multicast flag, group address
_TIMECODE = struct.Struct("<II")
_TICKS = struct.Struct("<QQQ")
_ECHO_RESPONSE = struct.Struct("<QQ")
_FP_CAL = struct.Struct("<144f")
_FP_CORNERS = struct.Struct("<12f")

TRACKING_VALID = 0x01  # rigid-body params bit 0

# labeled-marker params bits
MARKER_OCCLUDED = 0x01
MARKER_PC_SOLVED = 0x02
MARKER_MODEL_SOLVED = 0x04
MARKER_HAS_MODEL = 0x08
MARKER_UNLABELED = 0x10
MARKER_ACTIVE = 0x20

# frame params bits
FRAME_RECORDING = 0x01
FRAME_MODELS_CHANGED = 0x02


# --- records -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Connect:
    """CONNECT (or, with ``discovery``, DISCOVERY): the client introduces itself.

    Attributes:
        app_name: the client's name (at most 255 UTF-8 bytes on the wire).
        app_version / natnet_version: the client's application and NatNet versions.
        subscribed_only / requested_version: NatNet 4 connection options (a client asking for
            a particular bitstream version); None when the packet does not carry them.
        discovery: True for a DISCOVERY broadcast, False for a CONNECT.
    """

    app_name: str = ""
    app_version: NatNetVersion = _V0
    natnet_version: NatNetVersion = _V0
    subscribed_only: bool | None = None
    requested_version: NatNetVersion | None = None
    discovery: bool = False


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """SERVERINFO: the server's answer to CONNECT/DISCOVERY.

    Attributes:
        app_name / app_version: the server application (e.g. "Motive" 2.1.0.0).
        natnet_version: the bitstream version of everything the server sends.
        clock_hz: frequency of the high-resolution clock, ticks per second (NatNet 3.0+).
        data_port: the UDP port frames are streamed to (3.0+).
        multicast: True if the server streams to a multicast group (3.0+).
        multicast_group: that group's IPv4 address (3.0+).
    The 3.0+ fields are None when the packet is a 2.x one without them.
    """

    app_name: str
    app_version: NatNetVersion
    natnet_version: NatNetVersion
    clock_hz: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None


@dataclass(frozen=True, slots=True)
class Request:
    """REQUEST: a text command such as "FrameRate" (NUL-terminated on the wire)."""

    command: str


@dataclass(frozen=True, slots=True)
class Response:
    """RESPONSE: a command's reply, whose meaning depends on the command.

    "FrameRate" answers a float32 (frames per second); most commands a 4-byte i32 result code
    (0 = success); some a NUL-terminated string.
    """

    payload: bytes

    @classmethod
    def of_float(cls, value: float) -> Response:
        return cls(_F32.pack(value))

    @classmethod
    def of_int(cls, value: int) -> Response:
        return cls(_I32.pack(value))

    @classmethod
    def of_text(cls, text: str) -> Response:
        return cls(text.encode("utf-8") + b"\x00")

    def as_float(self) -> float:
        """The payload as a float32 (e.g. the frame rate in Hz)."""
        if len(self.payload) != 4:
            raise NatNetDecodeError(f"a float response has 4 bytes, got {len(self.payload)}")
        return float(_F32.unpack(self.payload)[0])

    def as_int(self) -> int:
        """The payload as an i32 result code."""
        if len(self.payload) != 4:
            raise NatNetDecodeError(f"an int response has 4 bytes, got {len(self.payload)}")
        return int(_I32.unpack(self.payload)[0])

    def as_text(self) -> str:
        """The payload as a string, up to its first NUL."""
        return self.payload.split(b"\x00", 1)[0].decode("utf-8", "replace")


@dataclass(frozen=True, slots=True)
class MessageString:
    """MESSAGESTRING: free text from the server."""

    text: str


@dataclass(frozen=True, slots=True)
class EchoRequest:
    """ECHOREQUEST: 8 bytes the client chose (usually its own clock), echoed back."""

    client_time: int


@dataclass(frozen=True, slots=True)
class EchoResponse:
    """ECHORESPONSE: the request's 8 bytes, then the server's high-resolution clock in ticks."""

    client_time: int
    server_ticks: int


@dataclass(frozen=True, slots=True)
class Empty:
    """A message whose payload carries nothing we use: REQUEST_MODELDEF, REQUEST_FRAMEOFDATA,
    DISCONNECT, KEEPALIVE, DISCONNECTBYTIMEOUT, UNRECOGNIZED_REQUEST."""

    message_id: MessageId


# --- MODELDEF ----------------------------------------------------------------------------------


class DescriptionType(IntEnum):
    """The type tag in front of each MODELDEF description."""

    MARKER_SET = 0
    RIGID_BODY = 1
    SKELETON = 2
    FORCE_PLATE = 3
    DEVICE = 4
    CAMERA = 5
    ASSET = 6


@dataclass(frozen=True, slots=True)
class MarkerSetDescription:
    """A marker set: its name and the names of its markers, in frame order."""

    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class RigidBodyMarkerDescription:
    """A marker of a rigid-body definition (NatNet 3.0+).

    ``offset_m`` is its position in the body's frame (metres); ``active_label`` the active
    marker id it requires (0 for passive markers); ``name`` is sent from NatNet 4.0.
    """

    offset_m: Vec3
    active_label: int = 0
    name: str = ""


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """A rigid body as defined in Motive: name ↔ streaming id, parent, offset to the parent."""

    name: str
    id: int
    parent_id: int = -1
    offset_m: Vec3 = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarkerDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class SkeletonDescription:
    """A skeleton: its bones as rigid-body descriptions (ids local to the skeleton)."""

    name: str
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class ForcePlateDescription:
    """A force plate. Dimensions, origin and corners in Motive's own units (the stream does
    not state them); ``calibration`` is the 12×12 matrix, row by row."""

    id: int
    serial: str
    width: float
    length: float
    origin: Vec3
    calibration: tuple[float, ...]
    corners: tuple[Vec3, Vec3, Vec3, Vec3]
    plate_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DeviceDescription:
    """An analog device (e.g. an NI-DAQ) and its channel names."""

    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class CameraDescription:
    """A camera's pose in the world frame (position in metres, quaternion qx qy qz qw)."""

    name: str
    position_m: Vec3
    orientation: Quat


@dataclass(frozen=True, slots=True)
class MarkerDescription:
    """A marker of an asset (NatNet 4.1): name, id, initial position (m), size (m), params."""

    name: str
    id: int
    position_m: Vec3
    size_m: float
    params: int = 0


@dataclass(frozen=True, slots=True)
class AssetDescription:
    """An asset (NatNet 4.1, e.g. a trained markerset): its rigid bodies and markers."""

    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    markers: tuple[MarkerDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class UnknownDescription:
    """A description of a type this module does not know, skipped by its size (NatNet 4.1+)."""

    type: int
    data: bytes


Description: TypeAlias = (
    MarkerSetDescription
    | RigidBodyDescription
    | SkeletonDescription
    | ForcePlateDescription
    | DeviceDescription
    | CameraDescription
    | AssetDescription
    | UnknownDescription
)


@dataclass(frozen=True, slots=True)
class ModelDef:
    """MODELDEF: the data descriptions, in the server's order."""

    descriptions: tuple[Description, ...] = ()

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """The top-level rigid-body descriptions (not skeleton bones or asset bodies)."""
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))

    def rigid_body_names(self) -> dict[int, str]:
        """Streaming id → name of every top-level rigid body."""
        return {d.id: d.name for d in self.rigid_bodies}


# --- FRAMEOFDATA -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MarkerSetData:
    """A marker set's marker positions (metres) in this frame, in the description's order."""

    name: str
    positions_m: tuple[Vec3, ...] = ()


@dataclass(frozen=True, slots=True)
class RigidBodyMarker:
    """A marker carried inside a rigid body (NatNet before 3.0 only)."""

    position_m: Vec3
    id: int = 0
    size_m: float = 0.0


@dataclass(frozen=True, slots=True)
class RigidBodyData:
    """A rigid body's pose in this frame.

    Attributes:
        id: the streaming id (MODELDEF maps it to a name).
        position_m: position in the world frame, metres.
        orientation: unit quaternion (qx, qy, qz, qw).
        mean_error_m: mean marker error, metres.
        params: bit 0 = tracking valid. A body out of view keeps its last pose with this bit
            clear. Servers before 2.6 send no params; their bodies are reported as valid.
        markers: the body's markers (NatNet before 3.0 only; empty from 3.0).
    """

    id: int
    position_m: Vec3
    orientation: Quat
    mean_error_m: float = 0.0
    params: int = TRACKING_VALID
    markers: tuple[RigidBodyMarker, ...] = ()

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & TRACKING_VALID)


@dataclass(frozen=True, slots=True)
class SkeletonData:
    """A skeleton's bones (rigid bodies with ids local to the skeleton)."""

    id: int
    rigid_bodies: tuple[RigidBodyData, ...] = ()


@dataclass(frozen=True, slots=True)
class LabeledMarker:
    """A labeled (or point-cloud-tracked) marker.

    Attributes:
        id: model id in the high 16 bits, marker id in the low 16 bits (for an unlabeled
            marker, its point-cloud id with model 0).
        position_m: position in the world frame, metres.
        size_m: marker diameter, metres.
        params: flags (0x01 occluded, 0x02 point-cloud solved, 0x04 model solved, 0x08 has
            model, 0x10 unlabeled, 0x20 active); 0 before NatNet 2.6.
        residual: the marker's residual as Motive reports it (metres); 0 before NatNet 3.0.
    """

    id: int
    position_m: Vec3
    size_m: float
    params: int = 0
    residual: float = 0.0

    @property
    def model_id(self) -> int:
        return (self.id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.id & 0xFFFF

    @property
    def occluded(self) -> bool:
        return bool(self.params & MARKER_OCCLUDED)

    @property
    def point_cloud_solved(self) -> bool:
        return bool(self.params & MARKER_PC_SOLVED)

    @property
    def model_solved(self) -> bool:
        return bool(self.params & MARKER_MODEL_SOLVED)

    @property
    def unlabeled(self) -> bool:
        return bool(self.params & MARKER_UNLABELED)


@dataclass(frozen=True, slots=True)
class AssetData:
    """An asset's rigid bodies and markers in this frame (NatNet 4.1)."""

    id: int
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    markers: tuple[LabeledMarker, ...] = ()


@dataclass(frozen=True, slots=True)
class ChannelData:
    """A force plate's or an analog device's samples: per channel, the samples of this
    mocap frame (in the device's units)."""

    id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """FRAMEOFDATA: one frame of motion capture as the server sent it.

    Attributes:
        frame_number: the server's frame counter (u32).
        marker_sets, other_markers, rigid_bodies, skeletons, assets, labeled_markers,
            force_plates, devices: the frame's sections (empty when absent in the version).
        latency: NatNet before 3.0 only (0.0 from 3.0): the float the SDK calls "software
            latency". It is not a delay: real Motive 1.6–1.9 streams put the frame's timestamp
            in seconds there (equal to ``timestamp_s``); older servers' use of it is not
            documented. Kept as sent, never read as a latency.
        timecode / timecode_subframe: SMPTE timecode (hh mm ss ff packed in bytes) and subframe.
        timestamp_s: the server's timestamp of the frame, seconds (f32 on the wire in 2.6, f64
            from 2.7); None for NatNet before 2.6, whose frames have no timestamp field.
        mid_exposure_ticks / camera_data_received_ticks / transmit_ticks: high-resolution
            clock at mid-exposure, at camera data arrival and at transmission (3.0+; 0 if not
            reported, e.g. mid-exposure on USB cameras).
        precision_timestamp_s / precision_timestamp_frac: PTP timestamp seconds and fraction
            (4.1+; 0 if not reported).
        params: bit 0 recording, bit 1 tracked models changed (2.6+).
    """

    frame_number: int
    marker_sets: tuple[MarkerSetData, ...] = ()
    other_markers: tuple[Vec3, ...] = ()
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    skeletons: tuple[SkeletonData, ...] = ()
    assets: tuple[AssetData, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[ChannelData, ...] = ()
    devices: tuple[ChannelData, ...] = ()
    latency: float = 0.0
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp_s: float | None = 0.0
    mid_exposure_ticks: int = 0
    camera_data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0

    @property
    def is_recording(self) -> bool:
        return bool(self.params & FRAME_RECORDING)

    @property
    def models_changed(self) -> bool:
        return bool(self.params & FRAME_MODELS_CHANGED)

    def latency_s(self, clock_hz: float | None) -> float:
        """System latency, (transmit − mid-exposure) / clock frequency, in seconds.

        NaN when the frame or the server does not report it (NatNet before 3.0, a zero
        mid-exposure tick, a transmit tick before mid-exposure, an unknown, zero or
        non-finite clock frequency), never infinite.
        """
        mid, tx = self.mid_exposure_ticks, self.transmit_ticks
        if clock_hz is None or not 0 < clock_hz < math.inf or mid == 0 or tx < mid:
            return math.nan
        latency = (tx - mid) / clock_hz
        return latency if math.isfinite(latency) else math.nan


Message: TypeAlias = (
    Connect
    | ServerInfo
    | Request
    | Response
    | ModelDef
    | FrameOfData
    | MessageString
    | EchoRequest
    | EchoResponse
    | Empty
)


# --- reading -----------------------------------------------------------------------------------


class _Reader:
    """A cursor over a payload; every read checks the bytes are there."""

    __slots__ = ("buf", "end", "mv", "pos")

    def __init__(self, buf: bytes, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.mv = memoryview(buf)
        self.pos = pos
        self.end = len(buf) if end is None else end

    def fail(self, what: str) -> NatNetDecodeError:
        return NatNetDecodeError(f"{what} (at byte {self.pos} of {self.end})")

    def need(self, n: int, what: str) -> None:
        if self.pos + n > self.end:
            raise self.fail(f"truncated {what}: needs {n} bytes, {self.end - self.pos} left")

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        pos = self.pos
        if pos + st.size > self.end:
            raise self.fail(f"truncated {what}: needs {st.size} bytes, {self.end - pos} left")
        self.pos = pos + st.size
        return st.unpack_from(self.buf, pos)

    def i32(self, what: str) -> int:
        return int(self.unpack(_I32, what)[0])

    def count(self, item_min_bytes: int, what: str) -> int:
        """An i32 count of items each at least ``item_min_bytes`` long, checked against what
        remains (so a corrupted count fails here instead of looping or allocating)."""
        n = self.i32(f"{what} count")
        if n < 0:
            raise self.fail(f"negative {what} count {n}")
        if n * item_min_bytes > self.end - self.pos:
            raise self.fail(
                f"{what} count {n} needs at least {n * item_min_bytes} bytes, "
                f"{self.end - self.pos} left"
            )
        return n

    def array(self, st: struct.Struct, n: int, what: str) -> list[tuple]:
        size = st.size * n
        pos = self.pos
        if pos + size > self.end:
            raise self.fail(f"truncated {what}: needs {size} bytes, {self.end - pos} left")
        self.pos = pos + size
        return list(st.iter_unpack(self.mv[pos : pos + size]))

    def cstr(self, what: str) -> str:
        i = self.buf.find(b"\x00", self.pos, self.end)
        if i < 0:
            raise self.fail(f"unterminated {what}")
        text = self.buf[self.pos : i].decode("utf-8", "replace")
        self.pos = i + 1
        return text

    def take(self, n: int, what: str) -> bytes:
        self.need(n, what)
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out


def split_packet(data: bytes | bytearray | memoryview) -> tuple[int, bytes]:
    """Split a datagram into (message id, payload).

    The payload is exactly the header's byte count; a datagram shorter than that is truncated
    (:class:`NatNetDecodeError`); bytes after it are ignored.
    """
    data = bytes(data)
    if len(data) < 4:
        raise NatNetDecodeError(f"a NatNet packet has a 4-byte header, got {len(data)} bytes")
    message_id, size = _HEADER.unpack_from(data)
    if len(data) - 4 < size:
        raise NatNetDecodeError(
            f"truncated packet (message id {message_id}): header announces {size} payload "
            f"bytes, datagram has {len(data) - 4}"
        )
    return message_id, data[4 : 4 + size]


def decode_packet(
    data: bytes | bytearray | memoryview, version: NatNetVersion | None = None
) -> Message:
    """Decode one datagram. ``version`` (from SERVERINFO) is needed for FRAMEOFDATA and MODELDEF.

    Raises :class:`UnknownMessageError` for an unknown id, :class:`NatNetDecodeError` for any
    other malformed packet.
    """
    message_id, payload = split_packet(data)
    if message_id not in _KNOWN_IDS:
        raise UnknownMessageError(message_id)
    mid = MessageId(message_id)
    if mid is MessageId.FRAMEOFDATA:
        return parse_frame(payload, _need_version(version, mid))
    if mid is MessageId.MODELDEF:
        return parse_modeldef(payload, _need_version(version, mid))
    if mid is MessageId.SERVERINFO:
        return parse_server_info(payload)
    if mid in (MessageId.CONNECT, MessageId.DISCOVERY):
        return parse_connect(payload, discovery=mid is MessageId.DISCOVERY)
    if mid is MessageId.REQUEST:
        return parse_request(payload)
    if mid is MessageId.RESPONSE:
        return Response(payload)
    if mid is MessageId.MESSAGESTRING:
        return MessageString(payload.split(b"\x00", 1)[0].decode("utf-8", "replace"))
    if mid is MessageId.ECHOREQUEST:
        return parse_echo_request(payload)
    if mid is MessageId.ECHORESPONSE:
        return parse_echo_response(payload)
    return Empty(mid)


def _need_version(version: NatNetVersion | None, mid: MessageId) -> NatNetVersion:
    if version is None:
        raise NatNetDecodeError(f"{mid.name} needs the server's NatNet version (from SERVERINFO)")
    return version


def _check_version(version: NatNetVersion) -> None:
    if version < _V2_0:
        raise NatNetDecodeError(f"NatNet {version} is not supported (2.0 or newer only)")


def _fixed_name(raw: bytes) -> str:
    return raw.split(b"\x00", 1)[0].decode("utf-8", "replace")


def parse_connect(payload: bytes, discovery: bool = False) -> Connect:
    """CONNECT/DISCOVERY payload: 256-byte name, app version, NatNet version, then optionally
    (NatNet 4) a subscribed-only flag and a requested bitstream version. Shorter payloads
    (old clients send "Ping" or nothing) give what they carry."""
    name = _fixed_name(payload[:NAME_FIELD_BYTES])
    if len(payload) < NAME_FIELD_BYTES + 8:
        return Connect(app_name=name, discovery=discovery)
    v = _VERSIONS.unpack_from(payload, NAME_FIELD_BYTES)
    subscribed: bool | None = None
    requested: NatNetVersion | None = None
    opt = NAME_FIELD_BYTES + 8
    if len(payload) >= opt + 5:
        subscribed = bool(payload[opt])
        requested = NatNetVersion(*payload[opt + 1 : opt + 5])
    return Connect(
        app_name=name,
        app_version=NatNetVersion(*v[:4]),
        natnet_version=NatNetVersion(*v[4:]),
        subscribed_only=subscribed,
        requested_version=requested,
        discovery=discovery,
    )


def parse_server_info(payload: bytes) -> ServerInfo:
    """SERVERINFO payload: 256-byte name, app version, NatNet version, then (3.0+) clock
    frequency u64, data port u16, multicast flag u8, multicast address (4 bytes)."""
    if len(payload) < NAME_FIELD_BYTES + 8:
        raise NatNetDecodeError(
            f"truncated SERVERINFO: needs {NAME_FIELD_BYTES + 8} bytes, got {len(payload)}"
        )
    name = _fixed_name(payload[:NAME_FIELD_BYTES])
    v = _VERSIONS.unpack_from(payload, NAME_FIELD_BYTES)
    app_version, natnet_version = NatNetVersion(*v[:4]), NatNetVersion(*v[4:])
    extra = NAME_FIELD_BYTES + 8
    if len(payload) < extra + _SERVERINFO_V3.size:
        if natnet_version >= _V3_0 and len(payload) > extra:
            raise NatNetDecodeError(
                f"truncated SERVERINFO for NatNet {natnet_version}: {len(payload)} bytes"
            )
        return ServerInfo(name, app_version, natnet_version)
    clock_hz, port, flag, group = _SERVERINFO_V3.unpack_from(payload, extra)
    return ServerInfo(
        name,
        app_version,
        natnet_version,
        clock_hz=int(clock_hz),
        data_port=int(port),
        multicast=bool(flag),
        multicast_group=socket.inet_ntoa(group),
    )


def parse_request(payload: bytes) -> Request:
    """REQUEST payload: a command string up to its NUL."""
    return Request(payload.split(b"\x00", 1)[0].decode("utf-8", "replace"))


def parse_echo_request(payload: bytes) -> EchoRequest:
    if len(payload) < 8:
        raise NatNetDecodeError(f"ECHOREQUEST carries 8 bytes, got {len(payload)}")
    return EchoRequest(int(_U64.unpack_from(payload)[0]))


def parse_echo_response(payload: bytes) -> EchoResponse:
    if len(payload) < 16:
        raise NatNetDecodeError(f"ECHORESPONSE carries 16 bytes, got {len(payload)}")
    client, server = _ECHO_RESPONSE.unpack_from(payload)
    return EchoResponse(int(client), int(server))


# --- FRAMEOFDATA parsing -----------------------------------------------------------------------


def parse_frame(payload: bytes, version: NatNetVersion) -> FrameOfData:
    """Decode a FRAMEOFDATA payload laid out for NatNet ``version``."""
    _check_version(version)
    r = _Reader(bytes(payload))
    sized = version >= _V4_1
    frame_number = int(r.unpack(_U32, "frame number")[0])

    # marker sets: name, count, xyz each
    n, end = _section(r, 5, "marker set", sized)
    marker_sets = []
    for _ in range(n):
        name = r.cstr("marker set name")
        m = r.count(12, "marker set marker")
        marker_sets.append(MarkerSetData(name, tuple(r.array(_VEC3, m, "marker positions"))))
    _section_end(r, end, "marker set")

    # legacy "other" (unlabeled) markers
    n, end = _section(r, 12, "other marker", sized)
    other = tuple(r.array(_VEC3, n, "other markers"))
    _section_end(r, end, "other marker")

    n, end = _section(r, _rb_min_bytes(version), "rigid body", sized)
    bodies = _rigid_bodies(r, n, version)
    _section_end(r, end, "rigid body")

    skeletons: list[SkeletonData] = []
    if version >= _V2_1:
        n, end = _section(r, 8, "skeleton", sized)
        for _ in range(n):
            sk_id = r.i32("skeleton id")
            nb = r.count(_rb_min_bytes(version), "skeleton bone")
            skeletons.append(SkeletonData(sk_id, _rigid_bodies(r, nb, version)))
        _section_end(r, end, "skeleton")

    assets: list[AssetData] = []
    if version >= _V4_1:
        n, end = _section(r, 8, "asset", sized)
        for _ in range(n):
            a_id = r.i32("asset id")
            nb = r.count(_RB_V3.size, "asset rigid body")
            a_bodies = tuple(
                RigidBodyData(i, (x, y, z), (qx, qy, qz, qw), err, params)
                for i, x, y, z, qx, qy, qz, qw, err, params in r.array(_RB_V3, nb, "asset body")
            )
            nm = r.count(_LM_V3.size, "asset marker")
            a_markers = tuple(
                LabeledMarker(i, (x, y, z), size, params, res)
                for i, x, y, z, size, params, res in r.array(_LM_V3, nm, "asset markers")
            )
            assets.append(AssetData(a_id, a_bodies, a_markers))
        _section_end(r, end, "asset")

    labeled: tuple[LabeledMarker, ...] = ()
    if version >= _V2_3:
        st = _LM_V3 if version >= _V3_0 else _LM_V26 if version >= _V2_6 else _LM_V23
        n, end = _section(r, st.size, "labeled marker", sized)
        rows = r.array(st, n, "labeled markers")
        if st is _LM_V3:
            labeled = tuple(
                LabeledMarker(i, (x, y, z), size, params, res)
                for i, x, y, z, size, params, res in rows
            )
        elif st is _LM_V26:
            labeled = tuple(
                LabeledMarker(i, (x, y, z), size, params) for i, x, y, z, size, params in rows
            )
        else:
            labeled = tuple(LabeledMarker(i, (x, y, z), size) for i, x, y, z, size in rows)
        _section_end(r, end, "labeled marker")

    force_plates: tuple[ChannelData, ...] = ()
    if version >= _V2_9:
        force_plates = _channel_section(r, "force plate", sized)
    devices: tuple[ChannelData, ...] = ()
    if version >= _V2_11:
        devices = _channel_section(r, "device", sized)

    latency = 0.0
    if version < _V3_0:
        latency = float(r.unpack(_F32, "latency")[0])
    timecode, subframe = r.unpack(_TIMECODE, "timecode")
    timestamp: float | None = None  # no timestamp field before 2.6
    if version >= _V2_6:
        timestamp = float(r.unpack(_timestamp_layout(version), "timestamp")[0])
    mid = rx = tx = 0
    if version >= _V3_0:
        mid, rx, tx = r.unpack(_TICKS, "high-resolution timestamps")
    ptp_s = ptp_frac = 0
    if version >= _V4_1:
        ptp_s, ptp_frac = r.unpack(_TIMECODE, "precision timestamp")
    params = 0
    if version >= _V2_6:
        params = int(r.unpack(_U16, "frame params")[0])
    r.need(4, "end-of-data tag")
    r.pos += 4
    if r.pos != r.end:
        raise r.fail(
            f"{r.end - r.pos} bytes after the end-of-data tag: not a NatNet {version} frame"
        )
    return FrameOfData(
        frame_number=frame_number,
        marker_sets=tuple(marker_sets),
        other_markers=other,
        rigid_bodies=bodies,
        skeletons=tuple(skeletons),
        assets=tuple(assets),
        labeled_markers=labeled,
        force_plates=force_plates,
        devices=devices,
        latency=latency,
        timecode=int(timecode),
        timecode_subframe=int(subframe),
        timestamp_s=timestamp,
        mid_exposure_ticks=int(mid),
        camera_data_received_ticks=int(rx),
        transmit_ticks=int(tx),
        precision_timestamp_s=int(ptp_s),
        precision_timestamp_frac=int(ptp_frac),
        params=params,
    )


def _timestamp_layout(version: NatNetVersion) -> struct.Struct:
    """The frame timestamp's layout (2.6+): f32 in 2.6, f64 from 2.7."""
    return _F64 if version >= _V2_7 else _F32


def _section(r: _Reader, item_min_bytes: int, what: str, sized: bool) -> tuple[int, int | None]:
    """A section's count and (NatNet 4.1+) the offset where its byte size says it ends."""
    if not sized:
        return r.count(item_min_bytes, what), None
    n = r.i32(f"{what} count")
    size = r.i32(f"{what} section size")
    if n < 0 or size < 0:
        raise r.fail(f"negative {what} count {n} or section size {size}")
    if size > r.end - r.pos:
        raise r.fail(f"{what} section size {size} exceeds the {r.end - r.pos} bytes left")
    if n * item_min_bytes > size:
        raise r.fail(f"{what} count {n} does not fit the section's {size} bytes")
    return n, r.pos + size


def _section_end(r: _Reader, end: int | None, what: str) -> None:
    if end is not None and r.pos != end:
        raise r.fail(f"{what} section size disagrees with its contents (ends at {end})")


def _rb_min_bytes(version: NatNetVersion) -> int:
    if version >= _V3_0:
        return _RB_V3.size
    # pose + marker count + mean error (+ params from 2.6)
    return _RB_POSE.size + 4 + 4 + (2 if version >= _V2_6 else 0)


def _rigid_bodies(r: _Reader, n: int, version: NatNetVersion) -> tuple[RigidBodyData, ...]:
    if version >= _V3_0:
        return tuple(
            RigidBodyData(i, (x, y, z), (qx, qy, qz, qw), err, params)
            for i, x, y, z, qx, qy, qz, qw, err, params in r.array(_RB_V3, n, "rigid bodies")
        )
    out = []
    for _ in range(n):
        i, x, y, z, qx, qy, qz, qw = r.unpack(_RB_POSE, "rigid body pose")
        m = r.count(20, "rigid body marker")  # xyz + id + size per marker
        positions = r.array(_VEC3, m, "rigid body marker positions")
        ids = r.array(_I32, m, "rigid body marker ids")
        sizes = r.array(_F32, m, "rigid body marker sizes")
        markers = tuple(
            RigidBodyMarker(p, mid[0], s[0])
            for p, mid, s in zip(positions, ids, sizes, strict=True)
        )
        if version >= _V2_6:
            err, params = r.unpack(_F_H, "rigid body error and params")
        else:
            err, params = r.unpack(_F32, "rigid body error")[0], TRACKING_VALID
        out.append(RigidBodyData(i, (x, y, z), (qx, qy, qz, qw), err, int(params), markers))
    return tuple(out)


def _channel_section(r: _Reader, what: str, sized: bool) -> tuple[ChannelData, ...]:
    n, end = _section(r, 8, what, sized)
    out = []
    for _ in range(n):
        dev_id = r.i32(f"{what} id")
        nch = r.count(4, f"{what} channel")
        channels = []
        for _ in range(nch):
            nf = r.count(4, f"{what} sample")
            channels.append(tuple(v[0] for v in r.array(_F32, nf, f"{what} samples")))
        out.append(ChannelData(dev_id, tuple(channels)))
    _section_end(r, end, what)
    return tuple(out)


# --- MODELDEF parsing --------------------------------------------------------------------------


def parse_modeldef(payload: bytes, version: NatNetVersion) -> ModelDef:
    """Decode a MODELDEF payload (the data descriptions) laid out for NatNet ``version``."""
    _check_version(version)
    r = _Reader(bytes(payload))
    sized = version >= _V4_1
    n = r.count(8 if sized else 5, "data description")
    out: list[Description] = []
    for _ in range(n):
        dtype = r.i32("description type")
        if sized:
            size = r.i32("description size")
            if size < 0 or size > r.end - r.pos:
                raise r.fail(f"description size {size} exceeds the {r.end - r.pos} bytes left")
            start, end = r.pos, r.pos + size
            if dtype not in _DESCRIPTION_TYPES:
                out.append(UnknownDescription(dtype, r.take(size, "description")))
                continue
            sub = _Reader(r.buf, start, end)
            out.append(_description(sub, dtype, version))
            if sub.pos != end and version <= _V4_1:
                raise sub.fail(f"description of type {dtype} is shorter than its size {size}")
            r.pos = end
        else:
            if dtype not in _DESCRIPTION_TYPES:
                raise r.fail(f"unknown data description type {dtype}")
            out.append(_description(r, dtype, version))
    if r.pos != r.end:
        raise r.fail(f"{r.end - r.pos} bytes after the last data description")
    return ModelDef(tuple(out))


_DESCRIPTION_TYPES = frozenset(int(t) for t in DescriptionType)


def _description(r: _Reader, dtype: int, version: NatNetVersion) -> Description:
    if dtype == DescriptionType.MARKER_SET:
        name = r.cstr("marker set name")
        m = r.count(1, "marker name")
        return MarkerSetDescription(name, tuple(r.cstr("marker name") for _ in range(m)))
    if dtype == DescriptionType.RIGID_BODY:
        return _rigid_body_description(r, version)
    if dtype == DescriptionType.SKELETON:
        name = r.cstr("skeleton name")
        sk_id = r.i32("skeleton id")
        nb = r.count(21, "skeleton bone")
        bones = tuple(_rigid_body_description(r, version) for _ in range(nb))
        return SkeletonDescription(name, sk_id, bones)
    if dtype == DescriptionType.FORCE_PLATE:
        fp_id = r.i32("force plate id")
        serial = r.cstr("force plate serial")
        width, length = r.unpack(_FF, "force plate size")
        origin = r.unpack(_VEC3, "force plate origin")
        cal = r.unpack(_FP_CAL, "force plate calibration")
        c = r.unpack(_FP_CORNERS, "force plate corners")
        plate_type, data_type = r.unpack(_II, "force plate types")
        nch = r.count(1, "force plate channel")
        names = tuple(r.cstr("channel name") for _ in range(nch))
        corners = (c[0:3], c[3:6], c[6:9], c[9:12])
        return ForcePlateDescription(
            fp_id, serial, width, length, origin, cal, corners, plate_type, data_type, names
        )
    if dtype == DescriptionType.DEVICE:
        dev_id = r.i32("device id")
        name = r.cstr("device name")
        serial = r.cstr("device serial")
        dev_type, data_type = r.unpack(_II, "device types")
        nch = r.count(1, "device channel")
        names = tuple(r.cstr("channel name") for _ in range(nch))
        return DeviceDescription(dev_id, name, serial, dev_type, data_type, names)
    if dtype == DescriptionType.CAMERA:
        name = r.cstr("camera name")
        pos = r.unpack(_VEC3, "camera position")
        quat = r.unpack(_QUAT, "camera orientation")
        return CameraDescription(name, pos, quat)
    # DescriptionType.ASSET
    name = r.cstr("asset name")
    asset_type, asset_id = r.unpack(_II, "asset type and id")
    nb = r.count(21, "asset rigid body")
    bodies = tuple(_rigid_body_description(r, version) for _ in range(nb))
    nm = r.count(23, "asset marker")
    markers = []
    for _ in range(nm):
        m_name = r.cstr("marker name")
        m_id = r.i32("marker id")
        m_pos = r.unpack(_VEC3, "marker position")
        m_size, m_params = r.unpack(_F_H, "marker size and params")
        markers.append(MarkerDescription(m_name, m_id, m_pos, m_size, m_params))
    return AssetDescription(name, asset_type, asset_id, bodies, tuple(markers))


def _rigid_body_description(r: _Reader, version: NatNetVersion) -> RigidBodyDescription:
    name = r.cstr("rigid body name")
    rb_id, parent = r.unpack(_II, "rigid body id and parent")
    offset = r.unpack(_VEC3, "rigid body offset")
    markers: tuple[RigidBodyMarkerDescription, ...] = ()
    if version >= _V3_0:
        m = r.count(16, "rigid body marker")
        positions = r.array(_VEC3, m, "rigid body marker offsets")
        labels = r.array(_I32, m, "rigid body marker labels")
        if version >= _V4_0:
            names = [r.cstr("rigid body marker name") for _ in range(m)]
        else:
            names = [""] * m
        markers = tuple(
            RigidBodyMarkerDescription(p, lab[0], nm)
            for p, lab, nm in zip(positions, labels, names, strict=True)
        )
    return RigidBodyDescription(name, rb_id, parent, offset, markers)


# --- building ----------------------------------------------------------------------------------


def build_packet(message_id: int, payload: bytes = b"") -> bytes:
    """Header + payload. Raises ValueError if the payload cannot fit one UDP datagram."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds one UDP datagram")
    return _HEADER.pack(message_id, len(payload)) + payload


def _name_field(name: str) -> bytes:
    raw = name.encode("utf-8")
    if len(raw) >= NAME_FIELD_BYTES or b"\x00" in raw:
        raise ValueError(f"name must be under {NAME_FIELD_BYTES} UTF-8 bytes without NUL")
    return raw.ljust(NAME_FIELD_BYTES, b"\x00")


def _cstr(text: str) -> bytes:
    raw = text.encode("utf-8")
    if b"\x00" in raw:
        raise ValueError(f"NatNet strings cannot contain NUL: {text!r}")
    return raw + b"\x00"


def _version_bytes(v: NatNetVersion) -> bytes:
    return bytes(NatNetVersion(*v))


def build_connect(msg: Connect) -> bytes:
    """CONNECT (or DISCOVERY) packet."""
    payload = (
        _name_field(msg.app_name)
        + _version_bytes(msg.app_version)
        + _version_bytes(msg.natnet_version)
    )
    if msg.requested_version is not None or msg.subscribed_only is not None:
        payload += bytes([bool(msg.subscribed_only)]) + _version_bytes(
            msg.requested_version or NatNetVersion(0)
        )
    mid = MessageId.DISCOVERY if msg.discovery else MessageId.CONNECT
    return build_packet(mid, payload)


def build_server_info(info: ServerInfo) -> bytes:
    """SERVERINFO packet; the 3.0+ fields are written when ``clock_hz`` is set."""
    payload = (
        _name_field(info.app_name)
        + _version_bytes(info.app_version)
        + _version_bytes(info.natnet_version)
    )
    if info.clock_hz is not None:
        payload += _SERVERINFO_V3.pack(
            info.clock_hz,
            DEFAULT_DATA_PORT if info.data_port is None else info.data_port,
            bool(info.multicast),
            socket.inet_aton(info.multicast_group or DEFAULT_MULTICAST_GROUP),
        )
    return build_packet(MessageId.SERVERINFO, payload)


def build_request(command: str) -> bytes:
    """REQUEST packet for a text command, e.g. "FrameRate"."""
    return build_packet(MessageId.REQUEST, _cstr(command))


def build_response(response: Response) -> bytes:
    return build_packet(MessageId.RESPONSE, response.payload)


def build_message_string(text: str) -> bytes:
    return build_packet(MessageId.MESSAGESTRING, _cstr(text))


def build_echo_request(client_time: int) -> bytes:
    return build_packet(MessageId.ECHOREQUEST, _U64.pack(client_time))


def build_echo_response(client_time: int, server_ticks: int) -> bytes:
    return build_packet(MessageId.ECHORESPONSE, _ECHO_RESPONSE.pack(client_time, server_ticks))


def build_empty(message_id: MessageId) -> bytes:
    """A payload-less packet: KEEPALIVE, REQUEST_MODELDEF, DISCONNECT, ..."""
    return build_packet(message_id)


def _sized(count: int, body: bytes, sized: bool) -> bytes:
    if sized:
        return _I32.pack(count) + _I32.pack(len(body)) + body
    return _I32.pack(count) + body


def _pack_rigid_body(b: RigidBodyData, version: NatNetVersion) -> bytes:
    pose = (b.id, *b.position_m, *b.orientation)
    if version >= _V3_0:
        return _RB_V3.pack(*pose, b.mean_error_m, b.params)
    parts = [_RB_POSE.pack(*pose), _I32.pack(len(b.markers))]
    parts += [_VEC3.pack(*m.position_m) for m in b.markers]
    parts += [_I32.pack(m.id) for m in b.markers]
    parts += [_F32.pack(m.size_m) for m in b.markers]
    if version >= _V2_6:
        parts.append(_F_H.pack(b.mean_error_m, b.params))
    else:
        parts.append(_F32.pack(b.mean_error_m))
    return b"".join(parts)


def _pack_channels(items: tuple[ChannelData, ...], sized: bool) -> bytes:
    parts = []
    for d in items:
        parts.append(_II.pack(d.id, len(d.channels)))
        for ch in d.channels:
            parts.append(_I32.pack(len(ch)) + struct.pack(f"<{len(ch)}f", *ch))
    return _sized(len(items), b"".join(parts), sized)


def build_frame(frame: FrameOfData, version: NatNetVersion) -> bytes:
    """FRAMEOFDATA packet laid out for NatNet ``version``.

    Sections and fields the version does not have are left out (e.g. the timestamp before 2.6,
    assets before 4.1, per-body markers from 3.0), so a round trip keeps exactly what the
    version can carry. Raises ValueError for a 2.6+ frame whose ``timestamp_s`` is None.
    """
    _check_version(version)
    sized = version >= _V4_1
    out = [_U32.pack(frame.frame_number)]
    ms = b"".join(
        _cstr(s.name)
        + _I32.pack(len(s.positions_m))
        + b"".join(_VEC3.pack(*p) for p in s.positions_m)
        for s in frame.marker_sets
    )
    out.append(_sized(len(frame.marker_sets), ms, sized))
    om = b"".join(_VEC3.pack(*p) for p in frame.other_markers)
    out.append(_sized(len(frame.other_markers), om, sized))
    rb = b"".join(_pack_rigid_body(b, version) for b in frame.rigid_bodies)
    out.append(_sized(len(frame.rigid_bodies), rb, sized))
    if version >= _V2_1:
        sk = b"".join(
            _II.pack(s.id, len(s.rigid_bodies))
            + b"".join(_pack_rigid_body(b, version) for b in s.rigid_bodies)
            for s in frame.skeletons
        )
        out.append(_sized(len(frame.skeletons), sk, sized))
    if version >= _V4_1:
        parts = []
        for a in frame.assets:
            parts.append(_II.pack(a.id, len(a.rigid_bodies)))
            parts += [
                _RB_V3.pack(b.id, *b.position_m, *b.orientation, b.mean_error_m, b.params)
                for b in a.rigid_bodies
            ]
            parts.append(_I32.pack(len(a.markers)))
            parts += [
                _LM_V3.pack(m.id, *m.position_m, m.size_m, m.params, m.residual) for m in a.markers
            ]
        out.append(_sized(len(frame.assets), b"".join(parts), sized))
    if version >= _V2_3:
        if version >= _V3_0:
            lm = b"".join(
                _LM_V3.pack(m.id, *m.position_m, m.size_m, m.params, m.residual)
                for m in frame.labeled_markers
            )
        elif version >= _V2_6:
            lm = b"".join(
                _LM_V26.pack(m.id, *m.position_m, m.size_m, m.params) for m in frame.labeled_markers
            )
        else:
            lm = b"".join(
                _LM_V23.pack(m.id, *m.position_m, m.size_m) for m in frame.labeled_markers
            )
        out.append(_sized(len(frame.labeled_markers), lm, sized))
    if version >= _V2_9:
        out.append(_pack_channels(frame.force_plates, sized))
    if version >= _V2_11:
        out.append(_pack_channels(frame.devices, sized))
    if version < _V3_0:
        out.append(_F32.pack(frame.latency))
    out.append(_TIMECODE.pack(frame.timecode, frame.timecode_subframe))
    if version >= _V2_6:
        if frame.timestamp_s is None:
            raise ValueError(f"a NatNet {version} frame carries a timestamp: timestamp_s is None")
        out.append(_timestamp_layout(version).pack(frame.timestamp_s))
    if version >= _V3_0:
        out.append(
            _TICKS.pack(
                frame.mid_exposure_ticks, frame.camera_data_received_ticks, frame.transmit_ticks
            )
        )
    if version >= _V4_1:
        out.append(_TIMECODE.pack(frame.precision_timestamp_s, frame.precision_timestamp_frac))
    if version >= _V2_6:
        out.append(_U16.pack(frame.params))
    out.append(_I32.pack(0))  # end-of-data tag
    return build_packet(MessageId.FRAMEOFDATA, b"".join(out))


def _pack_rb_description(d: RigidBodyDescription, version: NatNetVersion) -> bytes:
    out = [_cstr(d.name), _II.pack(d.id, d.parent_id), _VEC3.pack(*d.offset_m)]
    if version >= _V3_0:
        out.append(_I32.pack(len(d.markers)))
        out += [_VEC3.pack(*m.offset_m) for m in d.markers]
        out += [_I32.pack(m.active_label) for m in d.markers]
        if version >= _V4_0:
            out += [_cstr(m.name) for m in d.markers]
    return b"".join(out)


def _pack_description(d: Description, version: NatNetVersion) -> tuple[int, bytes]:
    if isinstance(d, MarkerSetDescription):
        body = _cstr(d.name) + _I32.pack(len(d.marker_names))
        return DescriptionType.MARKER_SET, body + b"".join(_cstr(n) for n in d.marker_names)
    if isinstance(d, RigidBodyDescription):
        return DescriptionType.RIGID_BODY, _pack_rb_description(d, version)
    if isinstance(d, SkeletonDescription):
        body = _cstr(d.name) + _II.pack(d.id, len(d.rigid_bodies))
        body += b"".join(_pack_rb_description(b, version) for b in d.rigid_bodies)
        return DescriptionType.SKELETON, body
    if isinstance(d, ForcePlateDescription):
        if len(d.calibration) != 144:
            raise ValueError("a force plate calibration matrix has 12×12 values")
        body = b"".join(
            [
                _I32.pack(d.id),
                _cstr(d.serial),
                _FF.pack(d.width, d.length),
                _VEC3.pack(*d.origin),
                _FP_CAL.pack(*d.calibration),
                _FP_CORNERS.pack(*(v for c in d.corners for v in c)),
                _II.pack(d.plate_type, d.channel_data_type),
                _I32.pack(len(d.channel_names)),
                *(_cstr(n) for n in d.channel_names),
            ]
        )
        return DescriptionType.FORCE_PLATE, body
    if isinstance(d, DeviceDescription):
        body = b"".join(
            [
                _I32.pack(d.id),
                _cstr(d.name),
                _cstr(d.serial),
                _II.pack(d.device_type, d.channel_data_type),
                _I32.pack(len(d.channel_names)),
                *(_cstr(n) for n in d.channel_names),
            ]
        )
        return DescriptionType.DEVICE, body
    if isinstance(d, CameraDescription):
        body = _cstr(d.name) + _VEC3.pack(*d.position_m) + _QUAT.pack(*d.orientation)
        return DescriptionType.CAMERA, body
    if isinstance(d, AssetDescription):
        body = _cstr(d.name) + _II.pack(d.asset_type, d.id) + _I32.pack(len(d.rigid_bodies))
        body += b"".join(_pack_rb_description(b, version) for b in d.rigid_bodies)
        body += _I32.pack(len(d.markers))
        body += b"".join(
            _cstr(m.name)
            + _I32.pack(m.id)
            + _VEC3.pack(*m.position_m)
            + _F_H.pack(m.size_m, m.params)
            for m in d.markers
        )
        return DescriptionType.ASSET, body
    return d.type, d.data


def build_modeldef(model: ModelDef, version: NatNetVersion) -> bytes:
    """MODELDEF packet laid out for NatNet ``version``.

    Unknown descriptions can only be written for 4.1+ (where a size lets readers skip them).
    """
    _check_version(version)
    sized = version >= _V4_1
    out = [_I32.pack(len(model.descriptions))]
    for d in model.descriptions:
        dtype, body = _pack_description(d, version)
        if isinstance(d, UnknownDescription) and not sized:
            raise ValueError(f"an unknown description cannot be written for NatNet {version}")
        out.append(_I32.pack(dtype))
        if sized:
            out.append(_I32.pack(len(body)))
        out.append(body)
    return build_packet(MessageId.MODELDEF, b"".join(out))


def encode_packet(msg: Message, version: NatNetVersion | None = None) -> bytes:
    """Encode any message; ``version`` is needed for FrameOfData and ModelDef."""
    if isinstance(msg, FrameOfData):
        return build_frame(msg, _need_version(version, MessageId.FRAMEOFDATA))
    if isinstance(msg, ModelDef):
        return build_modeldef(msg, _need_version(version, MessageId.MODELDEF))
    if isinstance(msg, Connect):
        return build_connect(msg)
    if isinstance(msg, ServerInfo):
        return build_server_info(msg)
    if isinstance(msg, Request):
        return build_request(msg.command)
    if isinstance(msg, Response):
        return build_response(msg)
    if isinstance(msg, MessageString):
        return build_message_string(msg.text)
    if isinstance(msg, EchoRequest):
        return build_echo_request(msg.client_time)
    if isinstance(msg, EchoResponse):
        return build_echo_response(msg.client_time, msg.server_ticks)
    return build_empty(msg.message_id)


# --- host-side records -------------------------------------------------------------------------


def to_mocap_frame(
    frame: FrameOfData,
    host_time_ns: int,
    names: Mapping[int, str] | None = None,
    clock_hz: float | None = None,
) -> MocapFrame:
    """Convert a decoded frame to the rig's :class:`~skinlearn.frames.MocapFrame`.

    Args:
        frame: the decoded FRAMEOFDATA.
        host_time_ns: when the host received the datagram (monotonic clock, ns).
        names: rigid-body id → name (from MODELDEF); unknown ids get "".
        clock_hz: the server's high-resolution clock frequency (SERVERINFO), ticks/s.

    What the record says, and where it comes from:

    - ``bodies``: the top-level rigid bodies. A body is ``valid`` when params bit 0 says it is
      tracked *and* its position, orientation and mean error are all finite: a NaN or an
      infinity anywhere in them makes the body untracked for this frame (its numbers are kept
      as sent, so nothing is hidden, but no consumer may use them).
    - ``markers``: the labeled markers. Skeleton bones and asset bodies are not carried over.
    - ``timestamp_s``: the frame's timestamp field (NatNet 2.6+); NaN when the frame has none
      (before 2.6) or sent a non-finite one.
    - ``latency_s``: Motive's system latency, (transmit − mid-exposure) / ``clock_hz`` seconds,
      from the high-resolution ticks (NatNet 3.0+); NaN when they or the clock are missing.
      The pre-3.0 "latency" float is never used: it is not a delay (Motive 1.6–1.9 put the
      frame timestamp in it), so a 2.x frame has NaN latency rather than a wrong one.
    """
    names = names or {}
    bodies = tuple(
        RigidBody(
            id=b.id,
            position_m=b.position_m,
            orientation=b.orientation,
            valid=b.tracking_valid and _all_finite(*b.position_m, *b.orientation, b.mean_error_m),
            mean_error_m=b.mean_error_m,
            name=names.get(b.id, ""),
        )
        for b in frame.rigid_bodies
    )
    markers = tuple(
        Marker(m.id, m.position_m, m.size_m, m.params, m.residual) for m in frame.labeled_markers
    )
    ts = frame.timestamp_s
    return MocapFrame(
        frame_number=frame.frame_number,
        timestamp_s=ts if ts is not None and math.isfinite(ts) else math.nan,
        latency_s=frame.latency_s(clock_hz),
        bodies=bodies,
        host_time_ns=host_time_ns,
        markers=markers,
    )


def _all_finite(*values: float) -> bool:
    return all(map(math.isfinite, values))

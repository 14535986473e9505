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

import dataclasses
import itertools
import math
import operator
import socket
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Any, NamedTuple, TypeAlias

from skinlearn.frames import Marker, MocapFrame, Quat, RigidBody, Vec3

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
_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")
_VERSIONS = struct.Struct("<4B4B")
_SERVERINFO_V3 = struct.Struct("<QHB4s")  # clock Hz, data port, multicast flag, group address

TRACKING_VALID = 0x01  # rigid-body params bit 0
FRAME_MODELS_CHANGED = 0x02  # frame params bit 1 (bit 0: recording)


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
        return float(self._four_bytes(_F32, "a float"))

    def as_int(self) -> int:
        """The payload as an i32 result code."""
        return int(self._four_bytes(_I32, "an int"))

    def as_text(self) -> str:
        """The payload as a string, up to its first NUL."""
        return _text(self.payload)

    def _four_bytes(self, st: struct.Struct, kind: str) -> Any:
        if len(self.payload) != 4:
            raise NatNetDecodeError(f"{kind} response has 4 bytes, got {len(self.payload)}")
        return st.unpack(self.payload)[0]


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


LabeledMarker = Marker
"""A labeled marker of a frame (:class:`skinlearn.frames.Marker`: the host keeps it as sent)."""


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
            latency", kept as sent; not a delay (see the module docstring).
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


# --- layouts -----------------------------------------------------------------------------------
#
# Each record's wire layout is written down once, as a table of fields, and the same table is
# read by the decoder and the encoder. A field names the record's attribute, how it is coded (a
# struct format, a NUL-terminated string, a counted list, a record), and the NatNet versions
# that carry it: ``since`` ≤ version < ``until``. A field the version does not carry keeps its
# dataclass default.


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

    def unpack(self, st: struct.Struct, what: str) -> tuple[Any, ...]:
        self.need(st.size, what)
        self.pos += st.size
        return st.unpack_from(self.buf, self.pos - st.size)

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

    def array(self, st: struct.Struct, n: int, what: str) -> list[tuple[Any, ...]]:
        self.need(st.size * n, what)
        self.pos += st.size * n
        return list(st.iter_unpack(self.mv[self.pos - st.size * n : self.pos]))

    def cstr(self, what: str) -> str:
        i = self.buf.find(b"\x00", self.pos, self.end)
        if i < 0:
            raise self.fail(f"unterminated {what}")
        text = self.buf[self.pos : i].decode("utf-8", "replace")
        self.pos = i + 1
        return text

    def take(self, n: int, what: str) -> bytes:
        self.need(n, what)
        self.pos += n
        return self.buf[self.pos - n : self.pos]


Version: TypeAlias = tuple[int, ...]
_Row: TypeAlias = Callable[[tuple[Any, ...]], Any]


class _Codec:
    """How a field is coded. ``min_bytes`` is the least an item takes (to check a count against
    the bytes left); ``row`` is (struct, item maker) for items of a fixed size, read in bulk."""

    min_size = 1

    def min_bytes(self, v: Version) -> int:
        return self.min_size

    def row(self, v: Version) -> tuple[struct.Struct, _Row] | None:
        return None

    def read(self, r: _Reader, v: Version, what: str) -> Any:
        raise NotImplementedError

    def write(self, x: Any, v: Version) -> bytes:
        raise NotImplementedError


class _Fixed(_Codec):
    """A struct: one value (``"<i"``), a flat tuple (``"<3f"``) or, with ``nest``, a tuple of
    ``nest``-tuples (``"<12f"``, nest 3: four corners)."""

    def __init__(self, fmt: str, nest: int = 0) -> None:
        self.st = struct.Struct(fmt)
        self.n = len(self.st.unpack(bytes(self.st.size)))
        self.nest = nest or (0 if self.n == 1 else 1)
        self.min_size = self.st.size
        self.get = self.getter(0)

    def getter(self, i: int) -> _Row:
        """This field's value out of a run of fields where it starts at item ``i``."""
        if self.nest == 0:
            return operator.itemgetter(i)
        if self.nest == 1:
            return operator.itemgetter(slice(i, i + self.n))
        return lambda vals: tuple(vals[j : j + self.nest] for j in range(i, i + self.n, self.nest))

    def row(self, v: Version) -> tuple[struct.Struct, _Row]:
        return self.st, self.get

    def read(self, r: _Reader, v: Version, what: str) -> Any:
        return self.get(r.unpack(self.st, what))

    def write(self, x: Any, v: Version) -> bytes:
        if self.nest == 0:
            return self.st.pack(x)
        return self.st.pack(*(x if self.nest == 1 else (c for t in x for c in t)))


class _CStr(_Codec):
    """A NUL-terminated UTF-8 string."""

    def read(self, r: _Reader, v: Version, what: str) -> str:
        return r.cstr(what)

    def write(self, x: str, v: Version) -> bytes:
        return _cstr(x)


def _items(r: _Reader, v: Version, codec: _Codec, n: int, what: str) -> tuple[Any, ...]:
    """``n`` items of ``codec``: in one ``iter_unpack`` where the item has a fixed size."""
    if n == 0:
        return ()
    row = codec.row(v)
    if row is None:
        return tuple(codec.read(r, v, what) for _ in range(n))
    st, make = row
    return tuple(map(make, r.array(st, n, what)))


class _List(_Codec):
    """An i32 count, then the items. A frame section (``section``) also has, from NatNet 4.1,
    an i32 byte size after the count, which must agree with what the items take."""

    def __init__(self, item: _Codec, what: str, section: bool = False) -> None:
        self.item, self.what, self.section = item, what, section

    def min_bytes(self, v: Version) -> int:
        return 8 if self.section and v >= (4, 1) else 4

    def read(self, r: _Reader, v: Version, what: str = "") -> tuple[Any, ...]:
        item_min = self.item.min_bytes(v)
        if not (self.section and v >= (4, 1)):
            return _items(r, v, self.item, r.count(item_min, self.what), self.what)
        n = r.i32(f"{self.what} count")
        size = r.i32(f"{self.what} section size")
        if n < 0 or size < 0:
            raise r.fail(f"negative {self.what} count {n} or section size {size}")
        if size > r.end - r.pos:
            raise r.fail(f"{self.what} section size {size} exceeds the {r.end - r.pos} bytes left")
        if n * item_min > size:
            raise r.fail(f"{self.what} count {n} does not fit the section's {size} bytes")
        end = r.pos + size
        out = _items(r, v, self.item, n, self.what)
        if r.pos != end:
            raise r.fail(f"{self.what} section size disagrees with its contents (ends at {end})")
        return out

    def write(self, items: Sequence[Any], v: Version) -> bytes:
        body = b"".join(self.item.write(x, v) for x in items)
        size = _I32.pack(len(body)) if self.section and v >= (4, 1) else b""
        return _I32.pack(len(items)) + size + body


class _F(NamedTuple):
    """A field of a record: its attribute, its coding, the versions that carry it."""

    name: str
    codec: _Codec
    since: Version = (0,)
    until: Version = (256,)


def _f(name: str, codec: str | _Codec, since: Version = (0,), until: Version = (256,)) -> _F:
    return _F(name, _Fixed(codec) if isinstance(codec, str) else codec, since, until)


def _active(fields: Sequence[_F], v: Version) -> list[_F]:
    return [f for f in fields if f.since <= v < f.until]


class _Columns(_Codec):
    """An i32 count, then one array per field (all the first fields, then all the second...),
    zipped into ``cls`` records: how NatNet lays out the markers of a rigid body."""

    min_size = 4

    def __init__(self, cls: type, what: str, *fields: _F) -> None:
        self.cls, self.what, self.fields = cls, what, fields

    def read(self, r: _Reader, v: Version, what: str = "") -> tuple[Any, ...]:
        fields = _active(self.fields, v)
        n = r.count(sum(f.codec.min_bytes(v) for f in fields), self.what)
        columns = [_items(r, v, f.codec, n, f"{self.what} {f.name}") for f in fields]
        names = [f.name for f in fields]
        return tuple(
            self.cls(**dict(zip(names, row, strict=True))) for row in zip(*columns, strict=True)
        )

    def write(self, items: Sequence[Any], v: Version) -> bytes:
        fields = _active(self.fields, v)
        columns = (f.codec.write(getattr(x, f.name), v) for f in fields for x in items)
        return _I32.pack(len(items)) + b"".join(columns)


class _Plan(NamedTuple):
    """A record compiled for one version: (name, codec, what) per field, and (struct, maker)
    when they all have a fixed size, so the record is one struct (a list, one iter_unpack)."""

    fields: list[tuple[str, _Codec, str]]
    row: tuple[struct.Struct, _Row] | None
    min_bytes: int


class _Record(_Codec):
    """Fields one after the other, into ``cls``."""

    def __init__(self, cls: type, what: str, *fields: _F) -> None:
        self.cls, self.what, self.fields = cls, what, fields
        self._plans: dict[Version, _Plan] = {}

    def plan(self, v: Version) -> _Plan:
        if v in self._plans:
            return self._plans[v]
        fields = _active(self.fields, v)
        row: tuple[struct.Struct, _Row] | None = None
        codecs = [f.codec for f in fields if isinstance(f.codec, _Fixed)]
        if len(codecs) == len(fields):  # built positionally: the fields lead the dataclass
            assert [f.name for f in fields] == [f.name for f in dataclasses.fields(self.cls)][
                : len(fields)
            ]
            starts = itertools.accumulate((c.n for c in codecs), initial=0)
            getters = [c.getter(i) for c, i in zip(codecs, starts, strict=False)]
            st = struct.Struct("<" + "".join(c.st.format.lstrip("<") for c in codecs))
            cls = self.cls
            row = (st, lambda vals: cls(*[g(vals) for g in getters]))
        steps = [(f.name, f.codec, f"{self.what} {f.name}") for f in fields]
        plan = self._plans[v] = _Plan(steps, row, sum(f.codec.min_bytes(v) for f in fields))
        return plan

    def min_bytes(self, v: Version) -> int:
        return self.plan(v).min_bytes

    def row(self, v: Version) -> tuple[struct.Struct, _Row] | None:
        return self.plan(v).row

    def read(self, r: _Reader, v: Version, what: str = "") -> Any:
        fields, row, _ = self.plan(v)
        if row is not None:
            return row[1](r.unpack(row[0], self.what))
        return self.cls(**{name: codec.read(r, v, what) for name, codec, what in fields})

    def write(self, x: Any, v: Version) -> bytes:
        out = []
        for f in _active(self.fields, v):
            value = getattr(x, f.name)
            try:
                out.append(f.codec.write(value, v))
            except struct.error as e:
                raise ValueError(
                    f"the {self.what}'s {f.name} cannot be written for NatNet "
                    f"{'.'.join(map(str, v))}: {e} (got {value!r:.80})"
                ) from None
        return b"".join(out)


_CSTR = _CStr()
_VEC3 = _Fixed("<3f")

_RIGID_BODY = _Record(
    RigidBodyData,
    "rigid body",
    _f("id", "<i"),
    _f("position_m", "<3f"),
    _f("orientation", "<4f"),
    _f(
        "markers",
        _Columns(
            RigidBodyMarker,
            "rigid body marker",
            _f("position_m", _VEC3),
            _f("id", "<i"),
            _f("size_m", "<f"),
        ),
        until=(3, 0),
    ),
    _f("mean_error_m", "<f"),
    _f("params", "<H", since=(2, 6)),  # before 2.6: none, the body counts as tracked
)
_LABELED_MARKER = _Record(
    LabeledMarker,
    "labeled marker",
    _f("id", "<i"),
    _f("position_m", "<3f"),
    _f("size_m", "<f"),
    _f("params", "<H", since=(2, 6)),
    _f("residual", "<f", since=(3, 0)),
)


def _channel_data(what: str) -> _List:
    """Force plates and devices: per device its id, then per channel the frame's samples."""
    channels = _List(_List(_Fixed("<f"), f"{what} sample"), f"{what} channel")
    return _List(_Record(ChannelData, what, _f("id", "<i"), _f("channels", channels)), what, True)


_MARKER_SET_DATA = _Record(
    MarkerSetData,
    "marker set",
    _f("name", _CSTR),
    _f("positions_m", _List(_VEC3, "marker set marker")),
)
_SKELETON = _Record(
    SkeletonData,
    "skeleton",
    _f("id", "<i"),
    _f("rigid_bodies", _List(_RIGID_BODY, "skeleton bone")),
)
_ASSET = _Record(
    AssetData,
    "asset",
    _f("id", "<i"),
    _f("rigid_bodies", _List(_RIGID_BODY, "asset rigid body")),
    _f("markers", _List(_LABELED_MARKER, "asset marker")),
)
_FRAME = _Record(
    FrameOfData,
    "frame",
    _f("frame_number", "<I"),
    _f("marker_sets", _List(_MARKER_SET_DATA, "marker set", section=True)),
    _f("other_markers", _List(_VEC3, "other marker", section=True)),
    _f("rigid_bodies", _List(_RIGID_BODY, "rigid body", section=True)),
    _f("skeletons", _List(_SKELETON, "skeleton", section=True), since=(2, 1)),
    _f("assets", _List(_ASSET, "asset", section=True), since=(4, 1)),
    _f("labeled_markers", _List(_LABELED_MARKER, "labeled marker", section=True), since=(2, 3)),
    _f("force_plates", _channel_data("force plate"), since=(2, 9)),
    _f("devices", _channel_data("device"), since=(2, 11)),
    _f("latency", "<f", until=(3, 0)),
    _f("timecode", "<I"),
    _f("timecode_subframe", "<I"),
    _f("timestamp_s", "<f", since=(2, 6), until=(2, 7)),
    _f("timestamp_s", "<d", since=(2, 7)),
    _f("mid_exposure_ticks", "<Q", since=(3, 0)),
    _f("camera_data_received_ticks", "<Q", since=(3, 0)),
    _f("transmit_ticks", "<Q", since=(3, 0)),
    _f("precision_timestamp_s", "<I", since=(4, 1)),
    _f("precision_timestamp_frac", "<I", since=(4, 1)),
    _f("params", "<H", since=(2, 6)),
)  # then an i32 end-of-data tag (0)

_RB_DESCRIPTION = _Record(
    RigidBodyDescription,
    "rigid body",
    _f("name", _CSTR),
    _f("id", "<i"),
    _f("parent_id", "<i"),
    _f("offset_m", "<3f"),
    _f(
        "markers",
        _Columns(
            RigidBodyMarkerDescription,
            "rigid body marker",
            _f("offset_m", _VEC3),
            _f("active_label", "<i"),
            _f("name", _CSTR, since=(4, 0)),
        ),
        since=(3, 0),
    ),
)
_DESCRIPTIONS: dict[int, _Record] = {
    DescriptionType.MARKER_SET: _Record(
        MarkerSetDescription,
        "marker set",
        _f("name", _CSTR),
        _f("marker_names", _List(_CSTR, "marker name")),
    ),
    DescriptionType.RIGID_BODY: _RB_DESCRIPTION,
    DescriptionType.SKELETON: _Record(
        SkeletonDescription,
        "skeleton",
        _f("name", _CSTR),
        _f("id", "<i"),
        _f("rigid_bodies", _List(_RB_DESCRIPTION, "skeleton bone")),
    ),
    DescriptionType.FORCE_PLATE: _Record(
        ForcePlateDescription,
        "force plate",
        _f("id", "<i"),
        _f("serial", _CSTR),
        _f("width", "<f"),
        _f("length", "<f"),
        _f("origin", "<3f"),
        _f("calibration", "<144f"),  # 12×12, row by row
        _f("corners", _Fixed("<12f", nest=3)),
        _f("plate_type", "<i"),
        _f("channel_data_type", "<i"),
        _f("channel_names", _List(_CSTR, "force plate channel")),
    ),
    DescriptionType.DEVICE: _Record(
        DeviceDescription,
        "device",
        _f("id", "<i"),
        _f("name", _CSTR),
        _f("serial", _CSTR),
        _f("device_type", "<i"),
        _f("channel_data_type", "<i"),
        _f("channel_names", _List(_CSTR, "device channel")),
    ),
    DescriptionType.CAMERA: _Record(
        CameraDescription,
        "camera",
        _f("name", _CSTR),
        _f("position_m", "<3f"),
        _f("orientation", "<4f"),
    ),
    DescriptionType.ASSET: _Record(
        AssetDescription,
        "asset",
        _f("name", _CSTR),
        _f("asset_type", "<i"),
        _f("id", "<i"),
        _f("rigid_bodies", _List(_RB_DESCRIPTION, "asset rigid body")),
        _f(
            "markers",
            _List(
                _Record(
                    MarkerDescription,
                    "asset marker",
                    _f("name", _CSTR),
                    _f("id", "<i"),
                    _f("position_m", "<3f"),
                    _f("size_m", "<f"),
                    _f("params", "<H"),
                ),
                "asset marker",
            ),
        ),
    ),
}
_DESCRIPTION_TYPES = {layout.cls: dtype for dtype, layout in _DESCRIPTIONS.items()}


# --- reading -----------------------------------------------------------------------------------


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
    parse = _PARSERS.get(mid)
    return Empty(mid) if parse is None else parse(payload)


def _need_version(version: NatNetVersion | None, mid: MessageId) -> NatNetVersion:
    if version is None:
        raise NatNetDecodeError(f"{mid.name} needs the server's NatNet version (from SERVERINFO)")
    return version


def _check_version(version: NatNetVersion) -> None:
    if version < (2, 0):
        raise NatNetDecodeError(f"NatNet {version} is not supported (2.0 or newer only)")


def _text(raw: bytes) -> str:
    """A string field up to its first NUL."""
    return raw.split(b"\x00", 1)[0].decode("utf-8", "replace")


def _hello(payload: bytes) -> tuple[str, NatNetVersion, NatNetVersion]:
    """The start of CONNECT and SERVERINFO: 256-byte name, app version, NatNet version."""
    v = _VERSIONS.unpack_from(payload, NAME_FIELD_BYTES)
    return _text(payload[:NAME_FIELD_BYTES]), NatNetVersion(*v[:4]), NatNetVersion(*v[4:])


def _parse_connect(payload: bytes, discovery: bool = False) -> Connect:
    """CONNECT/DISCOVERY payload: 256-byte name, app version, NatNet version, then optionally
    (NatNet 4) a subscribed-only flag and a requested bitstream version. Shorter payloads
    (old clients send "Ping" or nothing) give what they carry."""
    if len(payload) < NAME_FIELD_BYTES + 8:
        return Connect(app_name=_text(payload[:NAME_FIELD_BYTES]), discovery=discovery)
    opt = payload[NAME_FIELD_BYTES + 8 : NAME_FIELD_BYTES + 13]
    return Connect(
        *_hello(payload),
        subscribed_only=bool(opt[0]) if len(opt) == 5 else None,
        requested_version=NatNetVersion(*opt[1:]) if len(opt) == 5 else None,
        discovery=discovery,
    )


def _parse_server_info(payload: bytes) -> ServerInfo:
    """SERVERINFO payload: 256-byte name, app version, NatNet version, then (3.0+) clock
    frequency u64, data port u16, multicast flag u8, multicast address (4 bytes)."""
    extra = NAME_FIELD_BYTES + 8
    if len(payload) < extra:
        raise NatNetDecodeError(f"truncated SERVERINFO: needs {extra} bytes, got {len(payload)}")
    hello = _hello(payload)
    if len(payload) < extra + _SERVERINFO_V3.size:
        if hello[2] >= (3, 0) and len(payload) > extra:
            raise NatNetDecodeError(
                f"truncated SERVERINFO for NatNet {hello[2]}: {len(payload)} bytes"
            )
        return ServerInfo(*hello)
    clock_hz, port, flag, group = _SERVERINFO_V3.unpack_from(payload, extra)
    return ServerInfo(*hello, clock_hz, port, bool(flag), socket.inet_ntoa(group))


_ECHO_REQUEST = _Record(EchoRequest, "ECHOREQUEST", _f("client_time", "<Q"))
_ECHO_RESPONSE = _Record(
    EchoResponse, "ECHORESPONSE", _f("client_time", "<Q"), _f("server_ticks", "<Q")
)
_PARSERS: dict[MessageId, Callable[[bytes], Message]] = {
    MessageId.SERVERINFO: _parse_server_info,
    MessageId.CONNECT: _parse_connect,
    MessageId.DISCOVERY: lambda payload: _parse_connect(payload, discovery=True),
    MessageId.REQUEST: lambda payload: Request(_text(payload)),
    MessageId.RESPONSE: Response,
    MessageId.MESSAGESTRING: lambda payload: MessageString(_text(payload)),
    MessageId.ECHOREQUEST: lambda payload: _ECHO_REQUEST.read(_Reader(payload), _V0),
    MessageId.ECHORESPONSE: lambda payload: _ECHO_RESPONSE.read(_Reader(payload), _V0),
}


def parse_frame(payload: bytes, version: NatNetVersion) -> FrameOfData:
    """Decode a FRAMEOFDATA payload laid out for NatNet ``version``."""
    _check_version(version)
    r = _Reader(bytes(payload))
    frame: FrameOfData = _FRAME.read(r, version)
    r.take(4, "end-of-data tag")
    if r.pos != r.end:
        raise r.fail(
            f"{r.end - r.pos} bytes after the end-of-data tag: not a NatNet {version} frame"
        )
    if version < (2, 6):  # no timestamp field before 2.6
        frame = replace(frame, timestamp_s=None)
    return frame


def parse_modeldef(payload: bytes, version: NatNetVersion) -> ModelDef:
    """Decode a MODELDEF payload (the data descriptions) laid out for NatNet ``version``."""
    _check_version(version)
    r = _Reader(bytes(payload))
    sized = version >= (4, 1)
    n = r.count(8 if sized else 5, "data description")
    out: list[Description] = []
    for _ in range(n):
        dtype = r.i32("description type")
        layout = _DESCRIPTIONS.get(dtype)
        if not sized:
            if layout is None:
                raise r.fail(f"unknown data description type {dtype}")
            out.append(layout.read(r, version))
            continue
        size = r.i32("description size")
        if size < 0 or size > r.end - r.pos:
            raise r.fail(f"description size {size} exceeds the {r.end - r.pos} bytes left")
        if layout is None:
            out.append(UnknownDescription(dtype, r.take(size, "description")))
            continue
        sub = _Reader(r.buf, r.pos, r.pos + size)
        out.append(layout.read(sub, version))
        if sub.pos != sub.end and version <= (4, 1):
            raise sub.fail(f"description of type {dtype} is shorter than its size {size}")
        r.pos = sub.end
    if r.pos != r.end:
        raise r.fail(f"{r.end - r.pos} bytes after the last data description")
    return ModelDef(tuple(out))


# --- building ----------------------------------------------------------------------------------


def build_packet(message_id: int, payload: bytes = b"") -> bytes:
    """Header + payload. Raises ValueError if the payload cannot fit one UDP datagram."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds one UDP datagram")
    return _HEADER.pack(message_id, len(payload)) + payload


def _cstr(text: str) -> bytes:
    raw = text.encode("utf-8")
    if b"\x00" in raw:
        raise ValueError(f"NatNet strings cannot contain NUL: {text!r}")
    return raw + b"\x00"


def _hello_field(msg: Connect | ServerInfo) -> bytes:  # what _hello reads
    raw = msg.app_name.encode("utf-8")
    if len(raw) >= NAME_FIELD_BYTES or b"\x00" in raw:
        raise ValueError(f"name must be under {NAME_FIELD_BYTES} UTF-8 bytes without NUL")
    versions = NatNetVersion(*msg.app_version) + NatNetVersion(*msg.natnet_version)
    return raw.ljust(NAME_FIELD_BYTES, b"\x00") + bytes(versions)


def _connect_payload(msg: Connect) -> bytes:
    """CONNECT/DISCOVERY: the NatNet 4 options are written when either is set."""
    if msg.requested_version is None and msg.subscribed_only is None:
        return _hello_field(msg)
    requested = NatNetVersion(*(msg.requested_version or (0,)))
    return _hello_field(msg) + bytes([bool(msg.subscribed_only), *requested])


def _server_info_payload(info: ServerInfo) -> bytes:
    """SERVERINFO: the 3.0+ fields are written when ``clock_hz`` is set."""
    if info.clock_hz is None:
        return _hello_field(info)
    return _hello_field(info) + _SERVERINFO_V3.pack(
        info.clock_hz,
        DEFAULT_DATA_PORT if info.data_port is None else info.data_port,
        bool(info.multicast),
        socket.inet_aton(info.multicast_group or DEFAULT_MULTICAST_GROUP),
    )


def build_frame(frame: FrameOfData, version: NatNetVersion) -> bytes:
    """FRAMEOFDATA packet laid out for NatNet ``version``.

    Sections and fields the version does not have are left out (e.g. the timestamp before 2.6,
    assets before 4.1, per-body markers from 3.0), so a round trip keeps exactly what the
    version can carry. Raises ValueError for a 2.6+ frame whose ``timestamp_s`` is None.
    """
    _check_version(version)
    payload = _FRAME.write(frame, version) + _I32.pack(0)  # end-of-data tag
    return build_packet(MessageId.FRAMEOFDATA, payload)


def build_modeldef(model: ModelDef, version: NatNetVersion) -> bytes:
    """MODELDEF packet laid out for NatNet ``version``.

    Unknown descriptions can only be written for 4.1+ (where a size lets readers skip them).
    """
    _check_version(version)
    sized = version >= (4, 1)
    out = [_I32.pack(len(model.descriptions))]
    for d in model.descriptions:
        if isinstance(d, UnknownDescription):
            if not sized:
                raise ValueError(f"an unknown description cannot be written for NatNet {version}")
            dtype, body = d.type, d.data
        else:
            dtype = _DESCRIPTION_TYPES[type(d)]
            body = _DESCRIPTIONS[dtype].write(d, version)
        out.append(_I32.pack(dtype) + (_I32.pack(len(body)) if sized else b"") + body)
    return build_packet(MessageId.MODELDEF, b"".join(out))


def encode_packet(msg: Message, version: NatNetVersion | None = None) -> bytes:
    """Encode any message; ``version`` is needed for FrameOfData and ModelDef."""
    match msg:
        case FrameOfData():
            return build_frame(msg, _need_version(version, MessageId.FRAMEOFDATA))
        case ModelDef():
            return build_modeldef(msg, _need_version(version, MessageId.MODELDEF))
        case Connect():
            mid = MessageId.DISCOVERY if msg.discovery else MessageId.CONNECT
            return build_packet(mid, _connect_payload(msg))
        case ServerInfo():
            return build_packet(MessageId.SERVERINFO, _server_info_payload(msg))
        case Request():
            return build_packet(MessageId.REQUEST, _cstr(msg.command))
        case Response():
            return build_packet(MessageId.RESPONSE, msg.payload)
        case MessageString():
            return build_packet(MessageId.MESSAGESTRING, _cstr(msg.text))
        case EchoRequest():
            return build_packet(MessageId.ECHOREQUEST, _ECHO_REQUEST.write(msg, _V0))
        case EchoResponse():
            return build_packet(MessageId.ECHORESPONSE, _ECHO_RESPONSE.write(msg, _V0))
    return build_packet(msg.message_id)  # Empty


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
      from the high-resolution ticks (NatNet 3.0+); NaN when they or the clock are missing,
      so a 2.x frame, whose "latency" float is not a delay, has NaN rather than a wrong one.
    """
    names = names or {}
    bodies = tuple(
        RigidBody(
            id=b.id,
            position_m=b.position_m,
            orientation=b.orientation,
            valid=b.tracking_valid
            and all(map(math.isfinite, (*b.position_m, *b.orientation, b.mean_error_m))),
            mean_error_m=b.mean_error_m,
            name=names.get(b.id, ""),
        )
        for b in frame.rigid_bodies
    )
    ts = frame.timestamp_s
    return MocapFrame(
        frame_number=frame.frame_number,
        timestamp_s=ts if ts is not None and math.isfinite(ts) else math.nan,
        latency_s=frame.latency_s(clock_hz),
        bodies=bodies,
        host_time_ns=host_time_ns,
        markers=frame.labeled_markers,
    )

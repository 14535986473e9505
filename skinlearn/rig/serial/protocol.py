"""The skinlearn serial line protocol: pure encode/decode functions and an incremental decoder.

Every message is one printable ASCII line (docs/protocol.md has the full grammar)::

    $<T>[,<field>]*<CRC>\\n

``<T>`` is one upper-case letter, numbers are upper-case hexadecimal of a fixed width per
field, and ``<CRC>`` is CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no
reflection, no final XOR) of the bytes between ``$`` and ``*``, as four upper-case hex digits.
A ``\\r`` just before the ``\\n`` is accepted. ``$`` never occurs inside a line, so a decoder
that loses sync starts again at the next ``$``.

Board → host: ``S`` skin frame, ``V`` identity, ``A`` duty acknowledgement, ``T`` watchdog
trip, ``N`` refusal. Host → board: ``I`` identify, ``R`` set rate, ``G`` start streaming,
``H`` stop streaming, ``P`` set duties.

Nothing here does I/O; the links (:mod:`skinlearn.rig.serial.link`) and the board models
(:mod:`skinlearn.rig.serial.boards`) are built on these functions.
"""

from __future__ import annotations

import binascii
import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, get_args

PROTOCOL_VERSION = 1
"""Bumped on any incompatible change of the grammar; both boards report it in ``V``."""

BAUD = 115200
"""Line rate of both boards, 8N1: 11,520 bytes/s."""

BYTES_PER_S = BAUD // 10
"""Payload bytes per second at :data:`BAUD` with 8N1 framing (10 bits per byte)."""

STREAM_BUDGET = 0.8
"""Share of the line a skin stream may use (the rest is for replies and margin)."""

MAX_CHANNELS = 8
"""Most ADC channels in one skin frame (and most compartments in one duty command)."""

ADC_MAX = 1023
"""Full scale of the 10-bit ADC, in counts."""

DUTY_FULL_SCALE = 1000
"""PWM duty on the wire is in per mille: 1000 means always open."""

MAX_LINE = 80
"""Longest line the host accepts, in bytes from ``$`` to ``\\n`` inclusive."""

BOARD_MAX_LINE = 48
"""Longest line the boards accept (their receive buffer), ``$`` to ``\\n`` inclusive."""

REASONS = ("TYPE", "ARGS", "RANGE")
"""Why a board refuses a line with a valid checksum (``N``): unknown type for this board,
fields that do not match the grammar, or a value the board cannot honour."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value: ``crc16(b"123456789") == 0x29B1``)."""
    return binascii.crc_hqx(data, 0xFFFF)


def skin_line_bytes(channels: int) -> int:
    """Length in bytes of one ``S`` line with ``channels`` ADC values (30 for 2 channels)."""
    return 22 + 4 * channels


def max_rate_hz(channels: int) -> int:
    """Highest skin rate, in Hz, whose stream fits :data:`STREAM_BUDGET` of the line."""
    return int(STREAM_BUDGET * BYTES_PER_S) // skin_line_bytes(channels)


# --- messages --------------------------------------------------------------------------------
#
# Each message is a dataclass whose fields say how they are written (``_wire``): the same table
# checks a message's values, encodes it and decodes it.


@dataclass(frozen=True, slots=True)
class _Hex:
    """``digits`` upper-case hex digits holding an integer in [lo, hi] (hi None: all the digits
    hold); ``many``: the rest of the line, 1 to :data:`MAX_CHANNELS` such values."""

    digits: int
    lo: int = 0
    hi: int | None = None
    many: bool = False

    def check(self, name: str, value: Any) -> None:
        hi = 16**self.digits - 1 if self.hi is None else self.hi
        if self.many and not 1 <= len(value) <= MAX_CHANNELS:
            raise ValueError(f"{name} needs 1 to {MAX_CHANNELS} values, got {len(value)}")
        for v in value if self.many else (value,):
            if isinstance(v, bool) or not isinstance(v, int) or not self.lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{self.lo}, {hi}], got {v!r}")

    def encode(self, value: Any) -> list[str]:
        return [f"{v:0{self.digits}X}" for v in (value if self.many else (value,))]

    def decode(self, text: str) -> int:
        if len(text) != self.digits or not set(text) <= _HEX_DIGITS:
            raise ValueError(f"expected {self.digits} upper-case hex digits, got {text!r}")
        return int(text, 16)


@dataclass(frozen=True, slots=True)
class _Text:
    """A text field matching ``pattern`` (``rule`` says what it must be)."""

    pattern: re.Pattern[str]
    rule: str

    def check(self, name: str, value: Any) -> None:
        if not (isinstance(value, str) and self.pattern.fullmatch(value)):
            raise ValueError(f"{name} must be {self.rule}, got {value!r}")

    def encode(self, value: Any) -> list[str]:
        return [value]

    def decode(self, text: str) -> str:
        return text


@dataclass(frozen=True, slots=True)
class _Flag:
    """``1`` or ``0`` for True or False."""

    def check(self, name: str, value: Any) -> None:
        pass

    def encode(self, value: Any) -> list[str]:
        return ["1" if value else "0"]

    def decode(self, text: str) -> bool:
        if text not in ("0", "1"):
            raise ValueError(f"a flag must be 0 or 1, got {text!r}")
        return text == "1"


_HEX_DIGITS = frozenset("0123456789ABCDEF")
_VERSION = _Text(re.compile(r"[0-9]{1,3}\.[0-9]{1,3}\.[0-9]{1,3}"), "a version like 1.2.3")


def _wire(how: _Hex | _Text | _Flag) -> Any:
    """A message field written as ``how``."""
    return field(metadata={"wire": how})


class _Message:
    """What every message shares: its fields are checked on creation (ValueError)."""

    __slots__ = ()
    TYPE: ClassVar[str]
    KIND: ClassVar[str] = ""  # the board kind after a ``V``

    def __post_init__(self) -> None:
        for name, how in _WIRE[type(self)]:
            how.check(name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class SkinData(_Message):
    """``S``: one skin frame.

    Attributes:
        seq: frame counter, u16; restarts at 0 when the board boots.
        device_time_us: the board's ``micros()`` when it sampled the ADC, u32 (wraps every
            ~71.6 min).
        adc: ADC counts (0–1023), one per channel in channel order (A0, A1, …).
    """

    TYPE: ClassVar[str] = "S"
    seq: int = _wire(_Hex(4))
    device_time_us: int = _wire(_Hex(8))
    adc: tuple[int, ...] = _wire(_Hex(3, hi=ADC_MAX, many=True))


@dataclass(frozen=True, slots=True)
class SkinIdentity(_Message):
    """``V,SKIN``: what the skin board is and how it is set; its answer to every command.

    Attributes:
        protocol: protocol version (:data:`PROTOCOL_VERSION`).
        firmware: firmware version, ``MAJOR.MINOR.PATCH``.
        channels: ADC channels per frame.
        rate_hz: frames per second while streaming.
        streaming: whether the board is sending frames.
    """

    TYPE: ClassVar[str] = "V"
    KIND: ClassVar[str] = "SKIN"
    protocol: int = _wire(_Hex(2))
    firmware: str = _wire(_VERSION)
    channels: int = _wire(_Hex(2, 1, MAX_CHANNELS))
    rate_hz: int = _wire(_Hex(4, 1))
    streaming: bool = _wire(_Flag())


@dataclass(frozen=True, slots=True)
class ValveIdentity(_Message):
    """``V,VALVE``: what the valve board is; sent at boot (all compartments vented) and on ``I``.

    Attributes:
        protocol, firmware: as in :class:`SkinIdentity`.
        compartments: duties per ``P`` command.
        max_duty_permille: the board clamps every duty to this (per mille of the PWM period).
    """

    TYPE: ClassVar[str] = "V"
    KIND: ClassVar[str] = "VALVE"
    protocol: int = _wire(_Hex(2))
    firmware: str = _wire(_VERSION)
    compartments: int = _wire(_Hex(2, 1, MAX_CHANNELS))
    max_duty_permille: int = _wire(_Hex(3, hi=DUTY_FULL_SCALE))


@dataclass(frozen=True, slots=True)
class DutyAck(_Message):
    """``A``: the duties the valve board applied for command ``tag`` (after clamping), ‰."""

    TYPE: ClassVar[str] = "A"
    tag: int = _wire(_Hex(4))
    duty_permille: tuple[int, ...] = _wire(_Hex(3, hi=DUTY_FULL_SCALE, many=True))


@dataclass(frozen=True, slots=True)
class WatchdogTrip(_Message):
    """``T``: the valve board vented every compartment because no ``P`` came for 200 ms.

    ``count`` is the number of trips since boot (u16, wraps).
    """

    TYPE: ClassVar[str] = "T"
    count: int = _wire(_Hex(4))


@dataclass(frozen=True, slots=True)
class Nak(_Message):
    """``N``: a board refused a line whose checksum was valid.

    Attributes:
        msg_type: the refused line's type letter, or ``?`` if it did not start with A–Z.
        reason: one of :data:`REASONS`.
    """

    TYPE: ClassVar[str] = "N"
    msg_type: str = _wire(_Text(re.compile(r"[A-Z?]"), "one letter A-Z or '?'"))
    reason: str = _wire(_Text(re.compile("|".join(REASONS)), f"one of {REASONS}"))


@dataclass(frozen=True, slots=True)
class Identify(_Message):
    """``I``: ask a board for its identity (a combined board sends both ``V`` lines)."""

    TYPE: ClassVar[str] = "I"


@dataclass(frozen=True, slots=True)
class SetRate(_Message):
    """``R``: set the skin frame rate, in Hz (the board refuses 0 or above its budget)."""

    TYPE: ClassVar[str] = "R"
    rate_hz: int = _wire(_Hex(4))


@dataclass(frozen=True, slots=True)
class StartStream(_Message):
    """``G``: start streaming skin frames (the board streams from boot)."""

    TYPE: ClassVar[str] = "G"


@dataclass(frozen=True, slots=True)
class StopStream(_Message):
    """``H``: stop streaming skin frames."""

    TYPE: ClassVar[str] = "H"


@dataclass(frozen=True, slots=True)
class SetDuty(_Message):
    """``P``: set the PWM duty of every compartment, in per mille, in compartment order.

    ``tag`` (u16) is chosen by the host and echoed in the :class:`DutyAck`. Every valid ``P``
    restarts the board's 200 ms watchdog.
    """

    TYPE: ClassVar[str] = "P"
    tag: int = _wire(_Hex(4))
    duty_permille: tuple[int, ...] = _wire(_Hex(3, hi=DUTY_FULL_SCALE, many=True))


Message = (
    SkinData
    | SkinIdentity
    | ValveIdentity
    | DutyAck
    | WatchdogTrip
    | Nak
    | Identify
    | SetRate
    | StartStream
    | StopStream
    | SetDuty
)
"""Every message of the protocol, in either direction."""

_How = _Hex | _Text | _Flag
_WIRE: dict[type, tuple[tuple[str, _How], ...]] = {
    cls: tuple((f.name, f.metadata["wire"]) for f in dataclasses.fields(cls))
    for cls in get_args(Message)
}
_MANY = {cls: int(any(isinstance(h, _Hex) and h.many for _, h in w)) for cls, w in _WIRE.items()}
_CLASSES: dict[str, tuple[type[Message], ...]] = {}
for _cls in get_args(Message):
    _CLASSES[_cls.TYPE] = (*_CLASSES.get(_cls.TYPE, ()), _cls)
MESSAGE_TYPES = frozenset(_CLASSES)
"""The type letters the protocol defines."""


# --- encoding ----------------------------------------------------------------------------------


def encode(msg: Message) -> bytes:
    """The wire bytes of ``msg``: ``$``, body, ``*``, CRC, ``\\n``.

    >>> encode(SkinData(seq=1, device_time_us=1000, adc=(512, 1023)))
    b'$S,0001,000003E8,200,3FF*14C9\\n'
    """
    fields = [msg.TYPE, msg.KIND] if msg.KIND else [msg.TYPE]
    for name, how in _WIRE[type(msg)]:
        fields += how.encode(getattr(msg, name))
    body = ",".join(fields).encode("ascii")
    return b"$" + body + b"*" + f"{crc16(body):04X}".encode("ascii") + b"\n"


# --- decoding ----------------------------------------------------------------------------------


class ProtocolError(ValueError):
    """A line that does not decode to a message."""


class ChecksumError(ProtocolError):
    """The line has no well-formed ``*HHHH`` trailer, or its CRC does not match."""


class MalformedLine(ProtocolError):
    """The checksum is valid but the body does not match the grammar.

    ``msg_type`` is the body's first character if it is A–Z, else ``?``; ``known_type`` says
    whether the protocol defines that type.
    """

    def __init__(self, message: str, msg_type: str) -> None:
        super().__init__(message)
        self.msg_type = msg_type
        self.known_type = msg_type in MESSAGE_TYPES


def _parse(msg_type: str, f: list[str]) -> Message:
    classes = _CLASSES.get(msg_type)
    if classes is None:
        raise ValueError(f"unknown message type {msg_type!r}")
    cls = classes[0]
    if cls.KIND:  # V: the board kind picks the message
        kinds = {c.KIND: c for c in classes}
        if not f or f[0] not in kinds:
            raise ValueError(f"unknown board kind {f[0] if f else ''!r}")
        cls, f = kinds[f[0]], f[1:]
    wire = _WIRE[cls]
    fixed = len(wire) - _MANY[cls]  # fields before the list that ends the line, if any
    if _MANY[cls] and len(f) <= fixed:
        names = ", ".join(name for name, _ in wire[:fixed])
        raise ValueError(f"{msg_type} needs {names} and at least one {wire[-1][0]} value")
    if not _MANY[cls] and len(f) != fixed:
        raise ValueError(f"expected {fixed} fields, got {len(f)}")
    values: list[Any] = [how.decode(text) for (_, how), text in zip(wire, f[:fixed], strict=False)]
    if _MANY[cls]:
        values.append(tuple(map(wire[-1][1].decode, f[fixed:])))
    return cls(*values)


def decode_line(line: bytes) -> Message:
    """Decode one whole line (``$`` to ``\\n``; the line end, ``\\n`` or ``\\r\\n``, is optional).

    >>> decode_line(b'$S,0001,000003E8,200,3FF*14C9\\n')
    SkinData(seq=1, device_time_us=1000, adc=(512, 1023))

    Raises:
        ChecksumError: no ``$`` at the start, no ``*HHHH`` at the end, or a CRC mismatch.
        MalformedLine: the CRC is valid but the body (between ``$`` and ``*``) does not match
            the grammar.
    """
    line = line.removesuffix(b"\n").removesuffix(b"\r")
    if len(line) < 6 or line[:1] != b"$" or line[-5:-4] != b"*":
        raise ChecksumError(f"no $...*HHHH framing in {line!r}")
    body, trailer = line[1:-5], line[-4:]
    try:
        sent = _Hex(4).decode(trailer.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        raise ChecksumError(f"bad checksum field {trailer!r}") from None
    if crc16(body) != sent:
        raise ChecksumError(f"checksum mismatch in {line!r}: computed {crc16(body):04X}")
    msg_type = chr(body[0]) if body and 0x41 <= body[0] <= 0x5A else "?"  # A-Z, else '?'
    try:
        text = body.decode("ascii")
        if not text.isprintable() or (len(text) > 1 and text[1] != ","):
            raise ValueError("the type is one letter followed by ',' or the end")
        return _parse(text[:1], text[2:].split(",") if len(text) > 1 else [])
    except (ValueError, UnicodeDecodeError) as e:
        raise MalformedLine(f"bad {msg_type!r} line {body!r}: {e}", msg_type) from None


RejectKind = Literal["checksum", "malformed", "truncated", "overlong"]


@dataclass(frozen=True, slots=True)
class Rejected:
    """A line the decoder threw away.

    Attributes:
        kind: ``checksum`` (bad framing or CRC), ``malformed`` (valid CRC, bad grammar),
            ``truncated`` (a new ``$`` came before the ``\\n``) or ``overlong``.
        line: the bytes of the line as received (at most the decoder's ``max_line``).
        msg_type: for ``malformed``: the type letter (or ``?``); else ``""``.
        known_type: for ``malformed``: whether the protocol defines ``msg_type``.
    """

    kind: RejectKind
    line: bytes
    msg_type: str = ""
    known_type: bool = False


@dataclass(slots=True)
class DecoderStats:
    """Counters of a :class:`LineDecoder` (all counts since it was made).

    Attributes:
        messages: lines decoded into messages.
        garbage_bytes: bytes outside any line (before a ``$``) or dropped with an overlong line.
        bad_checksums: lines with bad framing or a CRC mismatch.
        malformed: lines with a valid CRC that do not match the grammar.
        truncated: lines cut short by the next ``$``.
        overlong: lines longer than ``max_line``.
    """

    messages: int = 0
    garbage_bytes: int = 0
    bad_checksums: int = 0
    malformed: int = 0
    truncated: int = 0
    overlong: int = 0

    @property
    def errors(self) -> int:
        """Lines thrown away, whatever the reason."""
        return self.bad_checksums + self.malformed + self.truncated + self.overlong


@dataclass
class LineDecoder:
    """Incremental decoder: feed it bytes as they arrive, get whole messages back.

    Resynchronises on the next ``$`` after garbage, a partial line or an overlong line; a
    ``$`` inside a line ends that line as ``truncated``. Never raises on any input.

    >>> d = LineDecoder()
    >>> d.feed(b'xx$S,0001,000003E8,200,3FF*14')
    []
    >>> d.feed(b'C9\\n')
    [SkinData(seq=1, device_time_us=1000, adc=(512, 1023))]
    >>> d.stats.garbage_bytes
    2
    """

    max_line: int = MAX_LINE
    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray, repr=False)

    def feed(self, data: bytes) -> list[Message]:
        """Decode ``data`` (any chunk of the stream); returns the messages completed by it."""
        return [m for m in self.feed_all(data) if not isinstance(m, Rejected)]

    def feed_all(self, data: bytes) -> list[Message | Rejected]:
        """Like :meth:`feed`, but also returns each line thrown away, in stream order."""
        out: list[Message | Rejected] = []
        buf = self._buf
        buf += data
        stats = self.stats
        while buf:
            if buf[0] != 0x24:  # outside a line: skip to the next '$'
                start = buf.find(b"$")
                skipped = len(buf) if start < 0 else start
                stats.garbage_bytes += skipped
                del buf[:skipped]
                continue
            end = buf.find(b"\n", 1)
            restart = buf.find(b"$", 1, len(buf) if end < 0 else end)
            if restart >= 0 and restart < self.max_line:
                stats.truncated += 1
                out.append(Rejected("truncated", bytes(buf[:restart])))
                del buf[:restart]
                continue
            if end < 0 and len(buf) < self.max_line:
                break  # wait for the rest of the line
            if end < 0 or end + 1 > self.max_line:
                stats.overlong += 1
                out.append(Rejected("overlong", bytes(buf[: self.max_line])))
                stats.garbage_bytes += self.max_line
                del buf[: self.max_line]  # the rest of it is skipped up to the next '$'
                continue
            line = bytes(buf[: end + 1])
            del buf[: end + 1]
            out.append(self._decode(line))
        return out

    def _decode(self, line: bytes) -> Message | Rejected:
        try:
            msg = decode_line(line)
        except ChecksumError:
            self.stats.bad_checksums += 1
            return Rejected("checksum", line)
        except MalformedLine as e:
            self.stats.malformed += 1
            return Rejected("malformed", line, e.msg_type, e.known_type)
        self.stats.messages += 1
        return msg


def duty_to_permille(duty: Sequence[float]) -> tuple[int, ...]:
    """Duties as fractions of the PWM period (already in [0, 1]) → per mille, rounded."""
    return tuple(min(DUTY_FULL_SCALE, max(0, round(d * DUTY_FULL_SCALE))) for d in duty)


def permille_to_duty(duty_permille: Sequence[int]) -> tuple[float, ...]:
    """Per mille on the wire → fractions of the PWM period."""
    return tuple(v / DUTY_FULL_SCALE for v in duty_permille)

"""Pure-Python models of the two boards' firmware, byte-compatible with it.

Each model is a state machine driven by the caller with the board's clock in microseconds
(``now_us``, the firmware's ``micros()``); it does no I/O and never sleeps: bytes in, bytes
out. :class:`SkinBoardModel` mirrors ``firmware/skin_board``, :class:`ValveBoardModel`
``firmware/valve_board``, :class:`CombinedBoardModel` the valve firmware built with
``-DSKINLEARN_COMBINED``.

Lines with a bad checksum, truncated or overlong lines are dropped silently, as the firmware
does; a line with a valid checksum that the board cannot use gets an ``N`` reply.
"""

from __future__ import annotations

from collections.abc import Sequence

from skinlearn.rig.serial.protocol import (
    ADC_MAX,
    BOARD_MAX_LINE,
    DUTY_FULL_SCALE,
    PROTOCOL_VERSION,
    DutyAck,
    Identify,
    LineDecoder,
    Message,
    Nak,
    Rejected,
    SetDuty,
    SetRate,
    SkinData,
    SkinIdentity,
    StartStream,
    StopStream,
    ValveIdentity,
    WatchdogTrip,
    encode,
    max_rate_hz,
    permille_to_duty,
)

FIRMWARE_VERSION = "0.1.0"
"""The firmware version these models mirror (``FIRMWARE_VERSION`` in firmware/common)."""

DEFAULT_RATE_HZ = 250
"""Skin frame rate at boot, in Hz."""

DEFAULT_MAX_DUTY_PERMILLE = 900
"""The valve firmware's default duty ceiling, per mille (``VALVE_MAX_DUTY``)."""

WATCHDOG_US = 200_000
"""The valve board vents this long after the last valid ``P``, in µs."""


def _refuse(item: Message | Rejected, mine: str) -> bytes:
    """The reply to a line that is not a usable command for a board handling ``mine``."""
    if isinstance(item, Rejected):
        if item.kind != "malformed":
            return b""  # bad checksum, truncated, overlong: dropped silently
        reason = "ARGS" if item.msg_type in mine else "TYPE"
        return encode(Nak(item.msg_type, reason))
    return encode(Nak(item.TYPE, "TYPE"))


class SkinBoardModel:
    """The skin board: ``channels`` ADC inputs streamed as ``S`` frames.

    Scheduling follows the firmware: a frame is due when ``now_us`` reaches the next slot;
    after sending, the slot advances by one period (``1_000_000 // rate_hz`` µs), and if the
    board fell more than a period behind it skips ahead instead of bursting.

    Args:
        channels: ADC channels per frame (``SKIN_CHANNELS``, default 2).
        rate_hz: frame rate at boot, in Hz.
    """

    COMMANDS = "IRGH"

    def __init__(self, channels: int = 2, rate_hz: int = DEFAULT_RATE_HZ) -> None:
        if not 1 <= rate_hz <= max_rate_hz(channels):
            raise ValueError(f"rate_hz must be in [1, {max_rate_hz(channels)}], got {rate_hz}")
        self.channels = channels
        self.boot_rate_hz = rate_hz
        self._reset(0)

    def _reset(self, now_us: int) -> None:
        self.rate_hz = self.boot_rate_hz
        self.streaming = True
        self.seq = 0
        self.next_frame_us = now_us
        self._decoder = LineDecoder(max_line=BOARD_MAX_LINE)

    @property
    def period_us(self) -> int:
        """Time between frames, in µs (integer division, as in the firmware)."""
        return 1_000_000 // self.rate_hz

    def identity(self) -> SkinIdentity:
        """The ``V,SKIN`` message for the current state."""
        return SkinIdentity(
            PROTOCOL_VERSION, FIRMWARE_VERSION, self.channels, self.rate_hz, self.streaming
        )

    def boot(self, now_us: int) -> bytes:
        """Power-on or reset at ``now_us``: seq 0, default rate, streaming; the ``V`` line."""
        self._reset(now_us)
        return encode(self.identity())

    def frame(self, adc: Sequence[int], now_us: int) -> bytes:
        """One ``S`` line sampled at ``now_us`` (b"" while stopped); advances ``seq``.

        ``adc`` values are clipped to 0–1023 as a 10-bit converter would.
        """
        if not self.streaming:
            return b""
        if len(adc) != self.channels:
            raise ValueError(f"expected {self.channels} ADC values, got {len(adc)}")
        counts = tuple(min(ADC_MAX, max(0, int(v))) for v in adc)
        line = encode(SkinData(self.seq, now_us & 0xFFFFFFFF, counts))
        self.seq = (self.seq + 1) & 0xFFFF
        return line

    def poll(self, now_us: int, adc: Sequence[int]) -> bytes:
        """The firmware's loop step: a frame if one is due at ``now_us``, else b""."""
        if not self.streaming or now_us < self.next_frame_us:
            return b""
        line = self.frame(adc, now_us)
        self.next_frame_us += self.period_us
        if now_us >= self.next_frame_us:
            self.next_frame_us = now_us + self.period_us
        return line

    def feed(self, data: bytes, now_us: int) -> bytes:
        """Bytes from the host arriving at ``now_us``; returns the board's replies."""
        return b"".join(self.handle(item, now_us) for item in self._decoder.feed_all(data))

    def handle(self, item: Message | Rejected, now_us: int) -> bytes:
        """The reply to one decoded line (b"" for lines the firmware drops silently)."""
        match item:
            case Identify():
                pass
            case SetRate(rate_hz=rate):
                if not 1 <= rate <= max_rate_hz(self.channels):
                    return encode(Nak("R", "RANGE"))
                self.rate_hz = rate
                self.next_frame_us = now_us + self.period_us
            case StartStream():
                if not self.streaming:
                    self.streaming = True
                    self.next_frame_us = now_us
            case StopStream():
                self.streaming = False
            case _:
                return _refuse(item, self.COMMANDS)
        return encode(self.identity())


class ValveBoardModel:
    """The valve board: PWM duty per compartment, clamped, with a 200 ms watchdog.

    Safety rules (as in the firmware):

    - at boot every compartment is vented (duty 0);
    - every ``P`` duty is clamped to ``max_duty_permille`` and the ``A`` reply carries the
      clamped values, i.e. what is applied;
    - :data:`WATCHDOG_US` after the last valid ``P`` every compartment is vented and a ``T`` line
      is sent (once per silence).

    Args:
        compartments: duties per ``P`` (2: A and B).
        max_duty_permille: duty ceiling, per mille (``VALVE_MAX_DUTY``).
    """

    COMMANDS = "IP"

    def __init__(
        self, compartments: int = 2, max_duty_permille: int = DEFAULT_MAX_DUTY_PERMILLE
    ) -> None:
        if not 0 <= max_duty_permille <= DUTY_FULL_SCALE:
            raise ValueError(f"max_duty_permille must be in [0, 1000], got {max_duty_permille}")
        self.compartments = compartments
        self.max_duty_permille = max_duty_permille
        self._reset()

    def _reset(self) -> None:
        self.duty_permille: tuple[int, ...] = (0,) * self.compartments
        self.trips = 0
        self._armed = False
        self._last_command_us = 0
        self._decoder = LineDecoder(max_line=BOARD_MAX_LINE)

    @property
    def duty(self) -> tuple[float, ...]:
        """The applied duties as fractions of the PWM period, in compartment order."""
        return permille_to_duty(self.duty_permille)

    def identity(self) -> ValveIdentity:
        """The ``V,VALVE`` message."""
        return ValveIdentity(
            PROTOCOL_VERSION, FIRMWARE_VERSION, self.compartments, self.max_duty_permille
        )

    def boot(self, now_us: int) -> bytes:
        """Power-on or reset: vent everything, disarm the watchdog; the ``V`` line."""
        self._reset()
        return encode(self.identity())

    def tick(self, now_us: int) -> bytes:
        """The watchdog check at ``now_us``: a ``T`` line if it vented now, else b""."""
        if self._armed and now_us - self._last_command_us >= WATCHDOG_US:
            self._armed = False
            self.duty_permille = (0,) * self.compartments
            self.trips = (self.trips + 1) & 0xFFFF
            return encode(WatchdogTrip(self.trips))
        return b""

    def feed(self, data: bytes, now_us: int) -> bytes:
        """Bytes from the host arriving at ``now_us``; returns the board's replies.

        The watchdog is checked first: silence before these bytes arrived trips it, as it
        would have in the firmware's loop.
        """
        out = [self.tick(now_us)]
        out += [self.handle(item, now_us) for item in self._decoder.feed_all(data)]
        return b"".join(out)

    def handle(self, item: Message | Rejected, now_us: int) -> bytes:
        """The reply to one decoded line (b"" for lines the firmware drops silently)."""
        match item:
            case Identify():
                return encode(self.identity())
            case SetDuty(tag=tag, duty_permille=duty):
                if len(duty) != self.compartments:
                    return encode(Nak("P", "ARGS"))
                self.duty_permille = tuple(min(d, self.max_duty_permille) for d in duty)
                self._armed = True
                self._last_command_us = now_us
                return encode(DutyAck(tag, self.duty_permille))
        return _refuse(item, self.COMMANDS)


class CombinedBoardModel:
    """One board doing both (``-DSKINLEARN_COMBINED``): skin streaming and valves on one port.

    ``I`` is answered by both identities (skin first); ``R``/``G``/``H`` go to the skin part,
    ``P`` to the valve part.
    """

    def __init__(self, skin: SkinBoardModel, valve: ValveBoardModel) -> None:
        self.skin = skin
        self.valve = valve
        self._decoder = LineDecoder(max_line=BOARD_MAX_LINE)

    def boot(self, now_us: int) -> bytes:
        """Power-on: both parts reset; both ``V`` lines, skin first."""
        self._decoder = LineDecoder(max_line=BOARD_MAX_LINE)
        return self.skin.boot(now_us) + self.valve.boot(now_us)

    def poll(self, now_us: int, adc: Sequence[int]) -> bytes:
        """One loop step, in the firmware's order: the watchdog check, then a skin frame if due."""
        return self.valve.tick(now_us) + self.skin.poll(now_us, adc)

    def feed(self, data: bytes, now_us: int) -> bytes:
        """Bytes from the host arriving at ``now_us``; returns the board's replies."""
        out = [self.valve.tick(now_us)]
        for item in self._decoder.feed_all(data):
            mine = "" if isinstance(item, Rejected) else item.TYPE
            parts = [p for p in (self.skin, self.valve) if mine and mine in p.COMMANDS]
            out += [p.handle(item, now_us) for p in parts]  # I: both, skin first
            if not parts:
                out.append(_refuse(item, SkinBoardModel.COMMANDS + ValveBoardModel.COMMANDS))
        return b"".join(out)

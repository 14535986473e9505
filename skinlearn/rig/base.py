"""The Rig boundary: the one small interface that every loop drives.

A rig is the robot's valves, its skin board and its motion capture, over one clock. The twin
(:class:`skinlearn.rig.sim.SimRig`), the emulated rig and the hardware rig all implement it, so
the recorder, the calibration and the controller never ask which one they have.

A tick of a loop looks like::

    with rig:
        t = rig.now_ns()
        while ...:
            t += period_ns
            rig.wait_until(t)
            skin = rig.read_skin()      # every frame that arrived since the last call
            mocap = rig.read_mocap()    # (both counted in rig.health: gaps, resets, silence)
            sent = rig.set_pwm((duty_a, duty_b))   # the duties that went out

``set_pwm`` is the one place where duties are clamped (to ``[0, info.max_duty]``, NaN → 0) and
it returns what was actually sent; :meth:`Rig.vent` returns what the rig confirmed. Loops log
those, never their own guess. Closing a rig vents every compartment, whatever ended the loop.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.health import StreamHealth


class RigError(RuntimeError):
    """A device of the rig failed. ``device`` names it (a port, an address, 'twin')."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}" if message else device)
        self.device = device
        self.message = message  # without the device: pass this on with ``device``, not str()


class DeviceLost(RigError):
    """A device stopped answering: a serial port vanished, a mocap stream went silent."""


@dataclass(frozen=True)
class RigInfo:
    """What a rig is made of, for metadata and for building datasets.

    Attributes:
        kind: "sim", "emulated" or "hardware".
        compartments: names of the pneumatic compartments, in PWM order.
        skin_channels: the skin each ADC channel reads, in the board's channel order.
        base_body / tip_body: rigid-body names at the segment's base and tip.
        normal_in_base: the bending-plane normal in the base rigid body's frame; a rotation
            of the tip about it by a positive angle is positive curvature (compartment A).
        skin_rate_hz / mocap_rate_hz: nominal rates of the two streams.
        max_duty: the highest PWM duty the rig accepts; commands are clamped to it.
        skin_device / mocap_device: how errors name the two streams (a port, an address).
        bodies: the rigid bodies on every ring, base to tip (n + 1 for n segments; empty:
            ``base_body`` and ``tip_body``, one segment).
    """

    kind: str
    compartments: tuple[str, ...]
    skin_channels: tuple[str, ...]
    base_body: str
    tip_body: str
    normal_in_base: tuple[float, float, float]
    skin_rate_hz: float
    mocap_rate_hz: float
    max_duty: float
    description: str = ""
    skin_device: str = "skin board"
    mocap_device: str = "mocap"
    bodies: tuple[str, ...] = ()

    @property
    def ring_bodies(self) -> tuple[str, ...]:
        """The bodies base → tip; segment i bends between entries i and i + 1."""
        return self.bodies or (self.base_body, self.tip_body)


def clamp_duty(duty: Sequence[float], max_duty: float, n: int) -> tuple[float, ...]:
    """Clamp PWM duties to [0, max_duty]; NaN becomes 0 (vent). Checks the count is ``n``."""
    if len(duty) != n:
        raise ValueError(f"expected {n} PWM duties (one per compartment), got {len(duty)}")
    out = []
    for d in duty:
        d = float(d)
        out.append(0.0 if d != d or d <= 0.0 else min(d, max_duty))
    return tuple(out)


class Closing:
    """``with x:`` closes ``x`` at the end of the block, whatever ended it."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Rig(Closing, ABC):
    """The soft-robot rig: set PWM, read skin and mocap frames, over the rig's clock.

    ``realtime`` is True where the rig's clock is the wall clock (the emulator, the hardware,
    a paced twin) and False on virtual time."""

    info: RigInfo
    realtime: bool = True

    @abstractmethod
    def connect(self) -> None:
        """Open the devices and vent every compartment."""

    @abstractmethod
    def close(self) -> None:
        """Vent every compartment and release the devices. Safe to call twice."""

    @abstractmethod
    def now_ns(self) -> int:
        """The rig's clock in nanoseconds (monotonic; virtual on the twin)."""

    @abstractmethod
    def wait_until(self, t_ns: int) -> None:
        """Return at ``t_ns`` on the rig's clock (at once if that has passed)."""

    def spin_until(self, t_ns: int) -> None:
        """Like :meth:`wait_until`, but busy-wait where the rig runs in real time.

        For the last fraction of a millisecond before a deadline: a thread that sleeps lets
        its CPU idle and its caches go cold, and wakes up late on a busy machine. The loop
        yields (``time.sleep(0)``) on every turn, so the process's other threads — the serial
        and NatNet readers — still run. Rigs on virtual time just advance to ``t_ns``."""
        self.wait_until(t_ns)

    def set_pwm(self, duty: Sequence[float]) -> tuple[float, ...]:
        """Command a PWM duty in [0, 1] per compartment: clamped once, here, to
        ``[0, info.max_duty]`` (NaN → 0), then sent. Returns the duties that went out."""
        return self._send_pwm(clamp_duty(duty, self.info.max_duty, len(self.info.compartments)))

    @abstractmethod
    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        """Send duties already clamped; return what was sent (after the link's quantisation)."""

    def limit_duty(self, max_duty: float) -> None:
        """Lower the clamp of :meth:`set_pwm` to ``max_duty`` (never raise it)."""
        if not 0.0 < max_duty <= 1.0:  # NaN and ±inf fail it too
            raise ValueError(f"max_duty must be within (0, 1], got {max_duty}")
        self.info = dataclasses.replace(self.info, max_duty=min(self.info.max_duty, max_duty))

    @property
    def health(self) -> StreamHealth:
        """The streams' gaps, resets and silence, of every frame read since
        :meth:`reset_health` (or the first read)."""
        h: StreamHealth | None = self.__dict__.get("_health")
        return h if h is not None else self.reset_health()

    def reset_health(self) -> StreamHealth:
        """Count the streams afresh from here (a session's start); returns the new counts."""
        self._health = StreamHealth()
        return self._health

    def read_skin(self) -> list[SkinFrame]:
        """Every skin frame that arrived since the last call, oldest first (counted in
        :attr:`health`)."""
        frames = self._read_skin()
        h = self.health
        for f in frames:
            h.skin(f.seq, f.device_time_us, f.host_time_ns)
        return frames

    def read_mocap(self) -> list[MocapFrame]:
        """Every mocap frame that arrived since the last call, oldest first (counted in
        :attr:`health`: tracked when the base and the tip body are)."""
        frames = self._read_mocap()
        h, base, tip = self.health, self.info.base_body, self.info.tip_body
        for m in frames:
            h.mocap(m, m.tracked(base, tip))
        return frames

    @abstractmethod
    def _read_skin(self) -> list[SkinFrame]:
        """The skin frames that arrived since the last call, oldest first."""

    @abstractmethod
    def _read_mocap(self) -> list[MocapFrame]:
        """The mocap frames that arrived since the last call, oldest first."""

    def ground_truth(self) -> dict[str, float | list[float]] | None:
        """The true state where the rig knows it (the twin does; real hardware returns None)."""
        return None

    def vent(self) -> tuple[float, ...]:
        """Command zero duty on every compartment; return the duties the rig confirmed.

        Raises :class:`RigError` where the vent could not be sent or was not confirmed."""
        return self.set_pwm([0.0] * len(self.info.compartments))

    def __enter__(self) -> Self:
        self.connect()
        return self

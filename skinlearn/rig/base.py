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
            mocap = rig.read_mocap()
            rig.set_pwm((duty_a, duty_b))

Closing a rig vents every compartment, whatever ended the loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

from skinlearn.rig.frames import MocapFrame, SkinFrame


class RigError(RuntimeError):
    """A device of the rig failed. ``device`` names it (a port, an address, 'twin')."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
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


def clamp_duty(duty: Sequence[float], max_duty: float, n: int) -> tuple[float, ...]:
    """Clamp PWM duties to [0, max_duty]; NaN becomes 0 (vent). Checks the count is ``n``."""
    if len(duty) != n:
        raise ValueError(f"expected {n} PWM duties (one per compartment), got {len(duty)}")
    out = []
    for d in duty:
        d = float(d)
        out.append(0.0 if d != d or d <= 0.0 else min(d, max_duty))
    return tuple(out)


class Rig(ABC):
    """The soft-robot rig: set PWM, read skin and mocap frames, over the rig's clock."""

    info: RigInfo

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

    @abstractmethod
    def set_pwm(self, duty: Sequence[float]) -> None:
        """Command a PWM duty in [0, 1] per compartment (clamped to ``info.max_duty``)."""

    @abstractmethod
    def read_skin(self) -> list[SkinFrame]:
        """Every skin frame that arrived since the last call, oldest first."""

    @abstractmethod
    def read_mocap(self) -> list[MocapFrame]:
        """Every mocap frame that arrived since the last call, oldest first."""

    def ground_truth(self) -> dict[str, float | list[float]] | None:
        """The true state where the rig knows it (the twin does; real hardware returns None)."""
        return None

    def vent(self) -> None:
        """Command zero duty on every compartment."""
        self.set_pwm([0.0] * len(self.info.compartments))

    def __enter__(self) -> Rig:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
